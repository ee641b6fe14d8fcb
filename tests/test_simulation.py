"""The three models against limits derived by hand (no comparison with the code's own output)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from analysis import (
    Friction,
    Model,
    Parameters,
    SimulationError,
    SimulationStatus,
    simulate,
    simulated_settling_time,
)
from tests.helpers import mean_period, upward_zero_crossings
from tests.reference_stick_slip import reference_run

P = Parameters()


@pytest.mark.parametrize(
    "params",
    [P, P.replace(f_pt=5.0, T_w=1.0, l_o=0.8, m_e=1.3)],
    ids=["table1", "other"],
)
def test_small_amplitude_period_is_the_linearised_one(params):
    stiffness = (8 * params.f_pt + 4 * params.T_w) / params.l_o
    expected = 2 * math.pi * math.sqrt(params.m_e / stiffness)
    run = simulate(Model.FREE, params, z1_0=1e-4, duration=20.0)
    assert mean_period(run.t, run.z1) == pytest.approx(expected, rel=1e-4)


def test_stuck_damper_small_amplitude_period_uses_both_masses():
    p = P.replace(mu=1e3)
    stiffness = (8 * p.f_pt + 4 * p.T_w) / p.l_o
    expected = 2 * math.pi * math.sqrt((p.m_e + p.m_a) / stiffness)
    run = simulate(Model.TMD, p, z1_0=1e-4, duration=20.0)
    assert mean_period(run.t, run.z1) == pytest.approx(expected, rel=1e-4)


def test_hardening_period_shortens_with_amplitude():
    periods = []
    for z0 in (0.001, 0.01, 0.03, 0.06):
        run = simulate(Model.FREE, P.replace(b_c=0.0, b_f=0.0), z1_0=z0, duration=5.0)
        periods.append(mean_period(run.t, run.z1))
    assert periods == sorted(periods, reverse=True)


def test_weak_hardening_matches_harmonic_balance():
    """k0 z + k3 z^3 with k3 = 4 k_c / l_o^2 - (8 f_pt + 4 T_w) / (2 l_o^3) from the expansion
    of eq. 16-19; first-order harmonic balance: w^2 = w0^2 (1 + 3/4 (k3 / k0) A^2)."""
    lossless = P.replace(b_c=0.0, b_f=0.0)
    k0 = lossless.linear_stiffness
    k3 = 4 * P.k_c / P.l_o**2 - (8 * P.f_pt + 4 * P.T_w) / (2 * P.l_o**3)
    amplitude = 0.005
    run = simulate(Model.FREE, lossless, z1_0=amplitude, duration=10.0)
    expected = 2 * math.pi * math.sqrt(P.m_e / k0) / math.sqrt(1 + 0.75 * k3 / k0 * amplitude**2)
    assert mean_period(run.t, run.z1) == pytest.approx(expected, rel=1e-3)


def test_free_model_smaller_release_settles_later():
    times = [simulated_settling_time(Model.FREE, z1_0=z0).time_s for z0 in (0.03, 0.02, 0.01)]
    assert times[0] < times[1] < times[2]


CASES = [
    (Model.FREE, P, Friction.EXACT),
    (Model.TMD, P, Friction.EXACT),
    (Model.ETMD, P, Friction.EXACT),
    (Model.TMD, P.replace(mu=0.02, k_a=30.0), Friction.EXACT),
    (Model.ETMD, P.replace(R_l=0.0, C_em=8.0), Friction.EXACT),
    (Model.TMD, P, Friction.REGULARISED),
]


@pytest.mark.parametrize(("model", "params", "friction"), CASES)
def test_energy_never_increases(model, params, friction):
    run = simulate(model, params, z1_0=0.03, duration=60.0, friction=friction)
    e = run.energy()
    assert np.all(np.diff(e) <= 1e-12 * e[0])
    assert e[-1] < 0.5 * e[0]


@pytest.mark.parametrize("model", list(Model))
def test_energy_is_conserved_without_dissipation(model):
    """Only the integrator's own error remains, and it shrinks like a 4th-order method's."""
    lossless = P.replace(b_f=0.0, b_c=0.0, b_a=0.0, mu=0.0, C_em=0.0)

    def drift(max_step):
        e = simulate(model, lossless, z1_0=0.03, z2_0=0.01, duration=60.0,
                     max_step=max_step).energy()
        return np.max(np.abs(e - e[0])) / e[0]

    default = drift(None)
    assert default < 1e-5
    assert drift(1e-3) < default / 16  # half the default 2 ms step


def test_very_large_friction_locks_the_damper_into_one_mass():
    locked = simulate(Model.TMD, P.replace(mu=1e4), z1_0=0.03, duration=30.0)
    one_mass = simulate(Model.FREE, P.replace(m_e=P.m_e + P.m_a), z1_0=0.03, duration=30.0)
    assert locked.switches == 0
    assert np.array_equal(locked.z1, locked.z2)
    assert np.max(np.abs(locked.z1 - one_mass.z1)) < 1e-9


def test_etmd_without_coupling_is_the_tmd():
    tmd = simulate(Model.TMD, P, duration=30.0)
    etmd = simulate(Model.ETMD, P.replace(C_em=0.0), duration=30.0)
    assert np.array_equal(tmd.z1, etmd.z1)
    assert np.array_equal(tmd.z2, etmd.z2)


def test_etmd_with_open_circuit_tends_to_the_tmd():
    tmd = simulate(Model.TMD, P, duration=30.0)
    open_circuit = simulate(Model.ETMD, P.replace(R_l=1e12), duration=30.0)
    assert np.max(np.abs(tmd.z1 - open_circuit.z1)) < 1e-9
    loaded = simulate(Model.ETMD, P, duration=30.0)
    assert np.max(np.abs(tmd.z1 - loaded.z1)) > 1e-4  # the coupling does act


def test_etmd_coupling_acts_as_viscous_damping_between_the_masses():
    """Eq. 31-32 are eq. 25-26 with b_a + C_em^2 / (R_e + R_l)."""
    etmd = simulate(Model.ETMD, P, duration=30.0)
    c = P.b_a + P.C_em**2 / (P.R_e + P.R_l)
    tmd = simulate(Model.TMD, P.replace(b_a=c), duration=30.0)
    assert np.max(np.abs(tmd.z1 - etmd.z1)) < 1e-12


def test_coulomb_damper_stops_where_hand_calculation_says():
    """A damper on a practically immovable end effector is the Coulomb oscillator.

    Each half cycle loses 2F/k_a of amplitude; it sticks at the first turning point where the
    spring force k_a|x| is within F. The regularised law instead creeps on towards x = 0.
    """
    p = P.replace(m_e=1e7, b_a=0.0)
    x0 = 0.02
    loss = 2 * p.friction_force / p.k_a
    x = x0
    while abs(x) * p.k_a > p.friction_force:  # one half cycle: about +-F/k_a to the next stop
        x = -math.copysign(1.0, x) * (abs(x) - loss)
    expected_rest = x
    half_period = math.pi * math.sqrt(p.m_a / p.k_a)

    run = simulate(Model.TMD, p, z1_0=0.0, z2_0=x0, duration=10.0)
    relative = run.z2 - run.z1
    assert relative[-1] == pytest.approx(expected_rest, abs=2e-6)
    w = run.v1 - run.v2
    settled = run.t > 5 * half_period
    assert np.all(w[settled] == 0.0)  # truly stuck, not creeping

    creeping = simulate(Model.TMD, p, z1_0=0.0, z2_0=x0, duration=10.0,
                        friction=Friction.REGULARISED, friction_velocity=1e-3)
    assert abs(creeping.z2[-1] - creeping.z1[-1]) < 0.5 * abs(expected_rest)


def test_stick_phases_respect_the_friction_limit():
    run = simulate(Model.TMD, P, duration=20.0)
    stuck = run.v1 == run.v2
    assert stuck[-1] and 0 < stuck.sum() < run.t.size
    # friction needed to keep the damper with the end effector, from the end effector's motion
    a = np.gradient(run.v1, run.t)
    need = P.m_a * a - P.k_a * (run.z1 - run.z2)
    inner = stuck & np.roll(stuck, 1) & np.roll(stuck, -1)
    assert np.max(np.abs(need[inner])) <= P.friction_force * 1.001


def test_switches_are_located_inside_the_step():
    """Settling time and state do not depend on the step size: switches are not rounded to it."""
    coarse = simulate(Model.ETMD, P, duration=400.0)
    fine = simulate(Model.ETMD, P, duration=400.0, max_step=2e-5)
    assert coarse.switches > 20
    assert abs(coarse.settling().time_s - fine.settling().time_s) < 1e-4
    assert np.max(np.abs(coarse.z1[:5000] - fine.z1[:5000])) < 1e-7


@pytest.mark.parametrize("model", list(Model))
@pytest.mark.parametrize(("z0", "band"), [(0.03, 0.05), (0.01, 0.05), (0.03, 0.02)])
def test_early_stop_gives_the_full_run_settling_time(model, z0, band):
    full = simulate(model, z1_0=z0, duration=1200.0).settling(band)
    early = simulate(model, z1_0=z0, duration=1200.0, stop_band=band)
    assert early.status is SimulationStatus.SETTLED
    assert early.duration < 1200.0
    assert full.settled
    assert early.settling(band).time_s == pytest.approx(full.time_s, abs=1e-9)


def test_early_stop_runs_to_the_end_when_never_settled():
    run = simulate(Model.FREE, duration=50.0, stop_band=0.05)
    assert run.status is SimulationStatus.COMPLETED
    assert not run.settling(0.05).settled


def test_outputs_and_shapes():
    run = simulate(Model.TMD, duration=2.0, rate=100.0)
    assert run.t.shape == run.z1.shape == run.z2.shape == (201,)
    assert run.t[-1] == pytest.approx(2.0)
    assert run.tensions.shape == (4, 201)
    assert (run.z1[0], run.z2[0], run.v1[0]) == (0.03, 0.03, 0.0)
    assert upward_zero_crossings(run.t, run.z1).size >= 2
    free = simulate(Model.FREE, duration=1.0)
    assert free.z2 is None and free.v2 is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"duration": 0.0}, "duration"), ({"duration": math.inf}, "duration"),
     ({"rate": -5.0}, "rate"), ({"z1_0": math.nan}, "z1_0"), ({"max_step": 0.0}, "max_step"),
     ({"friction_velocity": 0.0}, "friction_velocity"), ({"stop_band": -0.1}, "stop_band")],
)
def test_bad_simulation_arguments(kwargs, message):
    with pytest.raises(SimulationError, match=message):
        simulate(Model.TMD, **kwargs)


def test_model_must_be_an_enum():
    with pytest.raises(SimulationError, match="model must be a Model"):
        simulate("tmd")  # type: ignore[arg-type]


REFERENCE_CASES = {
    "table1_tmd": (Model.TMD, P, {}),
    "table1_etmd": (Model.ETMD, P, {}),
    "initial_slip": (Model.TMD, P, {"v1_0": 0.1, "v2_0": 0.5}),
    "damper_only_displaced": (Model.TMD, P, {"z1_0": 0.0, "z2_0": 0.02}),
    "negative_release": (Model.TMD, P, {"z1_0": -0.03}),
    "shorted_strong_coil": (Model.ETMD, P.replace(R_l=0.0, C_em=8.0), {}),
    "light_friction_stiff_spring": (Model.TMD, P.replace(mu=0.02, k_a=30.0), {}),
}


@pytest.mark.parametrize("case", sorted(REFERENCE_CASES))
def test_against_an_independent_event_driven_reference(case):
    """Stick-slip switches (both directions) and the motion agree with scipy DOP853 + events."""
    model, params, kwargs = REFERENCE_CASES[case]
    _, ref, ref_switches = reference_run(model, params, duration=4.0, **kwargs)
    run = simulate(model, params, duration=4.0, **kwargs)
    assert run.switches == ref_switches
    assert np.max(np.abs(run.z1 - ref[0])) < 5e-8
    assert np.max(np.abs(run.z2 - ref[2])) < 5e-8


def test_locked_damper_against_an_independent_one_mass_solution():
    p = P.replace(mu=1e4)
    mass = p.m_e + p.m_a

    def rhs(_t, y):
        z, v = y
        length = math.sqrt(p.l_o**2 + z * z)
        force = z * (8 * p.f_pt + 4 * p.T_w + 8 * p.k_c * (length - p.l_o)) / length
        return [v, -(force + 8 * p.b_c * z * z / length**2 * v + p.b_f * v) / mass]

    t = np.arange(10001) / 500.0
    ref = solve_ivp(rhs, (0, 20), [0.03, 0.0], method="DOP853", t_eval=t, rtol=1e-11,
                    atol=1e-13).y[0]
    locked = simulate(Model.TMD, p, duration=20.0)
    assert locked.switches == 0 and np.max(np.abs(locked.z1 - ref)) < 1e-7  # RK4 at 2 ms


def test_open_circuit_converges_to_the_tmd():
    tmd = simulate(Model.TMD, P, duration=10.0)
    gaps = [np.max(np.abs(simulate(Model.ETMD, P.replace(R_l=r), duration=10.0).z1 - tmd.z1))
            for r in (1e2, 1e4, 1e6)]
    assert gaps[0] > 1e-5 and gaps[1] < gaps[0] / 20 and gaps[2] < gaps[1] / 20


@pytest.mark.parametrize("model", list(Model))
@pytest.mark.parametrize("kwargs", [{"z1_0": -0.03}, {"z1_0": 0.01, "band": 0.02},
                                    {"friction": Friction.REGULARISED, "friction_velocity": 1e-2}])
def test_early_stop_more_cases(model, kwargs):
    band = kwargs.pop("band", 0.05)
    full = simulate(model, duration=1200.0, **kwargs).settling(band)
    early = simulate(model, duration=1200.0, stop_band=band, **kwargs)
    assert early.status is SimulationStatus.SETTLED and full.settled
    assert early.settling(band).time_s == pytest.approx(full.time_s, abs=1e-9)


def test_settled_only_when_the_energy_proves_it():
    """A record cut before the energy bound is not called settled, whatever its last sample."""
    assert not simulated_settling_time(Model.TMD, duration=349.5).settled
    assert not simulate(Model.TMD, duration=0.282).settling().settled
    early = simulate(Model.TMD, stop_band=0.05)
    assert early.settling(0.05).settled and not early.settling(0.02).settled


def test_bad_stop_band_and_stiff_systems_are_refused():
    with pytest.raises(SimulationError, match="stop_band"):
        simulate(Model.TMD, stop_band=1.5)
    with pytest.raises(SimulationError, match=r"set by the damper damping \(b_a"):
        simulate(Model.TMD, P.replace(m_a=1e-9), duration=5.0)
    with pytest.raises(SimulationError, match=r"set by the cable damping \(b_c, b_f over m_e\)"):
        simulate(Model.FREE, P.replace(m_e=1e-9), duration=5.0)
    with pytest.raises(SimulationError, match="shorten the duration or lower the rate"):
        simulate(Model.FREE, duration=1e9, rate=500.0)
    with pytest.raises(SimulationError, match="gives 1 sample"):
        simulate(Model.TMD, duration=5.0, rate=0.1)
    with pytest.raises(SimulationError, match="z1_0 = 0"):
        simulated_settling_time(Model.FREE, z1_0=0.0)
