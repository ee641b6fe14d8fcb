"""Pure science of cdpr-bench: parameters, the three models, simulation and settling time.

No hardware, no Qt, no file formats. Everything in SI units. The simulation names (which need
numba, and with it scipy) and the identification names (scipy) are imported on first use, so
that a command that only needs the parameters or the models starts fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from analysis.decay_analysis import Backbone, Envelope, backbone, envelope
from analysis.models import Friction, Model
from analysis.parameters import ParameterError, Parameters
from analysis.settling import DEFAULT_BAND, Settling, estimate_equilibrium, settling_time

if TYPE_CHECKING:
    from analysis.identification import (
        DecayRecord,
        Identification,
        TensionCheck,
        identify,
        tension_check,
    )
    from analysis.simulation import (
        SimulationError,
        SimulationStatus,
        Trajectory,
        simulate,
        simulated_settling_time,
    )

_LAZY = {
    **dict.fromkeys(("DecayRecord", "Identification", "TensionCheck", "identify",
                     "tension_check"), "analysis.identification"),
    **dict.fromkeys(("SimulationError", "SimulationStatus", "Trajectory", "simulate",
                     "simulated_settling_time"), "analysis.simulation"),
}
"""Name -> the module that defines it, imported on first use."""


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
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
