"""Per-repetition variability of the simulated bench: what scatters between real release tests.

``BenchVariability`` says how much each thing scatters (SI); ``draw`` turns it, a seed and a
repetition number into a ``BenchTruth``: what the simulated bench actually does in that
repetition (the operator's release displacement and hold, the friction coefficient and the
pretension of the day, the zero drifts of the lasers and the load cells). The draw is a pure
function of (seed, repetition): repetition 3 is the same whether or not 1 and 2 were run.

* release displacement: normal about the protocol's, clipped at +-3 SD;
* hold: uniform within +-``hold_spread_s`` of the protocol's, at least 0;
* mu and f_pt: geometric random walks between repetitions, starting from the nominal value
  before repetition 1: ``x_k = x_nominal * exp(drift * (e_1 + ... + e_k))``, e_j standard normal;
* lasers (z1, z2) and load cells (1..4): each a zero drift at a constant rate (normal, SD given)
  over the repetition, from 0 at the start of the acquisition.

Defaults and where each figure comes from: ``docs/simulated-bench.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis import Parameters
from daq.config_file import ConfigFileError, Table, load_toml

CLIP_SD = 3.0
"""Release displacements are drawn from a normal clipped at this many standard deviations."""
MAX_REPETITION = 10_000
_WALK_STREAM = 1  # independent random streams of one seed: the walk steps, the per-repetition draws
_REPETITION_STREAM = 2


class VariabilityError(ValueError):
    """A variability specification outside its bounds; the message names the key."""


@dataclass(frozen=True)
class Bound:
    maximum: float
    unit: str
    description: str


BOUNDS: dict[str, Bound] = {
    "release_displacement_sd_m": Bound(
        0.005, "m", "SD of the operator's release displacement about the protocol's"),
    "hold_spread_s": Bound(
        10.0, "s", "half-width of the operator's hold time about the protocol's"),
    "mu_drift": Bound(0.5, "1", "relative SD of the per-repetition step of mu (random walk)"),
    "f_pt_drift": Bound(0.2, "1", "relative SD of the per-repetition step of f_pt (random walk)"),
    "laser_drift_sd_m_per_s": Bound(1e-6, "m/s", "SD of each laser's zero drift rate"),
    "load_cell_drift_sd_n_per_s": Bound(1e-3, "N/s", "SD of each load cell's zero drift rate"),
}
"""Every key of a variability specification: its largest accepted value (all are >= 0)."""


@dataclass(frozen=True)
class BenchVariability:
    """How much the simulated bench scatters between repetitions (all zero: not at all)."""

    release_displacement_sd_m: float = 0.0
    hold_spread_s: float = 0.0
    mu_drift: float = 0.0
    f_pt_drift: float = 0.0
    laser_drift_sd_m_per_s: float = 0.0
    load_cell_drift_sd_n_per_s: float = 0.0
    name: str = field(default="custom", compare=False)
    """Where it came from: ``default``, a file, a protocol (for the record, not compared)."""

    def __post_init__(self) -> None:
        for key, bound in BOUNDS.items():
            value = getattr(self, key)
            if not (isinstance(value, int | float) and math.isfinite(value)
                    and 0.0 <= value <= bound.maximum):
                raise VariabilityError(
                    f"variability {key} = {value!r}: must be in [0, {bound.maximum:g}] "
                    f"{bound.unit} ({bound.description})")

    @classmethod
    def default(cls) -> BenchVariability:
        """The documented defaults (docs/simulated-bench.md: the reasoning behind each)."""
        return cls(
            release_displacement_sd_m=0.5e-3,
            hold_spread_s=1.0,
            mu_drift=0.05,
            f_pt_drift=0.009,
            laser_drift_sd_m_per_s=7e-9,
            load_cell_drift_sd_n_per_s=1.2e-6,
            name="default",
        )

    @property
    def is_none(self) -> bool:
        return all(getattr(self, key) == 0.0 for key in BOUNDS)

    def as_dict(self) -> dict[str, float]:
        return {key: float(getattr(self, key)) for key in BOUNDS}

    @classmethod
    def from_table(cls, table: Table, name: str) -> BenchVariability:
        """Read the keys of BOUNDS (and ``preset = "default" | "none"``, the base for the keys
        not given) from a TOML table; ConfigFileError names the file and key."""
        preset = table.string("preset", "none", choices=["default", "none"])
        base = cls.default() if preset == "default" else cls()
        values = {key: table.number(key, getattr(base, key), minimum=0.0,
                                    maximum=BOUNDS[key].maximum) for key in BOUNDS}
        table.finish()
        return cls(**values, name=name)

    def check_release(self, displacement_m: float) -> None:
        """Refuse a release scatter so large that a drawn release might not be detected."""
        if CLIP_SD * self.release_displacement_sd_m > 0.5 * displacement_m:
            raise VariabilityError(
                f"variability release_displacement_sd_m = {self.release_displacement_sd_m:g} m "
                f"is too large for a release of {displacement_m:g} m (at most a sixth of it, so "
                "that every drawn release is still detected)")

    def draw(self, parameters: Parameters, displacement_m: float, hold_s: float, *,
             seed: int, repetition: int) -> BenchTruth:
        """What the bench does in ``repetition`` (from 1) of a series seeded with ``seed``."""
        if not 1 <= repetition <= MAX_REPETITION:
            raise VariabilityError(f"repetition {repetition}: must be in [1, {MAX_REPETITION}]")
        self.check_release(displacement_m)
        steps = np.zeros(2)
        for j in range(1, repetition + 1):
            steps += np.random.default_rng([seed, j, _WALK_STREAM]).standard_normal(2)
        rng = np.random.default_rng([seed, repetition, _REPETITION_STREAM])
        release = float(np.clip(rng.standard_normal(), -CLIP_SD, CLIP_SD))
        hold = float(rng.uniform(-1.0, 1.0))
        lasers = rng.standard_normal(2)
        cells = rng.standard_normal(4)
        return BenchTruth(
            seed=seed,
            repetition=repetition,
            release_displacement_m=displacement_m + self.release_displacement_sd_m * release,
            hold_s=max(0.0, hold_s + self.hold_spread_s * hold),
            mu=parameters.mu * math.exp(self.mu_drift * steps[0]),
            f_pt=parameters.f_pt * math.exp(self.f_pt_drift * steps[1]),
            laser_drift_m_per_s=tuple(float(v) for v in self.laser_drift_sd_m_per_s * lasers),
            load_cell_drift_n_per_s=tuple(
                float(v) for v in self.load_cell_drift_sd_n_per_s * cells),
            variability=self,
        )


def load_variability(path: Path | str) -> BenchVariability:
    """A variability file: the keys of a protocol's ``[variability]`` table at its top level."""
    path = Path(path)
    try:
        return BenchVariability.from_table(Table(path, "", load_toml(path)), name=str(path))
    except ConfigFileError as err:
        raise VariabilityError(str(err)) from None


