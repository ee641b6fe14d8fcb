"""Damper tuning: the classical linear tunings and a global minimisation of the settling time.

Linearised primary system (docs/design.md): near z1 = 0 the eight cables act on the end
effector as a spring of stiffness ``K0 = dF/dz(0) = (8 f_pt + 4 T_w) / l_o`` (the cubic term of
the expansion vanishes at equilibrium) and their viscous force vanishes like ``z1^2``; with the
air friction neglected the primary is an undamped oscillator of mass ``m_e``, frequency
``w1 = sqrt(K0 / m_e)``. With the mass ratio ``m = m_a / m_e`` a damper of frequency ratio
``f = w_a / w1`` has ``k_a = m_a (f w1)^2``.

* Den Hartog (H-infinity of the forced response): ``f = 1/(1+m)``, ``zeta = sqrt(3m/(8(1+m)^3))``
  with Den Hartog's reference ``c = 2 zeta m_a w1`` (the primary's frequency).
* Free-decay optimum (largest slowest modal decay rate, the two modes coalescing):
  ``f = 1/(1+m)``, ``zeta = sqrt(m/(1+m))`` with ``c = 2 zeta m_a w_a`` (the damper's frequency).
* ETMD: the load resistance that gives ``c``: ``R_l = C_em^2 / (c - b_a) - R_e`` where feasible.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from analysis.design_comparison import Design, DesignComparison, DesignSettling, compare_designs
from analysis.grid import (
    MAX_STUDY_RELEASES,
    GridAxis,
    GridError,
    check_adjustable,
    check_in_domain,
)
from analysis.models import Model
from analysis.parameters import Parameters
from analysis.refine import refine
from analysis.settling import DEFAULT_BAND
from analysis.settling_distribution import (
    STATISTICS,
    DesignLimits,
    GiveUp,
    RobustSettling,
    Sample,
    Uncertainty,
    robust_settling,
)
from analysis.simulation_defaults import DEFAULT_DURATION_S, DEFAULT_RATE_HZ
from analysis.sweep import TASK_SECONDS, PointStatus, SweepSpec, chunk_size, evaluate_point
from analysis.uncertainty import IdentifiedValues

DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "m_a": (0.01, 0.2), "k_a": (2.0, 40.0), "b_a": (0.0, 1.0), "mu": (0.0, 0.2),
    "C_em": (0.0, 10.0), "R_l": (0.0, 200.0),
}
"""Search ranges (SI) of the damper's parameters when no bounds are given."""
MAX_EVALUATIONS = 20_000
OPEN_CIRCUIT_OHM = 1e6
"""Load resistance standing for an open coil circuit (a nearest feasible R_l)."""


@dataclass(frozen=True)
class LinearPrimary:
    """The end effector linearised about equilibrium: mass (kg), stiffness (N/m), w1 (rad/s)."""

    mass_kg: float
    stiffness_n_per_m: float

    @property
    def frequency_rad_s(self) -> float:
        return math.sqrt(self.stiffness_n_per_m / self.mass_kg)


def linear_primary(p: Parameters) -> LinearPrimary:
    return LinearPrimary(p.m_e, p.linear_stiffness)


def den_hartog(mass_ratio: float) -> tuple[float, float]:
    """(frequency ratio, damping ratio ``c / (2 m_a w1)``) of Den Hartog's tuning."""
    m = mass_ratio
    return 1.0 / (1.0 + m), math.sqrt(3.0 * m / (8.0 * (1.0 + m) ** 3))


def free_decay_optimum(mass_ratio: float) -> tuple[float, float]:
    """(frequency ratio, damping ratio ``c / (2 m_a w_a)``) maximising the slowest modal decay
    rate."""
    m = mass_ratio
    return 1.0 / (1.0 + m), math.sqrt(m / (1.0 + m))


@dataclass(frozen=True)
class ClassicalTuning:
    """A linear tuning as parameter changes; ``feasible`` False when the ETMD's coil cannot give
    the viscous coefficient (then ``changes`` holds the nearest feasible R_l, ``note`` says)."""

    name: str
    frequency_ratio: float
    damping_ratio: float
    viscous_n_s_per_m: float
    changes: dict[str, float]
    feasible: bool
    note: str


