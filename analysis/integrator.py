"""Compiled fixed-step integrator of the three models with exact stick-slip switching.

The state is ``(z1, v1, z2, v2)``. Between switches the motion is smooth and advanced with the
classical fourth-order Runge-Kutta method on sub-steps of the output interval. The dry friction
makes the right-hand side switch between modes:

``SLIP_POS`` / ``SLIP_NEG``
    the damper slides, friction force on the damper ``+-F`` with ``F = mu m_a g`` and the sign of
    the relative velocity ``w = v1 - v2``;
``STICK``
    both masses move as one (``w = 0``, ``z1 - z2`` constant); valid while the friction force the
    damper needs to follow, ``m_a a - k_a (z1 - z2)``, stays within ``F``;
``FREE``
    no damper; ``REGULARISED`` the tanh friction law.

A step that would carry ``w`` through zero (slip) or the needed force beyond ``F`` (stick) is cut
at the switch, located by the Illinois method on the Runge-Kutta map itself, so the switch is as
accurate as the integrator. Use through :func:`analysis.simulation.simulate`.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

import numba
import numpy as np
from numba.misc.appdirs import user_cache_dir

from analysis import cables


def _writable(folder: Path) -> bool:
    """True when ``folder`` (or, if it does not exist yet, its nearest existing parent) is
    writable by this process."""
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return os.access(folder, os.W_OK | os.X_OK)


def _ensure_cache_dir() -> None:
    """numba caches compiled kernels beside this file or in the user's cache folder; where
    neither is writable (a read-only install and a HOME without write access) it refuses to
    compile, so use a per-user folder in the temporary directory instead."""
    if numba.config.CACHE_DIR:
        return
    if _writable(Path(__file__).parent / "__pycache__") or _writable(
            Path(user_cache_dir(appname="numba", appauthor=False))):
        return
    numba.config.CACHE_DIR = _private_temporary_folder()


def _private_temporary_folder() -> str:
    """``TMP/cdpr-bench-numba-UID``, reused across runs only while it is a folder of this user
    that nobody else can write (the cache holds code); otherwise a fresh one."""
    if not hasattr(os, "getuid"):  # Windows: the temporary folder is the user's own
        return os.path.join(tempfile.gettempdir(), "cdpr-bench-numba")
    path = os.path.join(tempfile.gettempdir(), f"cdpr-bench-numba-{os.getuid()}")
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        info = os.lstat(path)
    except OSError:
        return tempfile.mkdtemp(prefix="cdpr-bench-numba-")
    private = stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid() and not (
        info.st_mode & (stat.S_IWGRP | stat.S_IWOTH))
    return path if private else tempfile.mkdtemp(prefix="cdpr-bench-numba-")


_ensure_cache_dir()

FREE = 0
SLIP_POS = 1
SLIP_NEG = 2
STICK = 3
REGULARISED = 4

# Indices into the coefficient vector built by ``analysis.simulation``.
M_E, B_F, K_C, B_C, T_W, L_O, F_PT, M_A, K_A, C_REL, F_FRIC, V_EPS = range(12)
N_COEFFS = 12

# Statuses returned by ``integrate``.
OK = 0
STOPPED_SETTLED = 1
"""Stopped by a settling proof (``settling_proof``): the energy bound or the locked damper."""
TOO_MANY_SWITCHES = 2
GAVE_UP = 3
"""``integrate_tally`` stopped at a sample outside the band later than its ``give_up_s``: the
settling time exceeds ``give_up_s``."""

# Results of ``settling_proof``.
NOT_PROVEN = 0
PROVEN_BY_ENERGY = 1
"""The mechanical energy is below the cable energy at the band edge."""
PROVEN_BY_LOCK = 2
"""The damper is stuck, can never slip again, and the stuck system's energy is below it."""
# Relative margin by which the friction a locked damper can ever need must stay below mu m_a g
# for the proof that it never slips again: covers the rounding of the bound and of the integration.
LOCK_SAFETY = 1e-9

MAX_SWITCHES_PER_STEP = 64
PROOF_CHECK_INTERVAL = 16
"""The settling proof is checked every this many samples: any later stop gives the same answer."""
ROOT_ITERATIONS = 80
# Rounding-level tolerance of a switch margin (m/s in slip, N in stick): a step that ends within
# it of a switch just after one was taken is not a new switch.
MARGIN_TOLERANCE = 1e-15

