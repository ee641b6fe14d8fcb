"""The settling time's uncertainty from an identification's covariance, by sampling.

The settling time is not a smooth function of the parameters (the damper's locking switches it
between branches), so a linearisation would be wrong near every switch: the identified
parameters are drawn from the multivariate normal distribution of their estimates (mean, standard
errors, correlations), draws outside a parameter's valid domain are redrawn, each draw is
simulated, and the 2.5 and 97.5 % quantiles give the 95 % interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from analysis.models import Model
from analysis.parameters import ParameterError, Parameters
from analysis.sweep import PointStatus, evaluate_point

MAX_SAMPLES = 5000
MAX_REDRAWS = 100
CORRELATION_TOLERANCE = 1e-3
"""Slack for symmetry, the unit diagonal and the smallest eigenvalue: ``identify --json`` prints
the matrix to four digits."""
MAX_RELATIVE_STDERR = 1.0
"""A standard error above the value's magnitude is refused: such an estimate does not know the
value's sign, its draws would be mostly redrawn at the domain's edge and the interval would
describe another bench (leave the parameter out of identify's ``--fit``)."""


@dataclass(frozen=True)
class IdentifiedValues:
    """Identified parameter values (SI) with their standard errors and correlation matrix."""

    names: tuple[str, ...]
    values: np.ndarray
    stderr: np.ndarray
    correlation: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.names)
        if self.values.shape != (n,) or self.stderr.shape != (n,):
            raise ValueError("values and stderr must have one entry per name")
        if self.correlation.shape != (n, n):
            raise ValueError(f"correlation must be {n} x {n}")
        if not (np.all(np.isfinite(self.stderr)) and np.all(self.stderr >= 0.0)):
            raise ValueError("standard errors must be finite and >= 0")
        _check_estimate(self.names, self.values, self.stderr, self.correlation)

    @property
    def covariance(self) -> np.ndarray:
        return self.correlation * np.outer(self.stderr, self.stderr)

    def as_dict(self) -> dict[str, float]:
        return dict(zip(self.names, self.values.tolist(), strict=True))

    def without(self, names: Sequence[str]) -> IdentifiedValues:
        """The same estimate marginalised over ``names`` removed (fixed by the user instead)."""
        keep = [k for k, n in enumerate(self.names) if n not in set(names)]
        return IdentifiedValues(tuple(self.names[k] for k in keep), self.values[keep],
                                self.stderr[keep], self.correlation[np.ix_(keep, keep)])


def _check_estimate(names: Sequence[str], values: np.ndarray, stderr: np.ndarray,
                    correlation: np.ndarray) -> None:
    """Refuse (ValueError, one line) what no estimate can be: non-finite values, a correlation
    matrix that is not one, a standard error larger than its value allows."""
    for name, value, error in zip(names, values, stderr, strict=True):
        if not math.isfinite(value):
            raise ValueError(f"{name} = {value}: not a finite value")
        if error > MAX_RELATIVE_STDERR * abs(value):
            raise ValueError(f"{name} = {value:.6g} with a standard error of {error:.3g}: the "
                             "error exceeds the value (not identified: leave it out of --fit)")
    if not np.all(np.isfinite(correlation)):
        raise ValueError("the correlation matrix holds a value that is not finite")
    tol = CORRELATION_TOLERANCE
    for i, a in enumerate(names):
        if abs(correlation[i, i] - 1.0) > tol:
            raise ValueError(f"the correlation of {a} with itself is {correlation[i, i]:g}, not 1")
        for j in range(i + 1, len(names)):
            r, r_t = correlation[i, j], correlation[j, i]
            if abs(r - r_t) > tol:
                raise ValueError(f"the correlation matrix is not symmetric: {a}, {names[j]} is "
                                 f"{r:g} but {names[j]}, {a} is {r_t:g}")
            if abs(r) > 1.0:
                raise ValueError(f"the correlation of {a} and {names[j]} is {r:g}: outside -1 to 1")
    if names:
        smallest = float(np.linalg.eigvalsh(0.5 * (correlation + correlation.T))[0])
        if smallest < -tol:
            raise ValueError(f"the correlation matrix is not positive semi-definite (eigenvalue "
                             f"{smallest:.3g}): no distribution has these correlations")


