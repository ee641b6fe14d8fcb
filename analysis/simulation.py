"""Simulation of a free decay: one entry function returning a frozen result with named arrays.

>>> from analysis import Model, simulate
>>> run = simulate(Model.TMD, z1_0=0.03, duration=10.0)
>>> run.z1.shape
(5001,)
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from analysis import cables, integrator
from analysis.models import Friction, Model
from analysis.parameters import Parameters
from analysis.settling import Settling, settling_time
from analysis.simulation_defaults import (
    DEFAULT_DURATION_S,
    DEFAULT_FRICTION_VELOCITY,
    DEFAULT_RATE_HZ,
)

# Largest product (fastest rate of the system) x (step) accepted for the RK4 sub-steps. At 0.1
# (one 2 ms step per 500 Hz sample for Table 1) settling times agree within 2e-6 s with those
# of 2e-5 s steps.
STEP_RATE_PRODUCT = 0.1
# Largest number of RK4 steps one simulation may take (about a minute of computing).
MAX_STEPS = 1_000_000_000


class SimulationError(ValueError):
    """Arguments a simulation cannot run with (negative duration, non-finite state, ...)."""


class SimulationStatus(enum.Enum):
    COMPLETED = "completed"
    """Ran for the whole duration."""
    SETTLED = "settled"
    """Stopped early: a settling proof (the energy bound or the locked damper) shows that the end
    effector never leaves the band again."""


@dataclass(frozen=True)
class Trajectory:
    """A simulated free decay sampled at ``rate`` (SI units: s, m, m/s, N).

    ``z2`` and ``v2`` are ``None`` for the model without damper.
    """

    model: Model
    parameters: Parameters
    friction: Friction
    rate: float
    t: np.ndarray
    z1: np.ndarray
    v1: np.ndarray
    z2: np.ndarray | None
    v2: np.ndarray | None
    status: SimulationStatus
    switches: int = field(default=0)
    """Number of stick/slip switches (EXACT friction)."""

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @cached_property
    def tensions(self) -> np.ndarray:
        """Corner load-cell tensions, shape (4, n), in N (see ``cables.corner_tensions``)."""
        p = self.parameters
        return cables.corner_tensions(self.z1, self.v1, p.k_c, p.b_c, p.T_w, p.l_o, p.f_pt)

    def energy(self) -> np.ndarray:
        """Mechanical energy at each sample (J)."""
        p = self.parameters
        e = 0.5 * p.m_e * self.v1**2 + cables.potential_energy(self.z1, p.k_c, p.T_w, p.l_o, p.f_pt)
        if self.z2 is not None and self.v2 is not None:
            e = e + 0.5 * p.m_a * self.v2**2 + 0.5 * p.k_a * (self.z1 - self.z2) ** 2
        return e

    def settling(self, band: float = 0.05) -> Settling:
        """Settling of z1 about z_eq = 0 (see ``analysis.settling``).

        A simulation counts as settled only when its last sample proves that z1 can never leave
        the band again (``integrator.settling_proof``: the energy bound, or the damper locked for
        good), not merely because the last sample is inside it. ``note`` says which proof held,
        or why none did.
        """
        result = settling_time(self.t, self.z1, band=band, z_eq=0.0)
        if not result.settled:
            note = f"outside the band at the end of the record (t = {self.duration:g} s)"
            return dataclasses.replace(result, note=note)
        proven, note = self._settling_proof(band, self.duration - result.time_s)
        if not proven:
            return Settling(math.nan, band, float(result.threshold_m), 0.0, False, note)
        return dataclasses.replace(result, note=note)

    def _settling_proof(self, band: float, inside_s: float) -> tuple[bool, str]:
        """Whether the last sample proves the band is never left again, and a note saying so."""
        p = self.parameters
        c = coefficients(self.model, p, DEFAULT_FRICTION_VELOCITY)
        edge = self._band_energy(band)
        z1, v1 = float(self.z1[-1]), float(self.v1[-1])
        z2 = float(self.z2[-1]) if self.z2 is not None else 0.0
        v2 = float(self.v2[-1]) if self.v2 is not None else 0.0
        damper = self.model.has_damper
        exact = damper and self.friction is Friction.EXACT
        proof = integrator.settling_proof(z1, v1, z2, v2, damper, exact, c, edge)
        total = float(integrator.energy(z1, v1, z2, v2, damper, c))
        stuck = float(integrator.stuck_energy(z1, v1, c))
        need = float(integrator.lock_friction_bound(z1, v1, z2, c))
        limit = p.friction_force
        at = f"at t = {self.duration:g} s"
        if proof == integrator.PROVEN_BY_ENERGY:
            return True, (f"proved {at}: energy {total:.6g} J < cable energy at the band edge "
                          f"{edge:.6g} J")
        if proof == integrator.PROVEN_BY_LOCK:
            return True, (f"proved {at}: the damper is locked for good (friction needed at most "
                          f"{need:.4g} N < mu m_a g = {limit:.4g} N) and its energy when stuck "
                          f"{stuck:.6g} J < cable energy at the band edge {edge:.6g} J")
        note = (f"inside the band for the last {inside_s:.4g} s, but energy {total:.4g} J could "
                f"still carry z1 to the band edge ({edge:.4g} J)")
        if exact and v1 != v2:
            note += "; the damper is slipping"
        elif exact and need * (1.0 + integrator.LOCK_SAFETY) >= limit:
            note += (f"; the damper is stuck, but friction up to {need:.4g} N may be needed to "
                     f"hold it, and mu m_a g = {limit:.4g} N")
        elif exact:
            note += (f"; the damper is locked for good, but its energy when stuck, "
                     f"{stuck:.4g} J, could too")
        return False, note

    def _band_energy(self, band: float) -> float:
        p = self.parameters
        return float(cables.potential_energy(band * abs(self.z1[0]), p.k_c, p.T_w, p.l_o, p.f_pt))


def coefficients(model: Model, p: Parameters, friction_velocity: float) -> np.ndarray:
    """The coefficient vector of the compiled integrator for ``model`` with ``p``."""
    c = np.zeros(integrator.N_COEFFS)
    c[integrator.M_E] = p.m_e
    c[integrator.B_F] = p.b_f
    c[integrator.K_C] = p.k_c
    c[integrator.B_C] = p.b_c
    c[integrator.T_W] = p.T_w
    c[integrator.L_O] = p.l_o
    c[integrator.F_PT] = p.f_pt
    c[integrator.M_A] = p.m_a
    c[integrator.K_A] = p.k_a
    c[integrator.C_REL] = model.relative_damping(p)
    c[integrator.F_FRIC] = p.friction_force
    c[integrator.V_EPS] = friction_velocity
    return c


def _cable_stiffness(p: Parameters, amplitude: float) -> float:
    """Largest slope of the cables' force (N/m) for displacements up to ``amplitude``."""
    z = abs(amplitude)
    dz = max(1e-6, 1e-6 * z)
    return (
        cables.spring_force(z + dz, p.k_c, p.T_w, p.l_o, p.f_pt)
        - cables.spring_force(z - dz, p.k_c, p.T_w, p.l_o, p.f_pt)
    ) / (2 * dz)