# The right-hand side, the Runge-Kutta step, the switch margin and the per-sample loop are
# inlined into their callers (``inline="always"``): a call of a compiled function passing the
# coefficient array costs reference counting and spills, and the kernels take some 200 000
# steps a run. The arithmetic is unchanged, so are the results; compiling takes a few seconds
# more, once (cached).
_spring = cables.spring_force
_damping = cables.damping_force
_potential = cables.potential_energy
_amplitude = cables.amplitude_at_energy


@numba.njit(cache=True, error_model="numpy")
def _cable_force(z, v, c):
    return _spring(z, c[K_C], c[T_W], c[L_O], c[F_PT]) + _damping(z, v, c[B_C], c[L_O]) + c[B_F] * v


@numba.njit(cache=True, error_model="numpy")
def _stuck_acceleration(z1, v1, c):
    return -_cable_force(z1, v1, c) / (c[M_E] + c[M_A])


@numba.njit(cache=True, error_model="numpy")
def _needed_friction(z1, v1, z2, c):
    """Friction force on the damper that keeps it stuck to the end effector (N)."""
    return c[M_A] * _stuck_acceleration(z1, v1, c) - c[K_A] * (z1 - z2)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _rhs(mode, z1, v1, z2, v2, c):
    if mode == FREE:
        return v1, -_cable_force(z1, v1, c) / c[M_E], 0.0, 0.0
    if mode == STICK:
        a = _stuck_acceleration(z1, v1, c)
        return v1, a, v1, a
    w = v1 - v2
    if mode == SLIP_POS:
        friction = c[F_FRIC]
    elif mode == SLIP_NEG:
        friction = -c[F_FRIC]
    else:
        friction = c[F_FRIC] * np.tanh(w / c[V_EPS])
    # force of the spring, viscous coupling and friction on the damper (eq. 26 / 32)
    relative = c[K_A] * (z1 - z2) + c[C_REL] * w + friction
    return v1, -(_cable_force(z1, v1, c) + relative) / c[M_E], v2, relative / c[M_A]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _rk4(mode, z1, v1, z2, v2, h, c):
    a1, b1, c1, d1 = _rhs(mode, z1, v1, z2, v2, c)
    hh = 0.5 * h
    a2, b2, c2, d2 = _rhs(mode, z1 + hh * a1, v1 + hh * b1, z2 + hh * c1, v2 + hh * d1, c)
    a3, b3, c3, d3 = _rhs(mode, z1 + hh * a2, v1 + hh * b2, z2 + hh * c2, v2 + hh * d2, c)
    a4, b4, c4, d4 = _rhs(mode, z1 + h * a3, v1 + h * b3, z2 + h * c3, v2 + h * d3, c)
    s = h / 6.0
    return (
        z1 + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
        v1 + s * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
        z2 + s * (c1 + 2.0 * c2 + 2.0 * c3 + c4),
        v2 + s * (d1 + 2.0 * d2 + 2.0 * d3 + d4),
    )


@numba.njit(cache=True, error_model="numpy", inline="always")
def _margin(mode, z1, v1, z2, v2, c):
    """Signed distance to the next switch of ``mode``: positive inside, negative past it."""
    if mode == SLIP_POS:
        return v1 - v2
    if mode == SLIP_NEG:
        return v2 - v1
    if mode == STICK:
        return c[F_FRIC] - abs(_needed_friction(z1, v1, z2, c))
    return 1.0


@numba.njit(cache=True, error_model="numpy")
def mode_at_rest(z1, v1, z2, c):
    """Mode of a damper with zero relative velocity: stick if friction can hold it, else slip."""
    need = _needed_friction(z1, v1, z2, c)
    if abs(need) <= c[F_FRIC]:
        return STICK
    return SLIP_POS if need > 0.0 else SLIP_NEG


