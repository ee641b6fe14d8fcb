"""A design's settling time as a distribution over what is not known exactly.

The uncertain quantities are ranges of model parameters or of the release displacement ``z0``
(both degrees of freedom released from it; the band is a fraction of each release's own
displacement, as the bench judges a record), sampled as a full-factorial grid or by a seeded
Latin hypercube, and optionally draws from an identification's covariance (one draw a sample,
or ``identified_draws`` of them alone). Each sample is one release on the sweep's kernel
(``evaluate_point``: no stored samples, the proofs' early stop).

Statistics are numpy's default (linear) percentiles over the samples, a sample that never
settled counting as infinitely long: a statistic that reaches one is infinite ("never").

>>> u = Uncertainty((UncertainRange("z0", 0.027, 0.033, 3),))
>>> [round(s["z0"], 3) for s in u.samples()]
[0.027, 0.03, 0.033]
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from analysis.grid import GridError, check_adjustable, check_in_domain, check_point_cost
from analysis.models import Model
from analysis.parameters import Parameters
from analysis.sweep import (
    PointResult,
    PointStatus,
    evaluate_point,
)
from analysis.uncertainty import IdentifiedValues, draw

RELEASE = "z0"
"""The name of the release displacement among the uncertain quantities (m)."""
MAX_SAMPLES = 1000
"""Largest number of samples of one design's distribution."""
MAX_RANGE_POINTS = 100
STATISTICS = ("min", "median", "p90", "max")
PERCENTILES = {"min": 0.0, "median": 50.0, "p90": 90.0, "max": 100.0}
FRAGILE_RATIO = 10.0
"""A design whose p90 exceeds its nominal settling time this many times is called fragile."""

Sample = dict[str, float]
"""One sample: uncertain name -> value (SI; ``z0`` the release displacement)."""


@dataclass(frozen=True)
class UncertainRange:
    """Quantity ``name`` (a model parameter or ``z0``) from ``low`` to ``high``: ``n`` evenly
    spaced values in a grid, or drawn (``n`` None) with the others by a Latin hypercube."""

    name: str
    low: float
    high: float
    n: int | None = None

    def __post_init__(self) -> None:
        what = f"{self.name}={self.low:g}:{self.high:g}" + ("" if self.n is None
                                                             else f":{self.n}")
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise GridError(f"--over {what}: LOW and HIGH must be finite")
        if not self.low < self.high:
            kind = "empty" if self.low == self.high else "reversed"
            raise GridError(f"--over {what}: {kind} range, LOW must be < HIGH")
        if self.n is not None and not 2 <= self.n <= MAX_RANGE_POINTS:
            raise GridError(f"--over {what}: N must be from 2 to {MAX_RANGE_POINTS}")

    @classmethod
    def parse(cls, text: str) -> UncertainRange:
        """From ``NAME=LOW:HIGH:N`` (a grid) or ``NAME=LOW:HIGH`` (drawn), SI."""
        name, sep, spec = text.partition("=")
        parts = spec.split(":")
        if not sep or len(parts) not in (2, 3) or not name.strip():
            raise GridError(f"--over {text!r}: expected NAME=LOW:HIGH:N (or NAME=LOW:HIGH with "
                            "--draws)")
        try:
            low, high = float(parts[0]), float(parts[1])
            n = int(parts[2]) if len(parts) == 3 else None
        except ValueError:
            raise GridError(f"--over {text!r}: LOW and HIGH must be numbers, N an integer"
                            ) from None
        return cls(name.strip(), low, high, n)

    def check(self, model: Model) -> None:
        """GridError unless ``model`` uses the parameter (or it is ``z0``) and the range stays
        in its domain (``z0``: one sign, never zero)."""
        what = f"--over {self.name}={self.low:g}:{self.high:g}"
        if self.name == RELEASE:
            if self.low <= 0.0 <= self.high:
                raise GridError(f"{what}: a release displacement range must not hold 0")
            return
        try:
            check_adjustable(model, self.name)
        except GridError as err:
            raise GridError(f"--over {self.name}: {err} (or {RELEASE}, the release)") from None
        check_in_domain(self.name, self.low, self.high, what)

    @property
    def values(self) -> np.ndarray:
        return np.linspace(self.low, self.high, self.n or 2)