def classical_tunings(model: Model, p: Parameters) -> list[ClassicalTuning]:
    """Den Hartog's and the free-decay tuning of ``k_a`` and ``b_a`` (TMD) or ``R_l`` (ETMD)."""
    if not model.has_damper:
        raise GridError("the classical tunings need a damper (tmd or etmd)")
    primary = linear_primary(p)
    w1 = primary.frequency_rad_s
    m = p.m_a / p.m_e
    tunings = []
    rules = (("den_hartog", den_hartog, 1.0), ("free_decay", free_decay_optimum, None))
    for name, rule, reference in rules:
        f, zeta = rule(m)
        k_a = p.m_a * (f * w1) ** 2
        # damping ratio relative to the primary's frequency (Den Hartog) or the damper's
        c = 2.0 * zeta * p.m_a * w1 * (reference if reference is not None else f)
        feasible, note = True, ""
        if model is Model.TMD:
            changes = {"k_a": k_a, "b_a": c}
        else:
            electrical = c - p.b_a
            r_l = p.C_em**2 / electrical - p.R_e if electrical > 0.0 else -1.0
            if electrical <= 0.0:
                feasible, r_l = False, OPEN_CIRCUIT_OHM
                note = (f"needs c = {c:.4g} N s/m, below b_a = {p.b_a:.4g}: infeasible, "
                        f"nearest is the open circuit (R_l = {OPEN_CIRCUIT_OHM:g} ohm)")
            elif r_l < 0.0:
                feasible, r_l = False, 0.0
                note = (f"needs c = {c:.4g} N s/m, above b_a + C_em^2/R_e = "
                        f"{p.b_a + p.C_em**2 / p.R_e:.4g}: infeasible, nearest is R_l = 0")
            changes = {"k_a": k_a, "R_l": r_l}
        tunings.append(ClassicalTuning(name, f, zeta, c, changes, feasible, note))
    return tunings


OBJECTIVES = ("nominal", *STATISTICS)
"""What a tuning minimises: the nominal release's settling time, or a statistic of the
distribution over the uncertain quantities."""
START_DESIGNS = 15
"""The nominal tuning's designs that join a statistic's coarse grid as starting points."""
VALLEY_FACTOR = 2.0
"""A nominal design settling within this factor of the nominal optimum lies in its valley."""
ROUND_DESIGNS = 4
"""Designs a worker releases in each round of the coarse grid beyond the optimiser's first
population (each round given up above what the rounds before found)."""
EXPLORERS = 3
"""One design in this many of a statistic's first population is a Latin-hypercube design."""
REFINE_SHARE = 0.5
"""The share of the optimiser's designs left to the local refinement of its best design (with
whatever the optimiser leaves unused; less when the optimiser would have no generation)."""
SECONDS_PER_RELEASE = 0.01
"""About what one release costs on the sweep's kernel (s): sizes the executor's tasks."""


@dataclass(frozen=True)
class Evaluation:
    """One evaluated design: the varied parameters (SI), the objective's value (s, NaN if never
    settled) and the design under uncertainty (its nominal release, distribution, limits)."""

    parameters: dict[str, float]
    settling_time_s: float
    status: PointStatus
    robust: RobustSettling | None = None

    @property
    def infeasible(self) -> bool:
        return bool(self.robust is not None and self.robust.broken)

    @property
    def given_up_above_s(self) -> float | None:
        """Set when its releases were given up: the objective exceeds this (s)."""
        if self.robust is None or self.robust.distribution is None:
            return None
        return self.robust.distribution.given_up_above_s

    @property
    def simulated_s(self) -> float:
        """How long its distribution's releases were simulated (s; 0 without one)."""
        if self.robust is None or self.robust.distribution is None:
            return 0.0
        return self.robust.distribution.simulated_s


@dataclass(frozen=True)
class Tuning:
    """Result of ``tune``: the best design found, the coarse grid's best, every evaluation."""

    best: Evaluation
    grid_best: Evaluation
    evaluations: list[Evaluation]
    message: str

    @property
    def simulated_s(self) -> float:
        """How long the designs' distributions were simulated in all (s)."""
        return sum(e.simulated_s for e in self.evaluations)

    @property
    def given_up(self) -> int:
        """The designs whose releases were given up."""
        return sum(e.given_up_above_s is not None for e in self.evaluations)