@numba.njit(cache=True, error_model="numpy")
def _advance(mode, z1, v1, z2, v2, h, c):
    """Advance by ``h`` seconds through any stick/slip switches; returns state, mode, switches."""
    remaining = h
    switches = 0
    while remaining > 1e-12 * h:
        n1, n2, n3, n4 = _rk4(mode, z1, v1, z2, v2, remaining, c)
        if mode in (FREE, REGULARISED) or _margin(mode, n1, n2, n3, n4, c) >= -MARGIN_TOLERANCE:
            return n1, n2, n3, n4, mode, switches
        # A switch lies inside this step: bracket [lo, hi] with margin(lo) >= 0 > margin(hi).
        lo, hi = 0.0, remaining
        g_lo = _margin(mode, z1, v1, z2, v2, c)
        g_hi = _margin(mode, n1, n2, n3, n4, c)
        side = 0
        for _ in range(ROOT_ITERATIONS):
            if hi - lo <= 1e-14 * h:
                break
            denom = g_lo - g_hi  # > 0: the secant's root lies inside the bracket
            x = hi + g_hi * (hi - lo) / denom if denom > 0.0 else 0.5 * (lo + hi)
            if not lo < x < hi:
                x = 0.5 * (lo + hi)
            t1, t2, t3, t4 = _rk4(mode, z1, v1, z2, v2, x, c)
            g = _margin(mode, t1, t2, t3, t4, c)
            if g < 0.0 and g > -MARGIN_TOLERANCE:  # converged just past the switch
                hi = x
                break
            if g >= 0.0:
                lo, g_lo = x, g
                if side == 1:
                    g_hi *= 0.5
                side = 1
            else:
                hi, g_hi = x, g
                if side == -1:
                    g_lo *= 0.5
                side = -1
        # Take the state just past the switch (margin < 0) so that the new mode is consistent.
        z1, v1, z2, v2 = _rk4(mode, z1, v1, z2, v2, hi, c)
        remaining -= hi
        if mode == STICK:
            mode = SLIP_POS if _needed_friction(z1, v1, z2, c) > 0.0 else SLIP_NEG
        else:
            # Zero relative velocity: both masses share the momentum-weighted velocity.
            v = (c[M_E] * v1 + c[M_A] * v2) / (c[M_E] + c[M_A])
            v1 = v
            v2 = v
            mode = mode_at_rest(z1, v1, z2, c)
        switches += 1
        if switches > MAX_SWITCHES_PER_STEP:
            return z1, v1, z2, v2, -1, switches
    return z1, v1, z2, v2, mode, switches


@numba.njit(cache=True, error_model="numpy")
def energy(z1, v1, z2, v2, has_damper, c):
    """Mechanical energy (J): kinetic, cable potential and, with a damper, its spring."""
    e = 0.5 * c[M_E] * v1 * v1 + _potential(z1, c[K_C], c[T_W], c[L_O], c[F_PT])
    if has_damper:
        d = z1 - z2
        e += 0.5 * c[M_A] * v2 * v2 + 0.5 * c[K_A] * d * d
    return e


@numba.njit(cache=True, error_model="numpy")
def stuck_energy(z1, v1, c):
    """Energy (J) of the stuck system: both masses moving as one at ``v1``, and the cables.

    The spring's ``k_a (z1 - z2)^2 / 2`` is left out: it is constant while the damper is stuck.
    """
    return 0.5 * (c[M_E] + c[M_A]) * v1 * v1 + _potential(z1, c[K_C], c[T_W], c[L_O], c[F_PT])


@numba.njit(cache=True, error_model="numpy")
def lock_friction_bound(z1, v1, z2, c):
    """Upper bound (N) of the friction a stuck damper needs, over all it can reach while stuck.

    While stuck, ``stuck_energy`` ``E_s`` never increases, so ``|z1| <= Z`` (``V(Z) = E_s``) and
    ``|v1| <= sqrt(2 E_s / (m_e + m_a))``; the acceleration is at most the cable force (spring,
    cable and air damping) at both bounds over ``m_e + m_a``, and the friction needed,
    ``m_a a - k_a (z1 - z2)`` with ``z1 - z2`` constant, at most ``m_a |a| + k_a |z1 - z2|``.
    """
    e = stuck_energy(z1, v1, c)
    mass = c[M_E] + c[M_A]
    reach = _amplitude(e, c[K_C], c[T_W], c[L_O], c[F_PT])
    speed = np.sqrt(2.0 * e / mass)
    return c[M_A] * _cable_force(reach, speed, c) / mass + c[K_A] * abs(z1 - z2)