@dataclass(frozen=True)
class Uncertainty:
    """What is not known of a design's release: ``ranges`` as a full-factorial grid, or, with
    ``draws``, that many Latin-hypercube samples of them (seeded); ``identified``: every sample
    also draws the identification's values from their covariance (``identified_draws``
    samples when there are no ranges)."""

    ranges: tuple[UncertainRange, ...] = ()
    draws: int | None = None
    seed: int = 0
    identified: IdentifiedValues | None = None
    identified_draws: int = 100

    def __post_init__(self) -> None:
        names = [r.name for r in self.ranges]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise GridError(f"--over {twice[0]} given twice")
        if self.draws is not None:
            if not 1 <= self.draws <= MAX_SAMPLES:
                raise GridError(f"--draws {self.draws}: must be from 1 to {MAX_SAMPLES}")
            if not self.ranges:
                raise GridError(f"--draws {self.draws}: give the ranges to draw from with "
                                "--over NAME=LOW:HIGH")
            gridded = [r for r in self.ranges if r.n is not None]
            if gridded:
                r = gridded[0]
                raise GridError(f"--over {r.name}={r.low:g}:{r.high:g}:{r.n} with --draws: the "
                                f"draws replace the grid, give {r.name}={r.low:g}:{r.high:g}")
        else:
            drawn = [r for r in self.ranges if r.n is None]
            if drawn:
                raise GridError(f"--over {drawn[0].name}={drawn[0].low:g}:{drawn[0].high:g}: "
                                "give its number of points N (or --draws N)")
        if self.size > MAX_SAMPLES:
            raise GridError(f"{self.size} samples a design: at most {MAX_SAMPLES} (fewer "
                            "points per --over, or --draws N)")
        if self.identified is not None and not self.ranges and not (
                1 <= self.identified_draws <= MAX_SAMPLES):
            raise GridError(f"{self.identified_draws} draws: must be from 1 to {MAX_SAMPLES}")

    @property
    def given(self) -> bool:
        """Whether anything is uncertain at all."""
        return bool(self.ranges) or bool(self.identified is not None and self.identified.names)

    @property
    def names(self) -> tuple[str, ...]:
        """The uncertain quantities, ranges first."""
        drawn = self.identified.names if self.identified is not None else ()
        return tuple(r.name for r in self.ranges) + tuple(drawn)

    @property
    def size(self) -> int:
        if self.draws is not None:
            return self.draws
        if self.ranges:
            return math.prod(r.n or 1 for r in self.ranges)
        return self.identified_draws if self.given else 0

    def check(self, model: Model, decided: Sequence[str] = (), *, base: Parameters,
              z1_0: float, duration: float, rate: float) -> None:
        """GridError for a range ``model`` cannot take, an uncertainty on a parameter the study
        decides (``decided``: varied, on a grid), or a corner too costly to integrate."""
        for r in self.ranges:
            r.check(model)
            if r.name in decided:
                raise GridError(f"--over {r.name}: it is a design parameter of this study "
                                "(varied), not an uncertainty")
        releases = [abs(z1_0)] + [max(abs(r.low), abs(r.high)) for r in self.ranges
                                  if r.name == RELEASE]
        check_point_cost(model, base, {r.name: (r.low, r.high) for r in self.ranges
                                       if r.name != RELEASE},
                         z1_0=max(releases), duration=duration, rate=rate)

    def as_dict(self) -> dict[str, object]:
        """JSON form of the ranges, draws and seed (the identified values are not kept)."""
        return {"ranges": [{"name": r.name, "low": r.low, "high": r.high, "n": r.n}
                           for r in self.ranges], "draws": self.draws, "seed": self.seed}

    @classmethod
    def from_dict(cls, data: object) -> Uncertainty:
        """The inverse of ``as_dict``, checked: a ValueError (or GridError) names what is
        wrong."""
        if not isinstance(data, dict) or set(data) != {"ranges", "draws", "seed"}:
            raise ValueError("uncertainty: not an object of ranges, draws, seed")
        ranges, draws, seed = data["ranges"], data["draws"], data["seed"]
        if not isinstance(ranges, list) or not ranges or not all(
                isinstance(r, dict) and set(r) == {"name", "low", "high", "n"} for r in ranges):
            raise ValueError("uncertainty ranges: not a list of objects of name, low, high, n")
        for what, value in [("draws", draws), ("seed", seed)] + [("n", r["n"]) for r in ranges]:
            if value is not None and (not isinstance(value, int) or isinstance(value, bool)):
                raise ValueError(f"uncertainty {what} {value!r}: not an integer")
        for r in ranges:
            if not isinstance(r["name"], str) or not all(
                    isinstance(r[k], (int, float)) and not isinstance(r[k], bool)
                    for k in ("low", "high")):
                raise ValueError(f"uncertainty range {r!r}: not a name and two numbers")
        return cls(tuple(UncertainRange(r["name"], float(r["low"]), float(r["high"]), r["n"])
                         for r in ranges), draws, 0 if seed is None else seed)

    def without(self, names: Sequence[str]) -> Uncertainty:
        """The same without the identified values ``names`` (chosen by a design)."""
        if self.identified is None:
            return self
        return Uncertainty(self.ranges, self.draws, self.seed, self.identified.without(names),
                           self.identified_draws)

    def samples(self, base: Parameters | None = None) -> list[Sample]:
        """The samples, in grid (C) order or draw order; identified values drawn about
        ``base`` (Table 1 by default) and redrawn outside their domain."""
        if self.draws is not None:
            from scipy.stats import qmc

            unit = qmc.LatinHypercube(d=len(self.ranges), seed=self.seed).random(self.draws)
            low = np.array([r.low for r in self.ranges])
            high = np.array([r.high for r in self.ranges])
            points = qmc.scale(unit, low, high) if len(self.ranges) else unit
            out = [dict(zip((r.name for r in self.ranges), map(float, row), strict=True))
                   for row in points]
        elif self.ranges:
            axes = np.meshgrid(*(r.values for r in self.ranges), indexing="ij")
            out = [dict(zip((r.name for r in self.ranges), map(float, values), strict=True))
                   for values in zip(*(a.ravel() for a in axes), strict=True)]
        else:
            out = [{} for _ in range(self.size)]
        if self.identified is not None and self.identified.names and out:
            other = self.identified.without([r.name for r in self.ranges])
            if other.names:
                rng = np.random.default_rng([self.seed, 1])
                drawn = draw(other, base or Parameters(), len(out), rng)
                for sample, p in zip(out, drawn, strict=True):
                    sample.update({n: getattr(p, n) for n in other.names})
        return out


