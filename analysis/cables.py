"""Forces, potential energy and tensions of the eight cables (paper eq. 1-21).

Plain NumPy arithmetic that works on scalars and arrays alike; ``register_jitable`` lets the
compiled simulation kernel call these same functions. All arguments SI (m, m/s, N, N/m, N s/m).

Each cable is a Kelvin-Voigt element of stiffness ``k_c`` and viscosity ``b_c`` from its anchor to
the end effector; at out-of-plane displacement ``z`` its length is ``L = sqrt(l_o^2 + z^2)``.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable


@register_jitable
def elongation(z, l_o):
    """Cable elongation ``L - l_o`` (m), written as ``z^2 / (L + l_o)`` to avoid cancellation."""
    return z * z / (np.sqrt(l_o * l_o + z * z) + l_o)


@register_jitable
def spring_force(z, k_c, T_w, l_o, f_pt):
    """Sum over the eight cables of the elastic force along z (eq. 16-19), in N.

    Four upper cables carry ``f_pt + T_w``, four lower ones ``f_pt``; each adds ``k_c (L - l_o)``.
    """
    length = np.sqrt(l_o * l_o + z * z)
    return z * (8.0 * f_pt + 4.0 * T_w + 8.0 * k_c * elongation(z, l_o)) / length


@register_jitable
def damping_force(z, v, b_c, l_o):
    """Sum over the eight cables of the viscous force along z (eq. 20-21), in N."""
    return 8.0 * b_c * z * z * v / (l_o * l_o + z * z)


@register_jitable
def potential_energy(z, k_c, T_w, l_o, f_pt):
    """Elastic energy of the eight cables relative to z = 0 (J); gradient: ``spring_force``."""
    e = elongation(z, l_o)
    return (8.0 * f_pt + 4.0 * T_w) * e + 4.0 * k_c * e * e


@register_jitable
def amplitude_at_energy(energy, k_c, T_w, l_o, f_pt):
    """The ``|z|`` (m) at which ``potential_energy`` equals ``energy`` (J); 0 for ``energy <= 0``.

    ``potential_energy`` is even and increasing in ``|z|``, so ``|z1| <= amplitude_at_energy(E)``
    whenever ``V(z1) <= E``. Solves ``4 k_c e^2 + (8 f_pt + 4 T_w) e = energy`` for the elongation
    ``e`` (in the form without cancellation), then ``z^2 = e (2 l_o + e)``.
    """
    if energy <= 0.0:
        return 0.0
    pre = 8.0 * f_pt + 4.0 * T_w
    e = 2.0 * energy / (pre + np.sqrt(pre * pre + 16.0 * k_c * energy))
    return np.sqrt(e * (2.0 * l_o + e))


def corner_tensions(z, v, k_c, b_c, T_w, l_o, f_pt):
    """Tension read by the load cell of each workspace corner, shape ``(4,) + shape(z)``, in N.

    Assumption (documented in docs/physics.md): each corner's load cell carries one cable that a
    tensioner splits into two of the eight segments, so it reads the sum of their axial tensions,
    ``f + k_c (L - l_o) + b_c dL/dt`` each. Corners 1 and 2 are the upper ones
    (``f = f_pt + T_w``), 3 and 4 the lower ones (``f = f_pt``). The small angle between the load
    cell and the cable is neglected.
    """
    z = np.asarray(z, dtype=float)
    v = np.asarray(v, dtype=float)
    length = np.sqrt(l_o * l_o + z * z)
    common = k_c * elongation(z, l_o) + b_c * z * v / length
    upper = 2.0 * (f_pt + T_w + common)
    lower = 2.0 * (f_pt + common)
    return np.stack([upper, upper, lower, lower])