@numba.njit(cache=True, error_model="numpy")
def settling_proof(z1, v1, z2, v2, has_damper, exact, c, edge_energy):
    """Whether ``|z1|`` can never again reach the band edge of cable energy ``edge_energy`` (J).

    PROVEN_BY_ENERGY when the mechanical energy is below it; PROVEN_BY_LOCK when the damper, with
    ``exact`` stick-slip friction, is stuck (``v1 == v2``), the friction it can ever need stays
    below ``F`` by LOCK_SAFETY (so it never slips again), and ``stuck_energy`` is below it;
    NOT_PROVEN otherwise.
    """
    if energy(z1, v1, z2, v2, has_damper, c) < edge_energy:
        return PROVEN_BY_ENERGY
    if (
        has_damper
        and exact
        and v1 == v2
        and lock_friction_bound(z1, v1, z2, c) * (1.0 + LOCK_SAFETY) < c[F_FRIC]
        and stuck_energy(z1, v1, c) < edge_energy
    ):
        return PROVEN_BY_LOCK
    return NOT_PROVEN


@numba.njit(cache=True, error_model="numpy")
def structure_power(z, v, b_c, b_f, l_o):
    """Power (W) the cables' viscosity and the air friction dissipate at ``z``, ``v``."""
    return (8.0 * b_c * z * z / (l_o * l_o + z * z) + b_f) * v * v


@numba.njit(cache=True, error_model="numpy")
def damper_power(w, c_rel, force, v_eps, regularised):
    """Power (W) the damper dissipates at relative velocity ``w``: viscous and dry friction."""
    dry = force * np.tanh(w / v_eps) * w if regularised else force * abs(w)
    return c_rel * w * w + dry


@numba.njit(cache=True, error_model="numpy", inline="always")
def _sample(mode, z1, v1, z2, v2, h, n_sub, c):
    """Advance one output interval (``n_sub`` steps of ``h``); mode -1 after chattering."""
    switches = 0
    for _ in range(n_sub):
        z1, v1, z2, v2, mode, s = _advance(mode, z1, v1, z2, v2, h, c)
        switches += s
        if mode < 0:
            break
    return z1, v1, z2, v2, mode, switches


@numba.njit(cache=True, error_model="numpy")
def _stops(k, z1, v1, z2, v2, has_damper, exact, c, stop_energy):
    """Whether the run stops at sample ``k``: a settling proof checked every
    PROOF_CHECK_INTERVAL samples when ``stop_energy >= 0``."""
    return (
        stop_energy >= 0.0
        and k % PROOF_CHECK_INTERVAL == 0
        and settling_proof(z1, v1, z2, v2, has_damper, exact, c, stop_energy) != NOT_PROVEN
    )


@numba.njit(cache=True, error_model="numpy")
def integrate(state0, mode0, c, dt, n_sub, stop_energy, out):
    """Integrate from ``state0`` and write ``out[:, k]`` = (z1, v1, z2, v2) at ``t = k dt``.

    ``out`` has shape (4, n_samples). When ``stop_energy >= 0`` (the cable energy at the band
    edge) the run stops at a sample where ``settling_proof`` holds (checked every
    PROOF_CHECK_INTERVAL samples). Returns (samples written, switches, status).
    """
    z1, v1, z2, v2 = state0[0], state0[1], state0[2], state0[3]
    mode = mode0
    has_damper = mode0 != FREE
    exact = mode0 not in (FREE, REGULARISED)
    h = dt / n_sub
    switches = 0
    out[0, 0], out[1, 0], out[2, 0], out[3, 0] = z1, v1, z2, v2
    if _stops(0, z1, v1, z2, v2, has_damper, exact, c, stop_energy):
        return 1, switches, STOPPED_SETTLED
    for k in range(1, out.shape[1]):
        z1, v1, z2, v2, mode, s = _sample(mode, z1, v1, z2, v2, h, n_sub, c)
        switches += s
        if mode < 0:
            return k, switches, TOO_MANY_SWITCHES
        out[0, k], out[1, k], out[2, k], out[3, k] = z1, v1, z2, v2
        if _stops(k, z1, v1, z2, v2, has_damper, exact, c, stop_energy):
            return k + 1, switches, STOPPED_SETTLED
    return out.shape[1], switches, OK


