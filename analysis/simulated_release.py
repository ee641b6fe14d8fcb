"""One simulated release: the trajectory, its settling time and, from an identification, the
settling time's 95 % interval."""

from __future__ import annotations

from dataclasses import dataclass

from analysis.models import Friction, Model
from analysis.parameters import Parameters
from analysis.settling import DEFAULT_BAND, Settling
from analysis.simulation import Trajectory, simulate
from analysis.simulation_defaults import (
    DEFAULT_DURATION_S,
    DEFAULT_FRICTION_VELOCITY,
    DEFAULT_RATE_HZ,
)
from analysis.uncertainty import IdentifiedValues, UncertainSettling, settling_uncertainty


@dataclass(frozen=True)
class SimulatedRelease:
    """Result of ``simulate_release``."""

    trajectory: Trajectory
    settling: Settling
    uncertainty: UncertainSettling | None
    """None without identified values, or when the release did not settle."""


def simulate_release(
    model: Model,
    parameters: Parameters,
    *,
    z1_0: float = 0.03,
    z2_0: float | None = None,
    duration: float = DEFAULT_DURATION_S,
    rate: float = DEFAULT_RATE_HZ,
    band: float = DEFAULT_BAND,
    friction: Friction = Friction.EXACT,
    friction_velocity: float = DEFAULT_FRICTION_VELOCITY,
    stop_when_settled: bool = False,
    identified: IdentifiedValues | None = None,
    samples: int = 100,
) -> SimulatedRelease:
    """``simulate`` one release and its settling in ``band``; when it settled and
    ``identified`` holds values, their 95 % interval over ``samples`` draws (those releases
    are simulated as ``settling_uncertainty`` does: exact friction, z2(0) = z1(0)).

    ``stop_when_settled``: stop as soon as a proof shows the band is never left again.
    SimulationError for a system the integrator refuses.
    """
    trajectory = simulate(model, parameters, z1_0=z1_0, z2_0=z2_0, duration=duration,
                          rate=rate, friction=friction, friction_velocity=friction_velocity,
                          stop_band=band if stop_when_settled else None)
    settling = trajectory.settling(band)
    uncertainty = None
    if identified is not None and identified.names and settling.settled:
        uncertainty = settling_uncertainty(model, parameters, identified, samples=samples,
                                           z1_0=z1_0, band=band, duration=duration, rate=rate)
    return SimulatedRelease(trajectory, settling, uncertainty)
