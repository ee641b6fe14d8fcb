"""Parameter grids of a design study: axes over model parameters, checked where they enter.

>>> GridAxis.parse("k_a=4:40:5").values
array([ 4., 13., 22., 31., 40.])
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from analysis.models import Friction, Model
from analysis.parameters import ParameterError, Parameters
from analysis.simulation import SimulationError, sub_steps
from analysis.simulation_defaults import DEFAULT_FRICTION_VELOCITY

MAX_AXIS_POINTS = 1000
"""Largest number of points on one grid axis."""
MAX_GRID_POINTS = 100_000
"""Largest number of points of a whole grid (about 40 min on two cores at 50 ms a point)."""
MAX_AXES = 2
MAX_STUDY_RELEASES = 1_000_000
"""Largest releases of one study under uncertainty: designs x samples of a tuning, points x
samples of a sweep (about 1.5 h on two cores at 10 ms a release)."""
MAX_POINT_STEPS = 20_000_000
"""Largest number of integration steps one point of a study may take (about 1.5 s of one core;
Table 1 released for 1200 s at 500 Hz takes 600 000)."""

_STRUCTURE = ("m_e", "b_f", "k_c", "b_c", "T_w", "l_o", "f_pt")
_DAMPER = ("m_a", "k_a", "b_a", "mu")
_COIL = ("C_em", "R_e", "R_l")
ADJUSTABLE: dict[Model, tuple[str, ...]] = {
    Model.FREE: _STRUCTURE,
    Model.TMD: _STRUCTURE + _DAMPER,
    Model.ETMD: _STRUCTURE + _DAMPER + _COIL,
}
"""Parameters a design study may vary per model: those the model uses (g is not a design
parameter)."""


class GridError(ValueError):
    """A grid axis or study setting that cannot be computed (named in the message)."""


def check_adjustable(model: Model, name: str) -> None:
    """Raise GridError unless ``name`` is a parameter that ``model`` uses and a study may vary."""
    if name not in Parameters.names():
        raise GridError(f"unknown parameter {name!r}; known: {', '.join(Parameters.names())}")
    if name not in ADJUSTABLE[model]:
        raise GridError(
            f"{name!r} is not adjustable for the {model.value} model; adjustable: "
            f"{', '.join(ADJUSTABLE[model])}"
        )


def check_in_domain(name: str, low: float, high: float, what: str) -> None:
    """Raise GridError when ``[low, high]`` leaves the valid domain of parameter ``name``."""
    for value in (low, high):
        try:
            Parameters().replace(**{name: value})
        except ParameterError as err:
            raise GridError(f"{what} crosses the valid domain of {name}: {err}") from None


def check_point_cost(model: Model, base: Parameters, ranges: Mapping[str, tuple[float, float]],
                     *, z1_0: float, duration: float, rate: float) -> None:
    """Raise GridError when a point at a corner of ``ranges`` (name -> (low, high)) would need
    more than MAX_POINT_STEPS integration steps (a stiffness or mass far from the bench's)."""
    names = list(ranges)
    samples = math.floor(duration * rate + 1e-9) + 1
    for corner in itertools.product(*(ranges[n] for n in names)):
        values = dict(zip(names, corner, strict=True))
        at = ", ".join(f"{n}={v:g}" for n, v in values.items())
        try:
            n_sub = sub_steps(model, base.replace(**values), abs(z1_0), Friction.EXACT,
                              DEFAULT_FRICTION_VELOCITY, 1.0 / rate)
        except SimulationError as err:
            raise GridError(f"at {at} {err}: narrow the range or check its SI units") from None
        if n_sub * samples > MAX_POINT_STEPS:
            raise GridError(
                f"at {at} one simulation of {duration:g} s needs {n_sub * samples:.3g} "
                f"integration steps ({n_sub:.3g} per sample; at most {MAX_POINT_STEPS:.0e} per "
                "point): narrow the range or check its SI units")


@dataclass(frozen=True)
class GridAxis:
    """``n`` values of parameter ``name`` from ``start`` to ``stop`` (SI), evenly or
    geometrically (``log``) spaced."""

    name: str
    start: float
    stop: float
    n: int
    log: bool = False

    def __post_init__(self) -> None:
        what = f"grid {self.name}={self.start:g}:{self.stop:g}:{self.n}"
        if not math.isfinite(self.start) or not math.isfinite(self.stop):
            raise GridError(f"{what}: START and STOP must be finite")
        if not 1 <= self.n <= MAX_AXIS_POINTS:
            raise GridError(f"{what}: N must be from 1 to {MAX_AXIS_POINTS}")
        if self.n == 1 and self.start != self.stop:
            raise GridError(f"{what}: one point needs START = STOP")
        if self.n > 1 and not self.start < self.stop:
            kind = "empty" if self.start == self.stop else "inverted"
            raise GridError(f"{what}: {kind} range, START must be < STOP")
        if self.log and self.start <= 0.0:
            raise GridError(f"{what}: a logarithmic axis needs START > 0")

    @classmethod
    def parse(cls, text: str, log: bool = False) -> GridAxis:
        """From ``NAME=START:STOP:N`` (SI)."""
        name, sep, spec = text.partition("=")
        parts = spec.split(":")
        if not sep or len(parts) != 3 or not name.strip():
            raise GridError(f"grid {text!r}: expected NAME=START:STOP:N")
        try:
            start, stop = float(parts[0]), float(parts[1])
            n = int(parts[2])
        except ValueError:
            raise GridError(
                f"grid {text!r}: START and STOP must be numbers, N an integer") from None
        return cls(name.strip(), start, stop, n, log)

    @property
    def values(self) -> np.ndarray:
        """The axis values (SI), shape (n,)."""
        if self.n == 1:
            return np.array([self.start])
        if self.log:
            return np.geomspace(self.start, self.stop, self.n)
        return np.linspace(self.start, self.stop, self.n)

    def check(self, model: Model) -> None:
        """Raise GridError unless the axis is a valid range of a parameter ``model`` uses."""
        check_adjustable(model, self.name)
        check_in_domain(self.name, self.start, self.stop,
                        f"grid {self.name}={self.start:g}:{self.stop:g}:{self.n}")

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "start": self.start, "stop": self.stop, "n": self.n,
                "log": self.log}