def _rates(model: Model, p: Parameters, amplitude: float, friction: Friction,
           friction_velocity: float) -> dict[str, float]:
    """The system's rates (1/s) by what sets them, for displacements up to ``amplitude``."""
    z = abs(amplitude)
    k_cable = max(_cable_stiffness(p, z), 0.0)
    c_cable = 8.0 * p.b_c * z * z / (p.l_o * p.l_o + z * z) + p.b_f  # inf, not OverflowError
    rates = {"cable stiffness (k_c, f_pt, T_w over m_e)": math.sqrt(k_cable / p.m_e),
             "cable damping (b_c, b_f over m_e)": c_cable / p.m_e}
    if model.has_damper:
        reduced = 1.0 / p.m_a + 1.0 / p.m_e
        rates["damper spring (k_a over m_a, m_e)"] = math.sqrt(p.k_a * reduced + k_cable / p.m_e)
        rates["damper damping (b_a, C_em, R_e, R_l over m_a, m_e)"] = (
            model.relative_damping(p) * reduced)
        if friction is Friction.REGULARISED:
            rates["regularised friction (mu m_a g / friction_velocity)"] = (
                p.friction_force / friction_velocity * reduced)
    return rates


def fastest_rate(model: Model, p: Parameters, amplitude: float, friction: Friction,
                 friction_velocity: float) -> float:
    """Upper estimate of the system's fastest rate (1/s) for displacements up to ``amplitude``;
    inf when a rate is not a number (a parameter so far out that the forces are inf - inf:
    ``l_o = 1e308``), which ``sub_steps`` refuses."""
    rates = _rates(model, p, amplitude, friction, friction_velocity).values()
    return max(rates) if all(math.isfinite(r) for r in rates) else math.inf


