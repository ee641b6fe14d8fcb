"""Pure science of cdpr-bench: parameters, the three models, simulation and settling time.

No hardware, no Qt, no file formats. Everything in SI units.
"""

from analysis.decay_analysis import Backbone, Envelope, backbone, envelope
from analysis.identification import (
    DecayRecord,
    Identification,
    TensionCheck,
    identify,
    tension_check,
)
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
