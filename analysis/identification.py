"""Identification of k_c, b_c, mu, b_a and C_em from decay records by multiple shooting.

A direct fit of a 1200 s record is badly non-convex: a frequency error of a fraction of a
millihertz already puts the model half a cycle out. Here every record is cut into short windows
(one second: two cycles) whose initial states are free nuisance values, so that each window only
has to match its own two cycles; the physical parameters are shared by all windows of all
records. Each record also has a constant zero offset per laser. The windows' states start from
the data (positions from the samples, velocities from a local fit), the parameters from Table 1,
and scipy's ``least_squares`` (trust region, sparse Jacobian) refines everything together,
every fitted parameter kept within its physical range (:func:`lower_bound`). Standard errors
come from the Jacobian at the solution. A fit has a budget of integration steps, counted before
each model evaluation: one that would exceed it, or that ends with a parameter on its bound,
raises :class:`FitFailedError`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from analysis import integrator
from analysis.grid import MAX_POINT_STEPS
from analysis.identification_budget import MAX_EVALUATIONS, MAX_FIT_STEPS
from analysis.models import Friction, Model
from analysis.parameters import FITTABLE, Limit, ParameterError, Parameters
from analysis.simulation import SimulationError, coefficients, initial_mode, sub_steps

# Parameters that act only in some configurations: what a run must be for the data to show them.
SHOWN_BY = {
    "mu": ((Model.TMD, Model.ETMD), "the damper's dry friction acts only with a damper"),
    "b_a": ((Model.TMD, Model.ETMD), "the damper's viscous friction acts only with a damper"),
    "C_em": ((Model.ETMD,), "the coil's coupling acts only in the ETMD"),
}
# Scales that make the unknowns and the residuals of order one.
STATE_SCALE = np.array([0.01, 0.1, 0.01, 0.1])  # window states: m, m/s, m, m/s
OFFSET_SCALE = 1e-4  # laser zero offsets, m
NOISE_SCALE = 1e-5  # residuals, m
FIT_AMPLITUDE_M = 0.04  # the displacement the fit's integration step is chosen for
FIT_FRICTION_VELOCITY = 1e-4  # m/s, the dry friction's regularisation in the fit
FLOOR_FRACTION = 1e-6
"""A parameter that must stay above its limit (``k_c > 0``) is kept this fraction of the way
from the limit to its starting value: 0.025 N/m for k_c from Table 1."""
AT_BOUND = 1e-3
"""A fitted parameter this fraction of its starting value from its lower bound is on it."""
LIMITS: dict[str, Limit] = {f.name: f.metadata["limit"] for f in dataclasses.fields(Parameters)}


@dataclass(frozen=True)
class DecayRecord:
    """One release test for identification: ``t`` (s) from the release, ``z1``/``z2`` (m)."""

    model: Model
    parameters: Parameters
    """Known settings (m_a, k_a, R_l, ...) and starting values of the fitted ones."""
    t: np.ndarray
    z1: np.ndarray
    z2: np.ndarray | None = None
    name: str = ""


@dataclass(frozen=True)
class Identification:
    parameters: Parameters
    values: dict[str, float]
    stderr: dict[str, float]
    correlation: np.ndarray
    names: tuple[str, ...]
    rms_residual_m: dict[str, float]
    warnings: tuple[str, ...]
    success: bool
    message: str
    evaluations: int = 0
    offsets_m: dict[str, tuple[float, ...]] = field(default_factory=dict)
    steps: int = 0
    """Integration steps over all the model evaluations of the fit."""


class FitFailedError(RuntimeError):
    """A fit that cannot describe the data: over its budget of integration steps, or ended
    with a parameter on the bound of its range (named in the message)."""

    def __init__(self, message: str, evaluations: int, steps: int) -> None:
        super().__init__(message)
        self.evaluations = evaluations
        self.steps = steps


def lower_bound(name: str, start: float) -> float:
    """The least value the fit may give ``name``, started from ``start``: its limit where the
    limit is allowed (``mu >= 0``), else FLOOR_FRACTION of the way to ``start`` (``k_c > 0``)."""
    limit = LIMITS[name]
    return limit.lower if limit.inclusive else limit.lower + FLOOR_FRACTION * (start - limit.lower)


def unidentifiable(records: Sequence[DecayRecord], fit: Sequence[str]) -> dict[str, str]:
    """Fitted parameters that no record can show (zero sensitivity), each with the reason."""
    models = {rec.model for rec in records}
    out = {}
    for name in fit:
        needed, why = SHOWN_BY.get(name, ((), ""))
        if needed and not models & set(needed):
            runs = " or ".join(m.value.upper() for m in needed)
            out[name] = f"{why}; no {runs} run among the recordings"
    return out


def _window_starts(duration: float, window: float, dense_s: float, sparse_every: float):
    starts = list(np.arange(0.0, min(dense_s, duration - window) + 1e-9, window))
    t = dense_s + sparse_every
    while t + window <= duration:
        starts.append(t)
        t += sparse_every
    return starts


def _velocity(t: np.ndarray, z: np.ndarray, k: int, half: int = 5) -> float:
    a, b = max(0, k - half), min(z.size, k + half + 1)
    coeffs = np.polyfit(t[a:b] - t[k], z[a:b], 3)
    return float(coeffs[-2])


def _window_slices(rec: DecayRecord, window_s: float, dense_s: float,
                   sparse_every_s: float) -> list[slice]:
    """The samples of each of ``rec``'s windows that lie wholly within the record."""
    rate = 1.0 / (rec.t[1] - rec.t[0])
    n = round(window_s * rate) + 1
    starts = (round(s * rate) for s in _window_starts(rec.t[-1], window_s, dense_s,
                                                      sparse_every_s))
    return [slice(k, k + n) for k in starts if k + n <= rec.t.size]