def highest_frequency(model: Model, p: Parameters, amplitude: float) -> float:
    """Upper bound (Hz) of the natural frequencies for displacements up to ``amplitude``.

    The stiffest cable slope over the range, and for a damper the larger eigenvalue of the
    two-mass system bounded by ``k_a (1/m_a + 1/m_e) + k_cable/m_e`` (a Gershgorin bound).
    """
    rates = _rates(model, p, amplitude, Friction.EXACT, DEFAULT_FRICTION_VELOCITY)
    keys = [k for k in rates if "stiffness" in k or "spring" in k]
    return max(rates[k] for k in keys) / (2 * math.pi)


def sub_steps(model: Model, p: Parameters, amplitude: float, friction: Friction,
              friction_velocity: float, dt: float, max_step: float | None = None) -> int:
    """RK4 sub-steps per output interval ``dt`` (s) for displacements up to ``amplitude``;
    SimulationError when the fastest rate overflows (a parameter near the float limit)."""
    rate = fastest_rate(model, p, amplitude, friction, friction_velocity)
    if not math.isfinite(rate):
        raise SimulationError(f"the fastest rate of this system is {rate}: a parameter is far "
                              "outside any bench")
    step = STEP_RATE_PRODUCT / rate
    if max_step is not None:
        step = min(step, max_step)
    return max(1, math.ceil(dt / step))


def check_steps(model: Model, p: Parameters, amplitude: float, duration: float, rate: float,
                friction: Friction = Friction.EXACT,
                friction_velocity: float = DEFAULT_FRICTION_VELOCITY,
                max_step: float | None = None) -> None:
    """Raise SimulationError, naming the cause, when a simulation of ``duration`` s at ``rate``
    Hz from displacements up to ``amplitude`` m would have fewer than 2 samples or take more
    than MAX_STEPS integration steps; costs nothing."""
    n_samples = math.floor(duration * rate + 1e-9) + 1
    if n_samples < 2:
        raise SimulationError(f"duration {duration:g} s x rate {rate:g} Hz gives {n_samples} "
                              "sample; a record needs at least 2")
    n_sub = sub_steps(model, p, amplitude, friction, friction_velocity, 1.0 / rate, max_step)
    if n_sub * n_samples <= MAX_STEPS:
        return
    if n_sub == 1:
        cause = "too many samples: shorten the duration or lower the rate"
    else:
        rates = _rates(model, p, amplitude, friction, friction_velocity)
        fastest = max(rates, key=rates.__getitem__)
        cause = f"{n_sub:.3g} sub-steps per sample, set by the {fastest}: {rates[fastest]:.3g} 1/s"
    raise SimulationError(
        f"this run needs {n_samples:.3g} samples (duration {duration:g} s x rate {rate:g} Hz) "
        f"x {n_sub:.3g} sub-steps = {n_sub * n_samples:.3g} integration steps "
        f"(limit {MAX_STEPS:.0e}); {cause}"
    )