def check_bounds(model: Model, bounds: Mapping[str, tuple[float, float]]) -> None:
    """Raise GridError for a parameter a tuning cannot vary or a range it cannot search."""
    if not bounds:
        raise GridError("nothing to vary")
    for name, (low, high) in bounds.items():
        check_adjustable(model, name)
        if not (math.isfinite(low) and math.isfinite(high)) or not low < high:
            raise GridError(f"bounds {name}={low:g}:{high:g}: need finite LO < HI")
        check_in_domain(name, low, high, f"bounds {name}={low:g}:{high:g}")


def coarse_grid_points(dimensions: int, grid_points: int | None = None) -> int:
    """Points per axis of the coarse grid: ``grid_points``, or about 50 in all by default."""
    return grid_points or max(3, round(50 ** (1.0 / dimensions)))


@dataclass(frozen=True)
class TuningSpec:
    """A tuning: minimise the settling time of ``model`` over ``bounds`` (name -> (low, high),
    SI) from ``base``, with ``max_evaluations`` simulations in all, coarse grid included.

    Checked on construction (GridError), before anything is computed: the bounds, the
    evaluations, the grid and the cost of its corners.
    """

    model: Model
    base: Parameters
    bounds: Mapping[str, tuple[float, float]]
    grid_points: int | None = None
    """Coarse-grid points per axis (default: about 50 in all)."""
    max_evaluations: int = 400
    seed: int = 1
    z1_0: float = 0.03
    band: float = DEFAULT_BAND
    duration: float = DEFAULT_DURATION_S
    rate: float = DEFAULT_RATE_HZ
    uncertainty: Uncertainty | None = None
    """What the design's settling time is a distribution over (None: nothing)."""
    objective: str = "nominal"
    """``nominal`` or a statistic of ``uncertainty`` (``median``, ``p90``, ...)."""
    limits: DesignLimits = field(default_factory=DesignLimits)
    give_up: bool = True
    """A statistic's tuning stops releasing a trial design once its statistic provably exceeds
    the value of the population member it would replace (differential evolution keeps a trial
    only when it is no worse): the same decisions, less work. False: every design in full."""

    def __post_init__(self) -> None:
        check_bounds(self.model, self.bounds)
        if self.objective not in OBJECTIVES:
            raise GridError(f"objective {self.objective!r}: one of {', '.join(OBJECTIVES)}")
        if self.objective != "nominal" and self.uncertainty is None:
            raise GridError(f"objective {self.objective}: a distribution needs an uncertainty "
                            "(--over, --protocol)")
        if self.uncertainty is not None:
            self.uncertainty.check(self.model, self.names, base=self.base, z1_0=self.z1_0,
                                   duration=self.duration, rate=self.rate)
            points = self.max_evaluations * self.uncertainty.size
            if points > MAX_STUDY_RELEASES:
                raise GridError(f"{self.max_evaluations} designs x {self.uncertainty.size} "
                                f"samples = {points} releases: at most {MAX_STUDY_RELEASES}")
        if not 1 <= self.max_evaluations <= MAX_EVALUATIONS:
            raise GridError(f"max_evaluations = {self.max_evaluations}: must be from 1 to "
                            f"{MAX_EVALUATIONS}")
        grid = self.grid
        if grid.size > self.max_evaluations:
            raise GridError(f"the coarse grid ({grid.size} points) exceeds max_evaluations "
                            f"({self.max_evaluations})")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.bounds)

    @property
    def grid(self) -> SweepSpec:
        """The coarse grid the optimiser starts from (a sweep, checked like one)."""
        n_axis = coarse_grid_points(len(self.bounds), self.grid_points)
        return SweepSpec(self.model, self.base,
                         tuple(GridAxis(n, lo, hi, n_axis) for n, (lo, hi) in self.bounds.items()),
                         self.z1_0, self.band, self.duration, self.rate)

    @property
    def options(self) -> dict[str, float]:
        """The release, band, duration and rate of every simulation (``evaluate_point``)."""
        return {"z1_0": self.z1_0, "band": self.band, "duration": self.duration,
                "rate": self.rate}

    @property
    def robust(self) -> bool:
        """Whether the designs are judged under uncertainty or limits (not one release)."""
        return self.objective != "nominal" or self.limits.any

    def samples(self) -> list[Sample]:
        """The samples every design is released at for the objective (none: nominal)."""
        if self.objective == "nominal" or self.uncertainty is None:
            return []
        return self.uncertainty.without(self.names).samples(self.base)

    def nominal(self) -> TuningSpec:
        """The same tuning of the nominal release (the tolerance ignored)."""
        return dataclasses.replace(self, objective="nominal")