class FitCostError(ValueError):
    """A fit too costly to compute (named in the message)."""


def _widest_row(records: Sequence[DecayRecord], fit: Sequence[str]) -> int:
    """The most unknowns one residual depends on (the fitted parameters, its run's laser
    offsets, its window's state): a Jacobian by finite differences takes at least this many
    model evaluations."""
    return len(fit) + max(6 if rec.z2 is not None else 3 for rec in records)


def check_cost(records: Sequence[DecayRecord], fit: Sequence[str] = FITTABLE, *,
               max_evaluations: int = MAX_EVALUATIONS, window_s: float = 1.0,
               dense_s: float = 10.0, sparse_every_s: float = 40.0) -> int:
    """The integration steps of one evaluation of the residuals at the starting values (every
    window of every run integrated once). Raise FitCostError, naming the run, when one run's
    share would exceed MAX_POINT_STEPS, the limit of one point of a study (a stiffness or mass
    far from the bench's, ``k_a=1e12``, or not in SI units), or when the least a fit of
    ``fit`` takes (one evaluation and a Jacobian) exceeds ``max_evaluations`` or
    MAX_FIT_STEPS. Costs nothing."""
    total = 0
    for r, rec in enumerate(records):
        dt = rec.t[1] - rec.t[0]
        samples = sum(sl.stop - sl.start
                      for sl in _window_slices(rec, window_s, dense_s, sparse_every_s))
        try:
            n_sub = sub_steps(rec.model, rec.parameters, FIT_AMPLITUDE_M, Friction.EXACT,
                              FIT_FRICTION_VELOCITY, dt)
        except SimulationError as err:
            raise FitCostError(f"{rec.name or f'run {r}'}: {err}: check the values and their "
                               "SI units") from None
        if n_sub * samples > MAX_POINT_STEPS:
            raise FitCostError(
                f"{rec.name or f'run {r}'}: one evaluation of the fit integrates {samples} "
                f"samples x {n_sub:.3g} sub-steps = {n_sub * samples:.3g} integration steps "
                f"(at most {MAX_POINT_STEPS:.0e}; a fit takes hundreds): a stiffness or mass "
                "far from the bench's? check the values and their SI units")
        total += n_sub * samples
    least = 1 + _widest_row(records, fit)
    if least > max_evaluations:
        raise FitCostError(f"a budget of {max_evaluations} model evaluations is below the "
                           f"least a fit of {', '.join(fit)} takes ({least}: one and a "
                           "Jacobian)")
    if least * total > MAX_FIT_STEPS:
        raise FitCostError(
            f"a fit of these runs takes at least {least} model evaluations (one and a Jacobian) "
            f"of {total:.3g} integration steps each, {least * total:.3g} in all, beyond the "
            f"{MAX_FIT_STEPS:.0e} steps any fit may take: fit fewer runs")
    return total