def initial_mode(model: Model, friction: Friction, z1: float, v1: float, z2: float, v2: float,
                 c: np.ndarray) -> int:
    """Integrator mode of a starting state: stuck or slipping by the relative velocity."""
    if not model.has_damper:
        return integrator.FREE
    if friction is Friction.REGULARISED:
        return integrator.REGULARISED
    if v1 == v2:
        return integrator.mode_at_rest(z1, v1, z2, c)
    return integrator.SLIP_POS if v1 > v2 else integrator.SLIP_NEG


def _check(name: str, value: float, *, positive: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0.0):
        kind = "finite and > 0" if positive else "finite"
        raise SimulationError(f"{name} = {value!r}: must be {kind}")
    return value


@dataclass(frozen=True)
class _Kernel:
    """The compiled integrator's arguments for one run, checked."""

    state0: np.ndarray
    mode: int
    c: np.ndarray
    dt: float
    n_sub: int
    stop_energy: float
    n_samples: int


def _kernel(model: Model, p: Parameters, z1_0: float, z2_0: float | None, v1_0: float,
            v2_0: float, duration: float, rate: float, friction: Friction,
            friction_velocity: float, stop_band: float | None, max_step: float | None
            ) -> _Kernel:
    """Check the arguments of ``simulate`` (SimulationError) and prepare the kernel's."""
    if not isinstance(model, Model):
        raise SimulationError(f"model must be a Model, got {model!r}")
    if not isinstance(friction, Friction):
        raise SimulationError(f"friction must be a Friction, got {friction!r}")
    z1_0 = _check("z1_0", z1_0)
    z2_0 = z1_0 if z2_0 is None else _check("z2_0", z2_0)
    v1_0, v2_0 = _check("v1_0", v1_0), _check("v2_0", v2_0)
    duration = _check("duration", duration, positive=True)
    rate = _check("rate", rate, positive=True)
    friction_velocity = _check("friction_velocity", friction_velocity, positive=True)
    if not model.has_damper:
        z2_0, v2_0 = 0.0, 0.0

    dt = 1.0 / rate
    n_samples = math.floor(duration * rate + 1e-9) + 1
    # displacement the initial velocities can add: v / w0 with w0 the linearised frequency (1/s)
    w0 = math.sqrt(max(p.linear_stiffness, 1e-12) / p.m_e)
    amplitude = max(abs(z1_0), abs(z2_0)) + max(abs(v1_0), abs(v2_0)) / w0
    if max_step is not None:
        max_step = _check("max_step", max_step, positive=True)
    n_sub = sub_steps(model, p, amplitude, friction, friction_velocity, dt, max_step)
    check_steps(model, p, amplitude, duration, rate, friction, friction_velocity, max_step)

    stop_energy = -1.0
    if stop_band is not None:
        stop_band = _check("stop_band", stop_band, positive=True)
        if stop_band >= 1.0:
            raise SimulationError(f"stop_band = {stop_band!r}: must be a fraction in (0, 1)")
        stop_energy = float(
            cables.potential_energy(stop_band * abs(z1_0), p.k_c, p.T_w, p.l_o, p.f_pt)
        )

    c = coefficients(model, p, friction_velocity)
    mode = initial_mode(model, friction, z1_0, v1_0, z2_0, v2_0, c)
    return _Kernel(np.array([z1_0, v1_0, z2_0, v2_0]), mode, c, dt, n_sub, stop_energy,
                   n_samples)


def _raise_chattering(written: int, dt: float) -> None:
    raise SimulationError(
        f"stick-slip chattering near t = {written * dt:.3f} s: more than "
        f"{integrator.MAX_SWITCHES_PER_STEP} switches in one step; try a smaller max_step"
    )