def percentile(values: np.ndarray, q: float) -> float:
    """numpy's default (linear) percentile, an infinite value (never settled) included: the
    result is infinite whenever the interpolation involves one."""
    x = np.sort(np.asarray(values, dtype=float))
    rank = q / 100.0 * (x.size - 1)
    lo, hi = math.floor(rank), math.ceil(rank)
    if lo == hi or x[hi] == x[lo]:
        return float(x[lo])
    return float(x[lo] + (rank - lo) * (x[hi] - x[lo]))


@dataclass(frozen=True)
class SettlingDistribution:
    """The releases of one design over its samples: settling times (s, inf: never settled) and
    the damper's stroke (m) of each."""

    samples: tuple[Sample, ...]
    times_s: np.ndarray
    strokes_m: np.ndarray
    failed: int = 0
    """Samples the integrator refused (counted as never settled)."""
    simulated_s: float = 0.0
    """How long the releases were simulated in all (s)."""
    given_up_above_s: float | None = None
    """Set when the releases were given up once the statistic asked for provably exceeded it
    (s): then ``times_s`` is incomplete (NaN: not released or given up) and has no
    statistics."""

    @property
    def n(self) -> int:
        return len(self.samples)

    def statistic(self, name: str) -> float:
        """``min``, ``median``, ``p90`` or ``max`` (s; inf: never settled)."""
        if self.given_up_above_s is not None:
            raise ValueError(f"given up above {self.given_up_above_s:g} s: no statistics")
        return percentile(self.times_s, PERCENTILES[name])

    @property
    def not_settled(self) -> float:
        """Share of the samples that never settled."""
        return float(np.mean(~np.isfinite(self.times_s)))

    @property
    def worst(self) -> Sample:
        """The sample of the longest settling time (the first of equals), with its time."""
        k = int(np.argmax(self.times_s))
        return dict(self.samples[k], settling_time_s=float(self.times_s[k]))

    @property
    def stroke_m(self) -> float:
        """The largest stroke over the samples (m)."""
        return float(np.max(self.strokes_m))

    def as_dict(self) -> dict[str, object]:
        """JSON form: statistics in s (None: never settled), n, not_settled, worst."""
        worst = {k: (v if math.isfinite(v) else None) for k, v in self.worst.items()}
        out: dict[str, object] = {s: _seconds(self.statistic(s)) for s in STATISTICS}
        out.update(n=self.n, not_settled=self.not_settled, worst=worst,
                   stroke_m=self.stroke_m)
        return out

    def describe(self) -> str:
        """``median 1.07 s, p90 105 s, max 182 s (min 0.93 s; 21 samples)``."""
        text = ", ".join(f"{s} {_text(self.statistic(s))}" for s in ("median", "p90", "max"))
        text += f" (min {_text(self.statistic('min'))}; {self.n} samples"
        if self.not_settled:
            text += f", {self.not_settled:.0%} never settled"
        return text + ")"