# Rows of the ``kept`` array of ``integrate_tally``.
KEPT_OUTSIDE = 1
"""The last sample with ``|z1| > threshold`` (row 0 is the first sample, row 3 the last)."""
KEPT_NEXT = 2
"""The sample after it."""


@numba.njit(cache=True, error_model="numpy")
def integrate_tally(state0, mode0, c, dt, n_sub, stop_energy, n, threshold, kept,
                    give_up_s=np.inf):
    """The run of ``integrate`` over up to ``n`` samples, without storing them; stopped early
    (status GAVE_UP) at the first sample outside the threshold later than ``give_up_s`` (s).

    Keeps in ``kept`` (shape (4, 4), rows (z1, v1, z2, v2)) only the samples a settling time
    needs: the first (column 0), the last with ``|z1| > threshold`` (KEPT_OUTSIDE), the one
    after it (KEPT_NEXT) and the last (column 3); and integrates on the way, with the
    trapezoidal rule over the samples like ``analysis.dissipation``, the power dissipated in the
    structure and in the damper, and the largest ``|z1 - z2|`` of the samples (the damper's
    stroke). Returns (samples written, switches, status, index of the last sample outside the
    threshold or -1, structure energy J, damper energy J, stroke m).
    """
    z1, v1, z2, v2 = state0[0], state0[1], state0[2], state0[3]
    mode = mode0
    has_damper = mode0 != FREE
    exact = mode0 not in (FREE, REGULARISED)
    regularised = mode0 == REGULARISED
    step = dt / n_sub
    switches = 0
    outside = -1
    structure = damper = 0.0
    stroke = abs(z1 - z2) if has_damper else 0.0
    p_s = structure_power(z1, v1, c[B_C], c[B_F], c[L_O])
    p_d = damper_power(v1 - v2, c[C_REL], c[F_FRIC], c[V_EPS], regularised) if has_damper else 0.0
    kept[0, 0], kept[1, 0], kept[2, 0], kept[3, 0] = z1, v1, z2, v2
    written, code = n, OK
    if abs(z1) - threshold > 0.0:
        outside = 0
        kept[0, 1], kept[1, 1], kept[2, 1], kept[3, 1] = z1, v1, z2, v2
    if _stops(0, z1, v1, z2, v2, has_damper, exact, c, stop_energy):
        written, code = 1, STOPPED_SETTLED
    else:
        for k in range(1, n):
            z1, v1, z2, v2, mode, s = _sample(mode, z1, v1, z2, v2, step, n_sub, c)
            switches += s
            if mode < 0:
                written, code = k, TOO_MANY_SWITCHES
                break
            if has_damper and abs(z1 - z2) > stroke:
                stroke = abs(z1 - z2)
            if abs(z1) - threshold > 0.0:
                outside = k
                kept[0, 1], kept[1, 1], kept[2, 1], kept[3, 1] = z1, v1, z2, v2
                if k * dt > give_up_s:
                    written, code = k + 1, GAVE_UP
                    break
            elif k == outside + 1:
                kept[0, 2], kept[1, 2], kept[2, 2], kept[3, 2] = z1, v1, z2, v2
            previous_s, previous_d = p_s, p_d
            p_s = structure_power(z1, v1, c[B_C], c[B_F], c[L_O])
            p_d = (damper_power(v1 - v2, c[C_REL], c[F_FRIC], c[V_EPS], regularised)
                   if has_damper else 0.0)
            h = 0.5 * (k * dt - (k - 1) * dt)
            structure += h * (p_s + previous_s)
            damper += h * (p_d + previous_d)
            if _stops(k, z1, v1, z2, v2, has_damper, exact, c, stop_energy):
                written, code = k + 1, STOPPED_SETTLED
                break
    kept[0, 3], kept[1, 3], kept[2, 3], kept[3, 3] = z1, v1, z2, v2
    return written, switches, code, outside, structure, damper, stroke