def _trajectory(model: Model, p: Parameters, friction: Friction, rate: float, t: np.ndarray,
                samples: np.ndarray, code: int, switches: int) -> Trajectory:
    status = (
        SimulationStatus.SETTLED if code == integrator.STOPPED_SETTLED
        else SimulationStatus.COMPLETED
    )
    return Trajectory(
        model=model,
        parameters=p,
        friction=friction,
        rate=rate,
        t=t,
        z1=samples[0],
        v1=samples[1],
        z2=samples[2] if model.has_damper else None,
        v2=samples[3] if model.has_damper else None,
        status=status,
        switches=int(switches),
    )


def simulate(
    model: Model,
    parameters: Parameters | None = None,
    *,
    z1_0: float = 0.03,
    z2_0: float | None = None,
    v1_0: float = 0.0,
    v2_0: float = 0.0,
    duration: float = DEFAULT_DURATION_S,
    rate: float = DEFAULT_RATE_HZ,
    friction: Friction = Friction.EXACT,
    friction_velocity: float = DEFAULT_FRICTION_VELOCITY,
    stop_band: float | None = None,
    max_step: float | None = None,
) -> Trajectory:
    """Simulate the free decay of ``model`` from the given initial state.

    Parameters
    ----------
    z1_0, z2_0, v1_0, v2_0:
        Initial displacements (m) and velocities (m/s). ``z2_0`` defaults to ``z1_0`` (the paper
        releases both degrees of freedom from the same point); ignored without a damper.
    duration, rate:
        Simulated time (s) and output sample rate (Hz).
    friction, friction_velocity:
        Dry-friction treatment; ``friction_velocity`` (m/s) is the tanh scale of REGULARISED.
    stop_band:
        If given, stop as soon as ``|z1|`` provably can never leave the band ``stop_band * |z1_0|``
        again (``integrator.settling_proof``: the mechanical energy is below the cable energy at
        the band edge, or the damper is locked for good and the stuck system's energy is): the
        settling time for that band is then already known (status SETTLED).
    max_step:
        Largest integration sub-step (s); by default from the system's fastest rate.
    """
    p = parameters if parameters is not None else Parameters()
    k = _kernel(model, p, z1_0, z2_0, v1_0, v2_0, duration, rate, friction, friction_velocity,
                stop_band, max_step)
    out = np.empty((4, k.n_samples))
    written, switches, code = integrator.integrate(k.state0, k.mode, k.c, k.dt, k.n_sub,
                                                   k.stop_energy, out)
    if code == integrator.TOO_MANY_SWITCHES:
        _raise_chattering(written, k.dt)
    return _trajectory(model, p, friction, rate, np.arange(written) * k.dt, out[:, :written],
                       code, switches)


@dataclass(frozen=True)
class Tally:
    """What ``simulate_tally`` keeps of a run: a settling verdict, switches, energies."""

    ends: Trajectory
    """Only the samples the settling verdict needs: the first, the last outside the band, the
    one after it and the last (its ``settling`` equals the whole run's; nothing else of it
    describes the run: it has the run's switches but not its sample count or dissipation)."""
    band: float
    structure_j: float
    """Energy (J) the structure dissipated (trapezoidal rule over the samples, as
    ``analysis.dissipation``)."""
    damper_j: float
    """Energy (J) the damper dissipated (the same)."""
    stroke_m: float = 0.0
    """The damper's stroke, the largest ``|z1 - z2|`` (m) of the run: at its samples and, after
    an early stop, the most the rest of the decay can reach (``settled_stroke``)."""
    gave_up: bool = False
    """Stopped outside the band later than ``give_up_s``: the settling time exceeds it."""

    def settling(self) -> Settling:
        """``Trajectory.settling(band)`` of the whole run."""
        return self.ends.settling(self.band)


