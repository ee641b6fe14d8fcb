"""Where the energy of a simulated decay goes: dissipated in the damper or in the structure.

The dissipated powers (W) of the models (docs/physics.md):

* structure: ``(8 b_c z1^2 / (l_o^2 + z1^2) + b_f) v1^2``, the cables' viscosity and air friction;
* damper: ``c w^2 + phi w`` with ``w = v1 - v2``, ``c`` its viscous coefficient (``b_a``, plus
  ``C_em^2 / (R_e + R_l)`` in the coil circuit of the ETMD) and ``phi`` the dry friction force:
  ``F |w|`` while slipping and zero while stuck (``w = 0``); ``F tanh(w / v_eps) w`` when
  regularised.

Both are integrated over the trajectory's samples (trapezoidal rule). The energy balance
``E(0) - E(end) = damper + structure`` is an independent check of both integrals (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.models import Friction
from analysis.simulation import DEFAULT_FRICTION_VELOCITY, Trajectory


@dataclass(frozen=True)
class Dissipation:
    """Energy (J) dissipated over a trajectory, by where it was dissipated."""

    damper_j: float
    structure_j: float
    lost_j: float
    """Mechanical energy lost, E(0) - E(end): equals the sum of the two up to quadrature error."""

    @property
    def damper_share(self) -> float:
        """Fraction of the dissipated energy that the damper dissipated (NaN if none was)."""
        total = self.damper_j + self.structure_j
        return self.damper_j / total if total > 0.0 else float("nan")

    @property
    def balance_error(self) -> float:
        """Relative mismatch of the energy balance, ``|damper + structure - lost| / lost``."""
        return abs(self.damper_j + self.structure_j - self.lost_j) / self.lost_j


def _trapezoid(t: np.ndarray, power: np.ndarray) -> float:
    return float(np.trapezoid(power, t)) if t.size > 1 else 0.0


def dissipation(run: Trajectory, friction_velocity: float = DEFAULT_FRICTION_VELOCITY
                ) -> Dissipation:
    """Energy dissipated by the damper and by the structure over ``run``.

    ``friction_velocity`` must be the one the run was simulated with when its friction is
    REGULARISED.
    """
    p = run.parameters
    z1, v1 = run.z1, run.v1
    cable = 8.0 * p.b_c * z1 * z1 / (p.l_o**2 + z1 * z1) + p.b_f
    structure = _trapezoid(run.t, cable * v1 * v1)
    damper = 0.0
    if run.z2 is not None and run.v2 is not None:
        w = v1 - run.v2
        if run.friction is Friction.REGULARISED:
            dry = p.friction_force * np.tanh(w / friction_velocity) * w
        else:
            dry = p.friction_force * np.abs(w)
        damper = _trapezoid(run.t, run.model.relative_damping(p) * w * w + dry)
    energy = run.energy()
    return Dissipation(damper, structure, float(energy[0] - energy[-1]))