def first_population(dimensions: int, objective: str, evaluated: int) -> tuple[int, int]:
    """(the best of ``evaluated`` designs, the Latin-hypercube designs over the whole box) that
    make the optimiser's first population: fifteen a parameter (scipy's smallest is five, the
    nominal's fewer with fewer evaluated), a statistic's with a share ``1 / EXPLORERS`` of
    explorers (its valley need not lie where the grid and the nominal tuning put the others)."""
    full = max(5, 15 * dimensions)
    if objective not in STATISTICS:
        best = min(full, evaluated)
        return best, max(5, best) - best
    best = min(full - full // EXPLORERS, evaluated)
    return best, full - best


def _penalised(e: Evaluation, duration: float) -> float:
    """Objective: the value, twice the duration for a design that never settled, three times
    (and its excess) for one that breaks a limit; for a design given up above a value, the
    least value above it."""
    if e.given_up_above_s is not None:
        return math.nextafter(e.given_up_above_s, math.inf)
    if e.infeasible:
        return 3.0 * duration * (1.0 + sum(b.excess for b in e.robust.broken))
    return e.settling_time_s if e.status is PointStatus.SETTLED else 2.0 * duration


def evaluation(parameters: dict[str, float], robust: RobustSettling, objective: str
               ) -> Evaluation:
    """The evaluation of a design judged by ``objective``."""
    if robust.distribution is not None and robust.distribution.given_up_above_s is not None:
        return Evaluation(parameters, math.nan, PointStatus.NOT_SETTLED, robust)
    value = robust.value(objective)
    settled = math.isfinite(value)
    return Evaluation(parameters, value if settled else math.nan,
                      PointStatus.SETTLED if settled else PointStatus.NOT_SETTLED, robust)


def _evaluate_vectors(model: Model, base: Parameters, names: tuple[str, ...],
                      xs: Sequence[Sequence[float]], samples: Sequence[Sample],
                      options: Mapping[str, float], objective: str, limits: DesignLimits,
                      above_s: Sequence[float]) -> list[Evaluation]:
    """Each design vector released nominally (objective ``nominal``) or over ``samples``,
    checked against ``limits`` (one executor task: designs batched with all their samples);
    a statistic's releases given up once it provably exceeds the design's ``above_s`` (s; only
    below the duration, where every penalised value above it is above it)."""
    out = []
    for x, above in zip(xs, above_s, strict=True):
        changes = dict(zip(names, map(float, x), strict=True))
        p = base.replace(**changes)
        if objective == "nominal" and not limits.any:
            point = evaluate_point(model, p, **options)
            out.append(Evaluation(changes, point.settling_time_s, point.status))
            continue
        options_ = dict(options)
        z1_0 = options_.pop("z1_0")
        give_up = (GiveUp(objective, above) if objective in STATISTICS
                   and above < options_["duration"] else None)
        robust = robust_settling(model, p, samples, z1_0=z1_0, nominal=objective == "nominal",
                                 limits=limits, give_up=give_up, **options_)
        out.append(evaluation(changes, robust, objective))
    return out


def tune(
    spec: TuningSpec,
    executor: Executor | None = None,
    *,
    workers: int = 1,
    progress: Callable[[int, int, float], None] | None = None,
    starts: Sequence[Mapping[str, float]] = (),
    priority: Sequence[Mapping[str, float]] = (),
) -> Tuning:
    """Minimise the objective over ``spec.bounds``.

    The coarse grid is evaluated first, then the designs ``starts`` (say the best of a nominal
    tuning); the best of all and, for a statistic, Latin-hypercube designs over the whole box
    (its valley may lie outside the nominal ones: ``first_population``) seed scipy's differential
    evolution (no gradient polish: the settling time is not smooth); a share ``REFINE_SHARE``
    of the designs, with what it leaves, then refines its best design locally (a (1+1)-CMA
    evolution strategy, ``analysis.refine``: it follows a narrow oblique valley), until
    ``spec.max_evaluations`` designs in all. Each design is released at every sample of the
    objective (``spec.samples``) on the sweep's kernel, a task holding whole designs.
    A statistic's tuning (``spec.give_up``) gives a design up once its statistic provably
    exceeds what it must beat: on the grid and the starts, released in rounds (the designs of
    ``priority`` first, in its order, say the nominal tuning's ranking, then the starts), the
    value of the population's last member and the grid's best known so far; in the optimiser,
    the member a trial would replace. No decision changes: the same designs, the same optimum.
    ``executor``: any ``concurrent.futures.Executor`` (None evaluates in this process);
    ``workers`` only sizes its tasks.
    """
    from scipy.optimize import differential_evolution

    base, bounds, options = spec.base, spec.bounds, spec.options
    max_evaluations, duration = spec.max_evaluations, spec.duration
    names = spec.names
    samples = spec.samples()
    grid_spec = spec.grid
    evaluations: list[Evaluation] = []
    known: dict[tuple[float, ...], Evaluation] = {}
    start = time.perf_counter()
    seconds_per_design = SECONDS_PER_RELEASE * max(1, len(samples))

    def evaluate(new: list[tuple[float, ...]], above_s: Sequence[float] | None = None) -> None:
        """Evaluate the design vectors ``new`` (in tasks of whole designs), in their order,
        each given up above its ``above_s`` (None: none given up)."""
        batch = (spec.model, base, names)
        rest = (samples, options, spec.objective, spec.limits)
        above = [math.inf] * len(new) if above_s is None or not spec.give_up else list(above_s)
        if executor is None:
            size = max(1, math.ceil(TASK_SECONDS / seconds_per_design))
            results = (_evaluate_vectors(*batch, new[k:k + size], *rest, above[k:k + size])
                       for k in range(0, len(new), size))
        else:
            size = chunk_size(len(new), workers, seconds_per_design)
            futures = [executor.submit(_evaluate_vectors, *batch, new[k:k + size], *rest,
                                       above[k:k + size])
                       for k in range(0, len(new), size)]
            results = (f.result() for f in futures)
        for chunk in results:
            for e in chunk:
                key = tuple(e.parameters[n] for n in names)
                known[key] = e
                evaluations.append(e)
            if progress is not None:
                progress(min(len(evaluations), max_evaluations), max_evaluations,
                         time.perf_counter() - start)

    grid_keys = [tuple(getattr(grid_spec.parameters_at(i), n) for n in names)
                 for i in range(grid_spec.size)]
    if progress is not None:
        progress(0, max_evaluations, 0.0)
    seeds = [tuple(float(d[n]) for n in names) for d in starts]
    fresh = list(dict.fromkeys(k for k in seeds if k not in set(grid_keys)))
    fresh = fresh[:max(0, max_evaluations - len(grid_keys))]
    first = [tuple(float(d[n]) for n in names) for d in priority] + fresh
    rank = {k: i for i, k in reversed(list(enumerate(first)))}
    candidates = grid_keys + fresh
    keep = first_population(len(names), spec.objective, len(candidates))[0]
    if not spec.give_up or spec.objective not in STATISTICS or len(candidates) <= keep:
        evaluate(candidates)
    else:
        ordered = sorted(candidates, key=lambda k: rank.get(k, len(rank)))
        evaluate(ordered[:keep])
        grid = set(grid_keys)
        step = ROUND_DESIGNS * max(1, workers)
        for k in range(keep, len(ordered), step):
            exact = [(_penalised(known[c], duration), c in grid) for c in ordered[:k]
                     if known[c].given_up_above_s is None]
            last = sorted(v for v, _ in exact)[keep - 1] if len(exact) >= keep else math.inf
            grid_best = min((v for v, on_grid in exact if on_grid), default=math.inf)
            batch = ordered[k:k + step]
            evaluate(batch, [max(last, grid_best)] * len(batch))
        evaluations[:] = [known[c] for c in candidates]
    low, high = [bounds[n][0] for n in names], [bounds[n][1] for n in names]

    def objective_values(xs: list[np.ndarray], above_s: Sequence[float]) -> list[float]:
        """The penalised objective of each design, or a value above its ``above_s`` when it
        provably exceeds it."""
        keys = [tuple(np.clip(x, low, high).tolist()) for x in xs]
        needed: dict[tuple[float, ...], float] = {}
        for key, above in zip(keys, above_s, strict=True):
            given_up = known[key].given_up_above_s if key in known else None
            if key not in known or (given_up is not None and given_up < above):
                needed[key] = max(above, needed.get(key, -math.inf))
        evaluate(list(needed), list(needed.values()))
        return [_penalised(known[k], duration) for k in keys]

    members: list[np.ndarray] = []
    """The population's values after the last generation: a trial replaces the member of
    its index only when no worse, so it may be given up above that member's value."""

    def mapper(_func, iterable):  # scipy's ``workers``: evaluate a generation at once
        xs = list(iterable)
        if not members:  # the initial population, its best then swapped to the front
            values = objective_values(xs, [math.inf] * len(xs))
            first = np.array(values)
            best = int(np.argmin(first))
            first[[0, best]] = first[[best, 0]]
            members.append(first)
            return values
        return objective_values(xs, members[-1])

    def generation_done(intermediate_result) -> None:
        members.append(np.array(intermediate_result.population_energies, dtype=float))

    from scipy.stats import qmc

    d = len(names)
    scores = np.array([_penalised(e, duration) for e in evaluations])
    evaluated, explorers = first_population(d, spec.objective, len(evaluations))
    population = evaluated + explorers
    remaining = max_evaluations - len(evaluations) - explorers
    remaining -= min(math.floor(REFINE_SHARE * remaining), max(0, remaining - population))
    message = (f"no differential evolution: its explorers and one generation need "
               f"{explorers + population} designs, {max_evaluations - len(evaluations)} left "
               "after the coarse grid and the starts")
    if remaining >= population:
        order = np.argsort(scores, kind="stable")[:evaluated]
        init = [[evaluations[k].parameters[n] for n in names] for k in order]
        unit = qmc.LatinHypercube(d=d, seed=spec.seed).random(explorers)
        init += qmc.scale(unit, low, high).tolist() if explorers else []
        outcome = differential_evolution(
            lambda x: math.nan, [bounds[n] for n in names], init=np.array(init),
            maxiter=remaining // population, polish=False, updating="deferred",
            workers=mapper, seed=spec.seed, tol=1e-6, callback=generation_done,
        )
        message = f"differential evolution: {outcome.message}"
    best = min(evaluations, key=lambda e: _penalised(e, duration))
    left = max_evaluations - len(evaluations)
    if left > 0:
        span = np.array(high) - np.array(low)

        def unit_objective(u: Sequence[float], above: float) -> float:
            return objective_values([np.array(low) + np.array(u) * span], [above])[0]

        start_value = _penalised(best, duration)
        u0 = (np.array([best.parameters[n] for n in names]) - low) / span
        local = refine(unit_objective, u0.tolist(), start_value, evaluations=left,
                       seed=spec.seed)
        best = min(evaluations, key=lambda e: _penalised(e, duration))
        message += (f"; local refinement of its best: {local.evaluations} designs, "
                    f"{local.improvements} kept (no worse), restarts {local.restarts}, "
                    f"{start_value:.4g} -> {_penalised(best, duration):.4g}")
    grid_best = min(evaluations[:grid_spec.size], key=lambda e: _penalised(e, duration))
    return Tuning(best, grid_best, evaluations, message)


def valley_starts(ranked: Sequence[Evaluation], bounds: Mapping[str, tuple[float, float]],
                  duration: float, count: int = START_DESIGNS) -> list[dict[str, float]]:
    """``count`` designs of a nominal tuning (``ranked``: best first) spread over its valley (the
    designs within ``VALLEY_FACTOR`` of the best): the best, then each the farthest (in the
    box's units) from those chosen; the next best fill up a valley of fewer designs. A robust
    valley lies inside the nominal one, not necessarily beside its optimum."""
    if not ranked:
        return []
    values = [_penalised(e, duration) for e in ranked]
    valley = [e for e, v in zip(ranked, values, strict=True) if v <= VALLEY_FACTOR * values[0]]
    low = np.array([lo for lo, _ in bounds.values()])
    span = np.array([hi for _, hi in bounds.values()]) - low
    units = np.array([[e.parameters[n] for n in bounds] for e in valley]) - low
    units /= span
    chosen = [0]
    nearest = np.linalg.norm(units - units[0], axis=1)
    while len(chosen) < min(count, len(valley)) and nearest.max() > 0.0:
        chosen.append(int(np.argmax(nearest)))
        nearest = np.minimum(nearest, np.linalg.norm(units - units[chosen[-1]], axis=1))
    picked = [valley[k] for k in chosen]
    picked += [e for e in ranked if not any(e is p for p in picked)][:count - len(picked)]
    return [e.parameters for e in picked]


@dataclass(frozen=True)
class TuningStudy:
    """Result of ``tuning_study``: the optimisation, the classical tunings, and the designs
    compared in this order: the reference (``spec.base``), the optimum, the coarse grid's best,
    each classical tuning (labelled with `` *`` when infeasible; its note says why), and, when
    the objective is a statistic, the nominal optimum. ``robust``: each design under the
    uncertainty and limits (None when the spec has neither), in the same order."""

    spec: TuningSpec
    tuning: Tuning
    baselines: list[ClassicalTuning]
    comparison: DesignComparison
    robust: tuple[RobustSettling | None, ...] = ()
    nominal_tuning: Tuning | None = None
    """The tuning of the nominal release, beside one of a statistic."""

    @property
    def reference(self) -> DesignSettling:
        return self.comparison.designs[0]

    @property
    def optimum(self) -> DesignSettling:
        return self.comparison.designs[1]

    @property
    def grid_best(self) -> DesignSettling:
        return self.comparison.designs[2]

    @property
    def baseline_designs(self) -> tuple[DesignSettling, ...]:
        """The classical tunings' designs, in the order of ``baselines``."""
        return self.comparison.designs[3:3 + len(self.baselines)]

    @property
    def nominal_optimum(self) -> DesignSettling | None:
        """The nominal tuning's best design (a statistic's tuning only)."""
        rest = self.comparison.designs[3 + len(self.baselines):]
        return rest[0] if rest else None

    def robust_of(self, design: DesignSettling) -> RobustSettling | None:
        """``design`` under the uncertainty and limits (None without)."""
        if not self.robust:
            return None
        return self.robust[self.comparison.designs.index(design)]

    @property
    def primary(self) -> LinearPrimary:
        return linear_primary(self.spec.base)

    @property
    def mass_ratio(self) -> float:
        """``m_a / m_e`` of the base parameters."""
        return self.spec.base.m_a / self.spec.base.m_e


def tuning_study(
    spec: TuningSpec,
    executor: Executor | None = None,
    *,
    workers: int = 1,
    progress: Callable[[int, int, float], None] | None = None,
    reference: str = "reference",
    identified: IdentifiedValues | None = None,
    samples: int = 100,
) -> TuningStudy:
    """``tune`` beside the classical tunings: every design (labelled ``reference`` for
    ``spec.base``) released with and without dry friction, with the 95 % interval over
    ``identified`` (what each design leaves uncertain; None: no interval), ranked; and, with an
    uncertainty or limits, each design's distribution and the limits it breaks. A statistic's
    tuning is accompanied by the nominal one (its optimum is one more design).

    GridError, before anything is computed, for a model without a damper.
    """
    baselines = classical_tunings(spec.model, spec.base)
    nominal_tuning, starts, priority = None, [], []
    robust_objective = spec.objective != "nominal"
    if robust_objective:  # cheap: one release a design; its best designs start the robust one
        nominal_tuning = tune(spec.nominal(), executor, workers=workers, progress=progress)
        ranked = sorted(nominal_tuning.evaluations, key=lambda e: _penalised(e, spec.duration))
        starts = valley_starts(ranked, spec.bounds, spec.duration)
        priority = [e.parameters for e in ranked]
    tuning = tune(spec, executor, workers=workers, progress=progress, starts=starts,
                  priority=priority)
    designs = [Design(reference),
               Design("robust optimum" if robust_objective else "optimum",
                      tuning.best.parameters),
               Design("coarse-grid best", tuning.grid_best.parameters)]
    designs += [Design(t.name if t.feasible else f"{t.name} *", t.changes) for t in baselines]
    if nominal_tuning is not None:
        designs.append(Design("nominal optimum", nominal_tuning.best.parameters))
    comparison = compare_designs(spec.model, spec.base, designs, identified=identified,
                                 samples=samples, **spec.options)
    robust: tuple[RobustSettling | None, ...] = ()
    if spec.uncertainty is not None or spec.limits.any:
        options = dict(spec.options)
        z1_0 = options.pop("z1_0")
        robust = tuple(
            robust_settling(spec.model, d.parameters,
                            [] if spec.uncertainty is None else
                            spec.uncertainty.without(list(d.design.changes)).samples(spec.base),
                            z1_0=z1_0, limits=spec.limits, **options)
            for d in comparison.designs)
    return TuningStudy(spec, tuning, baselines, comparison, robust, nominal_tuning)
