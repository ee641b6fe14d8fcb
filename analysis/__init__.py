"""Pure science of cdpr-bench: parameters, the three models, simulation and settling time.

No hardware, no Qt, no file formats. Everything in SI units. The identification names (which
need scipy) are imported on first use, so that a simulation alone starts fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from analysis.decay_analysis import Backbone, Envelope, backbone, envelope
from analysis.models import Friction, Model
from analysis.parameters import ParameterError, Parameters
from analysis.settling import DEFAULT_BAND, Settling, estimate_equilibrium, settling_time
from analysis.simulation import (
    SimulationError,
    SimulationStatus,
    Trajectory,
    simulate,
    simulated_settling_time,
)

if TYPE_CHECKING:
    from analysis.identification import (
        DecayRecord,
        Identification,
        TensionCheck,
        identify,
        tension_check,
    )

_LAZY = {"DecayRecord", "Identification", "TensionCheck", "identify", "tension_check"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module("analysis.identification"), name)
    raise AttributeError(f"module 'analysis' has no attribute {name!r}")


__all__ = [
    "DEFAULT_BAND",
    "Backbone",
    "DecayRecord",
    "Envelope",
    "Friction",
    "Identification",
    "Model",
    "ParameterError",
    "Parameters",
    "Settling",
    "SimulationError",
    "SimulationStatus",
    "TensionCheck",
    "Trajectory",
    "backbone",
    "envelope",
    "estimate_equilibrium",
    "identify",
    "settling_time",
    "simulate",
    "simulated_settling_time",
    "tension_check",
]