@dataclass(frozen=True)
class UncertainSettling:
    """Settling time (s) at the estimate and its 95 % interval over ``samples`` draws."""

    nominal_s: float
    low_s: float
    high_s: float
    samples: int
    settled_fraction: float
    """Share of the draws that settled within the duration (the others are left out)."""

    @property
    def half_width_s(self) -> float:
        return 0.5 * (self.high_s - self.low_s)

    def describe(self) -> str:
        if not math.isfinite(self.nominal_s):
            return "not settled"
        text = (f"{self.nominal_s:.2f} ± {self.half_width_s:.2g} s (95 %: {self.low_s:.2f} to "
                f"{self.high_s:.2f} s, {self.samples} draws)")
        if self.settled_fraction < 1.0:
            text += f", {1 - self.settled_fraction:.0%} of the draws never settled"
        return text


def draw(identified: IdentifiedValues, base: Parameters, count: int,
         rng: np.random.Generator) -> list[Parameters]:
    """``count`` parameter sets: ``base`` with the identified values drawn from their estimate."""
    if not 1 <= count <= MAX_SAMPLES:
        raise ValueError(f"count = {count}: must be from 1 to {MAX_SAMPLES}")
    drawn: list[Parameters] = []
    for _ in range(count * MAX_REDRAWS):
        x = rng.multivariate_normal(identified.values, identified.covariance,
                                    check_valid="ignore")
        try:
            drawn.append(base.replace(**dict(zip(identified.names, x.tolist(), strict=True))))
        except ParameterError:
            continue
        if len(drawn) == count:
            return drawn
    raise ValueError("the estimate's distribution lies mostly outside the parameters' domain")


def settling_uncertainty(
    model: Model,
    parameters: Parameters,
    identified: IdentifiedValues,
    *,
    samples: int = 100,
    seed: int = 0,
    **options: float,
) -> UncertainSettling:
    """Settling time at ``parameters`` and its 95 % interval over draws of ``identified``.

    ``options`` go to ``evaluate_point`` (z1_0, band, duration, rate).
    """
    rng = np.random.default_rng(seed)
    nominal = evaluate_point(model, parameters, **options)
    times = np.array([evaluate_point(model, p, **options).settling_time_s
                      for p in draw(identified, parameters, samples, rng)])
    settled = times[np.isfinite(times)]
    if nominal.status is not PointStatus.SETTLED or settled.size == 0:
        return UncertainSettling(math.nan, math.nan, math.nan, samples, settled.size / samples)
    low, high = np.quantile(settled, [0.025, 0.975])
    return UncertainSettling(nominal.settling_time_s, float(low), float(high), samples,
                             settled.size / samples)


def identified_from_summary(summary: Mapping) -> IdentifiedValues:
    """From the object ``cdpr-bench identify --json`` prints (``parameters``, ``correlation``)."""
    try:
        entries = summary["parameters"]
        names = tuple(entries)
        values = np.array([float(entries[n]["value"]) for n in names])
        stderr = np.array([float(entries[n]["stderr"]) for n in names])
        corr = summary["correlation"]
        order = [list(corr["names"]).index(n) for n in names]
        matrix = np.asarray(corr["matrix"], dtype=float)[np.ix_(order, order)]
    except (KeyError, TypeError, ValueError, IndexError) as err:
        raise ValueError(f"not the output of identify --json ({type(err).__name__}: {err})"
                         ) from None
    Parameters().replace(**dict(zip(names, values.tolist(), strict=True)))
    return IdentifiedValues(names, values, stderr, matrix)