def _seconds(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _text(seconds: float) -> str:
    return "never" if not math.isfinite(seconds) else f"{seconds:.3g} s"


def release_options(sample: Mapping[str, float], z1_0: float) -> tuple[dict[str, float], float]:
    """A sample's parameter changes and its release displacement (``z1_0`` unless it has one)."""
    changes = {k: v for k, v in sample.items() if k != RELEASE}
    return changes, float(sample.get(RELEASE, z1_0))


def evaluate_sample(model: Model, parameters: Parameters, sample: Mapping[str, float], *,
                    z1_0: float, **options: float) -> PointResult:
    """One release of ``parameters`` changed by ``sample`` (``options``: band, duration,
    rate)."""
    changes, z0 = release_options(sample, z1_0)
    return evaluate_point(model, parameters.replace(**changes), z1_0=z0, **options)


def samples_above(statistic: str, n: int) -> int:
    """How many of ``n`` samples longer than a time put ``statistic`` above it (the count from
    the sample ``percentile`` interpolates from up)."""
    return n - math.floor(PERCENTILES[statistic] / 100.0 * (n - 1))


@dataclass(frozen=True)
class GiveUp:
    """Stop releasing a design once ``statistic`` of its distribution provably exceeds
    ``above_s`` (s): ``samples_above`` of them longer, each release stopped outside the band
    after ``above_s``."""

    statistic: str
    above_s: float


def _interleaved(n: int) -> list[int]:
    """0, n-1, 1, n-2, ...: the grid's ends (its likely longest releases) first."""
    return [k // 2 if k % 2 == 0 else n - 1 - k // 2 for k in range(n)]


def settling_distribution(model: Model, parameters: Parameters, samples: Sequence[Sample], *,
                          z1_0: float, give_up: GiveUp | None = None, **options: float
                          ) -> SettlingDistribution:
    """Every sample released (one design, batched: one task of an executor), or, with
    ``give_up``, until its statistic provably exceeds ``give_up.above_s`` (the grid's ends
    first): then ``given_up_above_s`` is set; otherwise the releases given up on the way are
    released again in full, and the distribution is the same as without ``give_up``."""
    points: dict[int, PointResult] = {}
    simulated = 0.0
    if give_up is not None:
        need, longer = samples_above(give_up.statistic, len(samples)), 0
        for k in _interleaved(len(samples)):
            points[k] = evaluate_sample(model, parameters, samples[k], z1_0=z1_0,
                                        give_up_s=give_up.above_s, **options)
            simulated += np.nan_to_num(points[k].simulated_s)
            p = points[k]
            longer += p.status is not PointStatus.SETTLED or p.settling_time_s > give_up.above_s
            if longer >= need:
                times = np.array([math.nan if k not in points or points[k].gave_up else
                                  _time(points[k]) for k in range(len(samples))])
                return SettlingDistribution(
                    tuple(dict(s) for s in samples), times, np.full(len(samples), math.nan),
                    simulated_s=simulated, given_up_above_s=give_up.above_s)
    for k, s in enumerate(samples):
        if k not in points or points[k].gave_up:
            points[k] = evaluate_sample(model, parameters, s, z1_0=z1_0, **options)
            simulated += np.nan_to_num(points[k].simulated_s)
    ordered = [points[k] for k in range(len(samples))]
    times = np.array([_time(p) for p in ordered])
    strokes = np.array([p.stroke_m for p in ordered])
    failed = sum(p.status is PointStatus.FAILED for p in ordered)
    return SettlingDistribution(tuple(dict(s) for s in samples), times, strokes, failed,
                                float(simulated))


def _time(point: PointResult) -> float:
    return point.settling_time_s if point.status is PointStatus.SETTLED else math.inf


@dataclass(frozen=True)
class LimitBreach:
    """A design limit broken: its name, the design's largest value and the limit."""

    name: str
    value: float
    limit: float

    @property
    def excess(self) -> float:
        """By how much, relative to the limit."""
        return self.value / self.limit - 1.0

    def describe(self) -> str:
        unit = " m" if self.name == "stroke" else ""
        return f"{self.name} {self.value:.3g}{unit} > {self.limit:g}{unit}"


@dataclass(frozen=True)
class DesignLimits:
    """What a design may not exceed: the damper's stroke (m), the mass ratio ``m_a / m_e``."""

    stroke_m: float | None = None
    mass_ratio: float | None = None

    def __post_init__(self) -> None:
        for name in ("stroke_m", "mass_ratio"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise GridError(f"--limit {name.removesuffix('_m')}={value:g}: must be > 0")

    @property
    def any(self) -> bool:
        return self.stroke_m is not None or self.mass_ratio is not None

    def broken(self, parameters: Sequence[Parameters], strokes_m: Sequence[float]
               ) -> list[LimitBreach]:
        """The limits broken in any of the released ``parameters`` / ``strokes_m``."""
        out = []
        strokes = np.asarray(strokes_m, dtype=float)
        strokes = strokes[np.isfinite(strokes)]
        if self.stroke_m is not None and strokes.size and np.max(strokes) > self.stroke_m:
            out.append(LimitBreach("stroke", float(np.max(strokes)), self.stroke_m))
        if self.mass_ratio is not None and parameters:
            ratio = max(p.m_a / p.m_e for p in parameters)
            if ratio > self.mass_ratio:
                out.append(LimitBreach("mass_ratio", ratio, self.mass_ratio))
        return out

    def as_dict(self) -> dict[str, float | None]:
        return {"stroke": self.stroke_m, "mass_ratio": self.mass_ratio}


@dataclass(frozen=True)
class RobustSettling:
    """One design under uncertainty: its nominal release, its distribution (None without an
    uncertainty) and the limits it breaks."""

    parameters: Parameters
    nominal: PointResult | None
    distribution: SettlingDistribution | None
    broken: tuple[LimitBreach, ...] = field(default=())

    @property
    def nominal_s(self) -> float:
        """The nominal release's settling time (s; inf: never settled, NaN: not evaluated)."""
        if self.nominal is None:
            return math.nan
        return (self.nominal.settling_time_s if self.nominal.status is PointStatus.SETTLED
                else math.inf)

    def value(self, objective: str) -> float:
        """``nominal`` or a statistic of the distribution (s; inf: never settled)."""
        if objective == "nominal":
            return self.nominal_s
        if self.distribution is None:
            raise ValueError(f"objective {objective!r} needs an uncertainty")
        return self.distribution.statistic(objective)

    @property
    def fragile(self) -> bool:
        """Its p90 is more than FRAGILE_RATIO times its nominal settling time."""
        if self.distribution is None or not math.isfinite(self.nominal_s):
            return False
        return self.distribution.statistic("p90") > FRAGILE_RATIO * self.nominal_s

    def warning(self) -> str:
        """A sentence when the design is fragile, else empty."""
        if not self.fragile:
            return ""
        p90 = self.distribution.statistic("p90")
        return (f"its p90 ({_text(p90)}) is more than {FRAGILE_RATIO:g} times its nominal "
                f"settling time ({_text(self.nominal_s)}): the nominal value hides a long tail")


def robust_settling(model: Model, parameters: Parameters, samples: Sequence[Sample], *,
                    z1_0: float, nominal: bool = True, limits: DesignLimits | None = None,
                    give_up: GiveUp | None = None, **options: float) -> RobustSettling:
    """``parameters`` released at the nominal point (``nominal``) and over ``samples`` (none:
    no distribution), checked against ``limits``; ``give_up``: see ``settling_distribution``
    (a distribution given up is not checked against the limits)."""
    point = evaluate_point(model, parameters, z1_0=z1_0, **options) if nominal else None
    dist = (settling_distribution(model, parameters, samples, z1_0=z1_0, give_up=give_up,
                                  **options) if samples else None)
    broken: list[LimitBreach] = []
    if dist is not None and dist.given_up_above_s is not None:
        return RobustSettling(parameters, point, dist)
    if limits is not None and limits.any:
        released = [parameters.replace(**release_options(s, z1_0)[0]) for s in samples]
        strokes = [] if dist is None else list(dist.strokes_m)
        if point is not None:
            released.append(parameters)
            strokes.append(point.stroke_m)
        broken = limits.broken(released, strokes)
    return RobustSettling(parameters, point, dist, tuple(broken))
