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

import dataclasses
from dataclasses import dataclass

import numba
import numpy as np

from analysis.integrator import damper_power, structure_power
from analysis.models import Friction
from analysis.simulation import Tally, Trajectory
from analysis.simulation_defaults import DEFAULT_FRICTION_VELOCITY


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


@numba.njit(cache=True, error_model="numpy")
def _integrals(t, z1, v1, z2, v2, b_c, b_f, l_o, c, force, v_eps, regularised):
    """Trapezoidal integrals (J) of the structure's and the damper's dissipated powers."""
    structure = 0.0
    damper = 0.0
    previous_s = previous_d = 0.0
    for k in range(t.size):
        p_s = structure_power(z1[k], v1[k], b_c, b_f, l_o)
        p_d = damper_power(v1[k] - v2[k], c, force, v_eps, regularised) if z2.size else 0.0
        if k:
            h = 0.5 * (t[k] - t[k - 1])
            structure += h * (p_s + previous_s)
            damper += h * (p_d + previous_d)
        previous_s, previous_d = p_s, p_d
    return structure, damper


def dissipation(run: Trajectory, friction_velocity: float = DEFAULT_FRICTION_VELOCITY
                ) -> Dissipation:
    """Energy dissipated by the damper and by the structure over ``run``.

    ``friction_velocity`` must be the one the run was simulated with when its friction is
    REGULARISED.
    """
    p = run.parameters
    empty = np.empty(0)
    z2 = run.z2 if run.z2 is not None else empty
    v2 = run.v2 if run.v2 is not None else empty
    structure, damper = _integrals(
        run.t, run.z1, run.v1, z2, v2, p.b_c, p.b_f, p.l_o, run.model.relative_damping(p),
        p.friction_force, friction_velocity, run.friction is Friction.REGULARISED)
    ends = [0, run.t.size - 1]  # the energy of the first and the last sample only
    first_last = dataclasses.replace(
        run, t=run.t[ends], z1=run.z1[ends], v1=run.v1[ends],
        z2=None if run.z2 is None else run.z2[ends], v2=None if run.v2 is None else run.v2[ends])
    energy = first_last.energy()
    return Dissipation(damper, structure, float(energy[0] - energy[1]))


def tallied_dissipation(tally: Tally) -> Dissipation:
    """``dissipation`` of the run that ``tally`` sums up (its integrals come from the kernel)."""
    energy = tally.ends.energy()
    return Dissipation(tally.damper_j, tally.structure_j, float(energy[0] - energy[-1]))