def parse_variability(text: str) -> BenchVariability:
    """``default``, ``none`` or the path of a variability file (``--bench-variability``)."""
    if text == "default":
        return BenchVariability.default()
    if text == "none":
        return BenchVariability(name="none")
    return load_variability(text)


@dataclass(frozen=True)
class BenchTruth:
    """What the simulated bench did in one repetition (SI), recorded in the file as
    ``/entry/bench_truth`` so that an analysis can be checked against it."""

    seed: int
    repetition: int
    release_displacement_m: float
    """The operator's aim; the position at the release adds the hand's tremor."""
    hold_s: float
    mu: float
    f_pt: float
    laser_drift_m_per_s: tuple[float, ...]
    """z1, z2."""
    load_cell_drift_n_per_s: tuple[float, ...]
    """tension_1 .. tension_4."""
    variability: BenchVariability
    release_index: int = -1
    """First sample of the free decay; -1 when the operator releases on request."""
    release_z1_m: float = math.nan
    """True end-effector position at the release (without the lasers' offsets and noise)."""
    release_z2_m: float = math.nan

    def apply(self, parameters: Parameters) -> Parameters:
        """The model parameters the bench runs in this repetition."""
        return parameters.replace(mu=self.mu, f_pt=self.f_pt)

    def with_release(self, index: int, z1_m: float, z2_m: float) -> BenchTruth:
        return dataclasses.replace(self, release_index=index, release_z1_m=z1_m,
                                   release_z2_m=z2_m)

    def values(self) -> dict[str, float | int | tuple[float, ...]]:
        """The drawn and resulting values, by name (the file's datasets)."""
        return {name: getattr(self, name) for name in TRUTH_UNITS}

    def as_json(self) -> dict[str, object]:
        """``values`` for JSON: NaN (not known) as null, plus the variability it was drawn from."""
        def clean(v: object) -> object:
            if isinstance(v, tuple):
                return [clean(x) for x in v]
            return None if isinstance(v, float) and math.isnan(v) else v
        return {**{k: clean(v) for k, v in self.values().items()},
                "variability": {"name": self.variability.name, **self.variability.as_dict()}}

    @classmethod
    def from_values(cls, values: dict[str, object], variability: BenchVariability) -> BenchTruth:
        """The inverse of ``values`` (for the reader); KeyError or ValueError when damaged."""
        out: dict[str, object] = {}
        for name in TRUTH_UNITS:
            value = np.asarray(values[name])
            if name in _VECTORS:
                out[name] = tuple(float(v) for v in value.reshape(-1))
            elif name in _INTEGERS:
                out[name] = int(value)
            else:
                out[name] = float(value)
        return cls(**out, variability=variability)


TRUTH_UNITS = {
    "seed": "1", "repetition": "1", "release_displacement_m": "m", "hold_s": "s", "mu": "1",
    "f_pt": "N", "laser_drift_m_per_s": "m/s", "load_cell_drift_n_per_s": "N/s",
    "release_index": "sample", "release_z1_m": "m", "release_z2_m": "m",
}
"""Every value of a BenchTruth in the file, with its unit."""
_INTEGERS = ("seed", "repetition", "release_index")
_VECTORS = ("laser_drift_m_per_s", "load_cell_drift_n_per_s")