def identify(
    records: Sequence[DecayRecord],
    fit: Sequence[str] = FITTABLE,
    *,
    max_evaluations: int = MAX_EVALUATIONS,
    window_s: float = 1.0,
    dense_s: float = 10.0,
    sparse_every_s: float = 40.0,
) -> Identification:
    """Fit the parameters ``fit`` shared by all records (see the module docstring).

    Windows of ``window_s`` cover the first ``dense_s`` of each record (the slip phase of a
    damper, the large, strongly nonlinear amplitudes) and then one every ``sparse_every_s``.
    The fit's budget is ``max_evaluations`` model evaluations, and as many times the
    integration steps of one at the starting values (at most MAX_FIT_STEPS): FitFailedError says
    so before the evaluation that would exceed it, and when a fitted parameter ends on its
    :func:`lower_bound`.
    """
    fit = tuple(fit)
    unknown = [n for n in fit if n not in FITTABLE]
    if unknown:
        raise ValueError(f"cannot fit {unknown[0]!r}: fittable are {', '.join(FITTABLE)}")
    twice = sorted({n for n in fit if fit.count(n) > 1})
    if twice:  # one column of the unknowns would shadow the other: no sensitivity to it
        raise ValueError(f"cannot fit {twice[0]} twice")
    if not records:
        raise ValueError("no records to identify from")
    hidden = unidentifiable(records, fit)
    if hidden:
        name, why = next(iter(hidden.items()))
        raise ValueError(f"cannot fit {name}: {why}")
    max_steps = min(max_evaluations * check_cost(
        records, fit, max_evaluations=max_evaluations, window_s=window_s, dense_s=dense_s,
        sparse_every_s=sparse_every_s), MAX_FIT_STEPS)
    start = records[0].parameters
    x_params = np.array([getattr(start, n) for n in fit])
    scale_params = np.where(x_params != 0, np.abs(x_params), 1.0)

    # Layout of the unknown vector: params, then per record: offsets, then window states.
    windows = []  # (record index, sample slice, state column)
    columns = len(fit)
    offsets_col = []
    x0 = [x_params / scale_params]
    for r, rec in enumerate(records):
        lasers = 2 if rec.z2 is not None else 1
        offsets_col.append(columns)
        x0.append(np.zeros(lasers))
        columns += lasers
        for sl in _window_slices(rec, window_s, dense_s, sparse_every_s):
            k = sl.start
            state = [rec.z1[k], _velocity(rec.t, rec.z1, k)]
            if rec.z2 is not None:
                state += [rec.z2[k], _velocity(rec.t, rec.z2, k)]
            windows.append((r, sl, columns, len(state)))
            x0.append(np.array(state) / STATE_SCALE[: len(state)])
            columns += len(state)
    x0 = np.concatenate(x0)
    lower = np.full(columns, -np.inf)
    lower[: len(fit)] = [lower_bound(n, v) / s
                         for n, v, s in zip(fit, x_params, scale_params, strict=True)]
    rows = sum((2 if records[r].z2 is not None else 1) * (sl.stop - sl.start)
               for r, sl, _, _ in windows)
    sparsity = lil_matrix((rows, columns), dtype=int)
    row = 0
    for r, sl, col, width in windows:
        m = (2 if records[r].z2 is not None else 1) * (sl.stop - sl.start)
        sparsity[row:row + m, : len(fit)] = 1
        lasers = 2 if records[r].z2 is not None else 1
        sparsity[row:row + m, offsets_col[r]: offsets_col[r] + lasers] = 1
        sparsity[row:row + m, col: col + width] = 1
        row += m
    samples = [sum(sl.stop - sl.start for w, sl, _, _ in windows if w == r)
               for r in range(len(records))]
    spent = {"evaluations": 0, "steps": 0}

    def params_of(x, rec):
        return rec.parameters.replace(**dict(zip(fit, x[: len(fit)] * scale_params,
                                                 strict=True)))

    def stopped(x, why: str) -> FitFailedError:
        at = ", ".join(f"{n} = {v:.4g}" for n, v in zip(fit, x[: len(fit)] * scale_params,
                                                          strict=True))
        return FitFailedError(
            f"stopped after {spent['evaluations']} model evaluations "
            f"({spent['evaluations'] * len(windows) * window_s:.3g} s of simulated time, "
            f"{spent['steps']:.3g} integration steps) without converging, at {at}, {why}",
            spent["evaluations"], spent["steps"])

    def models(x):
        """Each record's coefficients, step and sub-steps at ``x``; counts the evaluation, or
        raises FitFailedError when it would exceed the budget."""
        out = []
        for rec in records:
            p = params_of(x, rec)
            dt = rec.t[1] - rec.t[0]
            try:
                n_sub = sub_steps(rec.model, p, FIT_AMPLITUDE_M, Friction.EXACT,
                                  FIT_FRICTION_VELOCITY, dt)
            except SimulationError as err:
                raise stopped(x, f"where {err}: check the runs' other settings and their SI "
                                 "units") from None
            out.append((coefficients(rec.model, p, FIT_FRICTION_VELOCITY), dt, n_sub))
        steps = sum(n_sub * n for (_, _, n_sub), n in zip(out, samples, strict=True))
        if spent["evaluations"] == max_evaluations or spent["steps"] + steps > max_steps:
            raise stopped(x, f"where the next evaluation needs {steps:.3g} steps, beyond the "
                             f"budget ({max_evaluations} evaluations or {max_steps:.3g} "
                             "steps): with the runs' other settings the model may not "
                             "describe these data (check them and their SI units), or the "
                             "budget is too small")
        spent["evaluations"] += 1
        spent["steps"] += steps
        return out

    def residuals(x):
        with np.errstate(over="ignore", invalid="ignore"):  # non-finite: refused below
            return _residuals(x)

    def _residuals(x):
        out = np.empty(rows)
        row = 0
        per_record = models(x)
        for r, sl, col, width in windows:
            rec = records[r]
            c, dt, n_sub = per_record[r]
            state = x[col: col + width] * STATE_SCALE[:width]
            n = sl.stop - sl.start
            sim = np.full((4, n), np.nan)  # a sample the kernel leaves unwritten is no data
            s0 = state.copy() if width == 4 else np.array([state[0], state[1], 0.0, 0.0])
            mode = initial_mode(rec.model, Friction.EXACT, *s0, c)
            integrator.integrate(s0, mode, c, dt, n_sub, -1.0, sim)
            lasers = 2 if rec.z2 is not None else 1
            off = x[offsets_col[r]: offsets_col[r] + lasers] * OFFSET_SCALE
            out[row: row + n] = (sim[0] + off[0] - rec.z1[sl]) / NOISE_SCALE
            row += n
            if rec.z2 is not None:
                out[row: row + n] = (sim[2] + off[1] - rec.z2[sl]) / NOISE_SCALE
                row += n
        if not np.all(np.isfinite(out)):  # a value far outside any bench (mu = 1e308, ...)
            raise stopped(x, "where the model's response is not finite (a parameter far "
                             "outside any bench: check the runs' settings and their SI units)")
        return out

    result = least_squares(residuals, x0, jac_sparsity=sparsity, method="trf",
                           bounds=(lower, np.inf), x_scale="jac", xtol=1e-8, ftol=1e-6,
                           gtol=1e-8, max_nfev=100)
    x = result.x
    final = params_of(x, records[0])
    values = {n: getattr(final, n) for n in fit}
    # the cost falls towards the bound and the fit stopped on it: the data want beyond it
    on_bound = [n for i, n in enumerate(fit)
                if x[i] - lower[i] <= AT_BOUND and result.grad[i] > 0]
    if on_bound:
        raise FitFailedError(
            f"drove {' and '.join(on_bound)} to the bound of the range after "
            f"{spent['evaluations']} model evaluations "
            f"({'; '.join(_bound_text(n, values[n]) for n in on_bound)}): with the runs' other "
            "settings the model cannot describe these data (check them and their SI units)",
            spent["evaluations"], spent["steps"])
    jac = result.jac.toarray() if hasattr(result.jac, "toarray") else result.jac
    dof = max(1, rows - columns)
    s2 = float(np.sum(result.fun**2)) / dof
    cov_p = _covariance(jac, s2)[: len(fit), : len(fit)] * np.outer(scale_params, scale_params)
    d = np.sqrt(np.diag(cov_p))
    stderr = {n: float(d[i]) for i, n in enumerate(fit)}
    corr = cov_p / np.outer(d, d) if np.all(d > 0) else np.full_like(cov_p, np.nan)

    rms = {}
    row = 0
    sq: dict[int, list[float]] = {}
    for r, sl, _, _ in windows:
        m = (2 if records[r].z2 is not None else 1) * (sl.stop - sl.start)
        sq.setdefault(r, []).extend((result.fun[row: row + m] * NOISE_SCALE) ** 2)
        row += m
    for r, rec in enumerate(records):
        rms[rec.name or f"run{r}"] = float(math.sqrt(np.mean(sq[r]))) if r in sq else math.nan
    warnings = []
    # pinv gives a zero variance along a direction the data do not constrain: no sensitivity
    # means not identifiable, never "known exactly".
    sensitivity = np.linalg.norm(jac[:, : len(fit)], axis=0)
    for i, name in enumerate(fit):
        if not sensitivity[i] > 1e-9 * max(float(sensitivity.max()), 1e-300):
            stderr[name] = math.nan
            warnings.append(f"{name} is not identifiable from these runs: the fit is insensitive "
                            "to it (its standard error is undefined)")
    resistances = {rec.parameters.R_l for rec in records if rec.model is Model.ETMD}
    if {"b_a", "C_em"} <= set(fit) and len(resistances) < 2:
        warnings.append("b_a and C_em cannot be separated without ETMD runs at two or more "
                        "load resistances (and a TMD run)")
    for i, a in enumerate(fit):
        for j in range(i + 1, len(fit)):
            if abs(corr[i, j]) > 0.95:
                warnings.append(f"{a} and {fit[j]} are strongly correlated ({corr[i, j]:+.2f})")
    offsets = {rec.name or f"run{r}": tuple(
        x[offsets_col[r]: offsets_col[r] + (2 if rec.z2 is not None else 1)] * OFFSET_SCALE)
        for r, rec in enumerate(records)}
    return Identification(final, values, stderr, corr, fit, rms, tuple(warnings),
                          bool(result.success), str(result.message), spent["evaluations"],
                          offsets, spent["steps"])


