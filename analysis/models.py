"""The three configurations of the paper and the friction treatments, as enums."""

from __future__ import annotations

import enum

from analysis.parameters import Parameters


class Model(enum.Enum):
    """Which dynamic model: no damper (eq. 15), TMD (eq. 25-26) or ETMD (eq. 31-32)."""

    FREE = "free"
    TMD = "tmd"
    ETMD = "etmd"

    @property
    def has_damper(self) -> bool:
        return self is not Model.FREE

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """The parameters this model's equations use (the others have no effect)."""
        names = ["m_e", "b_f", "k_c", "b_c", "T_w", "l_o", "f_pt", "g"]
        if self.has_damper:
            names += ["m_a", "k_a", "b_a", "mu"]
        if self is Model.ETMD:
            names += ["C_em", "R_e", "R_l"]
        return tuple(names)

    def relative_damping(self, p: Parameters) -> float:
        """Viscous coefficient between end effector and damper mass, in N s/m.

        TMD: ``b_a``. ETMD: ``b_a + C_em^2 / (R_e + R_l)`` (eq. 31-32). FREE: 0.
        """
        if self is Model.FREE:
            return 0.0
        if self is Model.TMD:
            return p.b_a
        return p.b_a + p.electrical_damping


class Friction(enum.Enum):
    """Treatment of the damper's dry friction ``mu m_a g sign(v1 - v2)``.

    EXACT: true stick-slip. While stuck the two masses move as one as long as the friction force
    needed stays within ``mu m_a g``; slip otherwise; every switch is located inside the step.
    REGULARISED: ``sign(w)`` replaced by ``tanh(w / friction_velocity)``. It lets the damper creep
    when it should stick and changes settling times; it exists for comparison only.
    """

    EXACT = "exact"
    REGULARISED = "regularised"