def simulate_tally(
    model: Model,
    parameters: Parameters | None = None,
    *,
    z1_0: float = 0.03,
    band: float = 0.05,
    duration: float = DEFAULT_DURATION_S,
    rate: float = DEFAULT_RATE_HZ,
    friction: Friction = Friction.EXACT,
    friction_velocity: float = DEFAULT_FRICTION_VELOCITY,
    give_up_s: float = math.inf,
) -> Tally:
    """``simulate(..., stop_band=band)`` without storing the samples (a sweep's point): the
    compiled integrator keeps the few samples that decide the settling time for ``band`` and
    integrates the dissipated powers on the way; the same arithmetic, so the same numbers.
    ``give_up_s``: stop at the first sample outside the band after it (``Tally.gave_up``)."""
    p = parameters if parameters is not None else Parameters()
    k = _kernel(model, p, z1_0, None, 0.0, 0.0, duration, rate, friction, friction_velocity,
                band, None)
    kept = np.empty((4, 4))
    threshold = float(band * abs(k.state0[0]))  # as in settling_time
    written, switches, code, outside, structure, damper, stroke = integrator.integrate_tally(
        k.state0, k.mode, k.c, k.dt, k.n_sub, k.stop_energy, k.n_samples, threshold, kept,
        give_up_s)
    if code == integrator.TOO_MANY_SWITCHES:
        _raise_chattering(written, k.dt)
    index = {0: 0, written - 1: 3}
    if outside >= 0:
        index[outside] = integrator.KEPT_OUTSIDE
        if outside + 1 < written:
            index[outside + 1] = integrator.KEPT_NEXT
    at = sorted(index)
    ends = _trajectory(model, p, friction, rate, np.array(at) * k.dt,
                       kept[:, [index[i] for i in at]], code, switches)
    if code == integrator.STOPPED_SETTLED and model.has_damper:
        stroke = settled_stroke(kept[:, 3], k.mode != integrator.REGULARISED, k.c,
                                k.stop_energy, float(stroke))
    return Tally(ends, band, float(structure), float(damper), float(stroke),
                 code == integrator.GAVE_UP)


def settled_stroke(state: np.ndarray, exact: bool, c: np.ndarray, stop_energy: float,
                   stroke: float) -> float:
    """The largest ``|z1 - z2|`` (m) a decay stopped at ``state`` by a settling proof can still
    reach, at least ``stroke`` (its samples'): a locked damper keeps its deflection; otherwise
    the energy, which never grows, bounds the spring's ``k_a (z1 - z2)^2 / 2``."""
    z1, v1, z2, v2 = (float(x) for x in state)
    proof = integrator.settling_proof(z1, v1, z2, v2, True, exact, c, stop_energy)
    if proof == integrator.PROVEN_BY_LOCK or c[integrator.K_A] <= 0.0:
        return max(stroke, abs(z1 - z2))
    bound = math.sqrt(2.0 * integrator.energy(z1, v1, z2, v2, True, c) / c[integrator.K_A])
    return max(stroke, bound)


def simulated_settling_time(
    model: Model,
    parameters: Parameters | None = None,
    *,
    z1_0: float = 0.03,
    z2_0: float | None = None,
    band: float = 0.05,
    duration: float = DEFAULT_DURATION_S,
    rate: float = DEFAULT_RATE_HZ,
    friction: Friction = Friction.EXACT,
) -> Settling:
    """Settling time of a simulated release, stopping as soon as settling is proved.

    Not settled (time NaN) when no proof (``Trajectory.settling``) held within ``duration``;
    ``note`` of the result says which proof held, or why none did.
    """
    if z1_0 == 0.0:
        raise SimulationError("z1_0 = 0: a release from rest at equilibrium never settles")
    run = simulate(
        model, parameters, z1_0=z1_0, z2_0=z2_0, duration=duration, rate=rate,
        friction=friction, stop_band=band,
    )
    return run.settling(band)