def _bound_text(name: str, value: float) -> str:
    unit = "" if Parameters.unit(name) == "1" else " " + Parameters.unit(name)
    return f"{name} = {value:.3g}{unit}, its range {LIMITS[name].describe()}{unit}"


def _covariance(jac: np.ndarray, s2: float) -> np.ndarray:
    """``s2 (J^T J)^+`` from the eigenvectors of ``J^T J``, directions whose eigenvalue is below
    pinv's cut-off dropped: positive semi-definite by construction (``pinv`` of a nearly
    singular normal matrix can return a slightly negative variance, whose square root numpy
    warns about), NaN where the eigen-solver fails."""
    try:
        eigenvalues, vectors = np.linalg.eigh(jac.T @ jac)
    except np.linalg.LinAlgError:
        return np.full((jac.shape[1], jac.shape[1]), np.nan)
    cut = jac.shape[1] * np.finfo(float).eps * max(float(eigenvalues.max(initial=0.0)), 0.0)
    kept = eigenvalues > cut
    return (vectors[:, kept] / eigenvalues[kept]) @ vectors[:, kept].T * s2


@dataclass(frozen=True)
class TensionCheck:
    """k_c and f_pt from the lower corners' load cells against the cable elongation."""

    k_c: float
    f_pt: float
    b_c: float
    rms_residual_n: float


def tension_check(t: np.ndarray, z1: np.ndarray, lower_tension: np.ndarray,
                  l_o: float) -> TensionCheck:
    """Least-squares fit of a lower corner's tension (N), the sum of its two segments,
    ``2 (f_pt + k_c (L - l_o) + b_c z v / L)``, to the measured displacement (independent of
    the dynamics: the cable elongation relation of eq. 3-5)."""
    z = np.asarray(z1, float)
    v = np.gradient(z, t)
    length = np.sqrt(l_o * l_o + z * z)  # inf, not OverflowError, for an absurd l_o
    design = np.column_stack([2 * (length - l_o), 2 * z * v / length, 2 * np.ones_like(z)])
    if not np.all(np.isfinite(design)):  # LAPACK would loop on it
        raise ParameterError(f"l_o = {l_o:g} m: the cables' elongation is not a number at "
                             "that length (a value far outside any bench)")
    coeffs, *_ = np.linalg.lstsq(design, np.asarray(lower_tension, float), rcond=None)
    residual = lower_tension - design @ coeffs
    return TensionCheck(k_c=float(coeffs[0]), f_pt=float(coeffs[2]), b_c=float(coeffs[1]),
                        rms_residual_n=float(np.sqrt(np.mean(residual**2))))
