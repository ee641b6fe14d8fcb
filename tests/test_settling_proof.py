"""The settling proof of simulations: the energy bound and the damper locked with its spring loaded.

Expectations are independent of the code under test: hand-computed bounds, a separate one-mass
integration, the event-driven reference of ``tests.reference_stick_slip`` and, for the grid, the
whole 1200 s record itself.
"""

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from analysis import (
    Model,
    Parameters,
    SimulationStatus,
    cables,
    integrator,
    simulate,
    simulated_settling_time,
)
from analysis.simulation import coefficients
from analysis.simulation_defaults import DEFAULT_FRICTION_VELOCITY
from tests.reference_stick_slip import reference_settling_time

P = Parameters()
PRE = 8 * P.f_pt + 4 * P.T_w


def paper_spring_force(z, p=P):
    """Eq. 16-19 with eq. 9, written out again here."""
    length = math.sqrt(p.l_o**2 + z * z)
    return z * (8 * p.f_pt + 4 * p.T_w + 8 * p.k_c * (length - p.l_o)) / length


@pytest.mark.parametrize("z", [0.0, 1e-6, 1.5e-3, 0.03, 0.3])
def test_amplitude_at_energy_inverts_the_cable_potential(z):
    energy = cables.potential_energy(z, P.k_c, P.T_w, P.l_o, P.f_pt)
    assert cables.amplitude_at_energy(energy, P.k_c, P.T_w, P.l_o, P.f_pt) == pytest.approx(
        z, rel=1e-12, abs=1e-18)


def test_amplitude_at_energy_limits():
    # small energy: the linear spring K0 = PRE / l_o, V = K0 Z^2 / 2
    energy = 1e-12
    assert cables.amplitude_at_energy(energy, P.k_c, P.T_w, P.l_o, P.f_pt) == pytest.approx(
        math.sqrt(2 * energy * P.l_o / PRE), rel=1e-6)
    # no pretension: V = 4 k_c e^2, e = sqrt(V / (4 k_c)), z^2 = e (2 l_o + e)
    e = math.sqrt(0.01 / (4 * P.k_c))
    assert cables.amplitude_at_energy(0.01, P.k_c, 0.0, P.l_o, 0.0) == pytest.approx(
        math.sqrt(e * (2 * P.l_o + e)), rel=1e-12)
    assert cables.amplitude_at_energy(0.0, P.k_c, P.T_w, P.l_o, P.f_pt) == 0.0


def test_lock_bound_at_a_turning_point_without_damping_is_the_hand_value():
    """At rest at z = Z with no damping, the stuck pair's largest acceleration is F(Z)/(m_e+m_a)."""
    p = P.replace(b_f=0.0, b_c=0.0)
    c = coefficients(Model.TMD, p, DEFAULT_FRICTION_VELOCITY)
    z, d = 1.2e-3, -3e-3
    expected = p.m_a * paper_spring_force(z, p) / (p.m_e + p.m_a) + p.k_a * abs(d)
    assert integrator.lock_friction_bound(z, 0.0, z - d, c) == pytest.approx(expected, rel=1e-12)


def test_lock_bound_encloses_the_friction_the_stuck_motion_needs():
    """From the equilibrium at full speed: a one-mass integration never needs more than the bound,
    and the bound is no more than 0.5 % above what the motion needs (so it proves locking early)."""
    mass = P.m_e + P.m_a
    v0, d = 0.02, 4e-3

    def accel(z, v):
        length = np.sqrt(P.l_o**2 + z * z)
        return -(z * (PRE + 8 * P.k_c * (length - P.l_o)) / length
                 + (8 * P.b_c * z * z / length**2 + P.b_f) * v) / mass

    t = np.linspace(0.0, 3.0, 30001)
    sol = solve_ivp(lambda _t, u: [u[1], accel(u[0], u[1])], (0.0, 3.0), [0.0, v0],
                    method="DOP853", t_eval=t, rtol=1e-11, atol=1e-14)
    need = np.max(np.abs(P.m_a * accel(sol.y[0], sol.y[1]) - P.k_a * d))
    c = coefficients(Model.TMD, P, DEFAULT_FRICTION_VELOCITY)
    bound = integrator.lock_friction_bound(0.0, v0, -d, c)
    assert need <= bound <= need * 1.005


# Dampers that lock for good with their spring loaded (the energy bound alone fails for most):
# model, parameters, release (z1_0, z2_0), band, seconds until the last switch is surely past,
# length of the reference record (s), at least 40 s past the settling time.
LOCKED_CASES = {
    "issue_example": (Model.TMD, {"m_a": 0.1, "k_a": 14.0}, (0.03, None), 0.05, 2.0, 170.0),
    "settles_in_a_second": (Model.TMD, {"m_a": 0.13, "k_a": 16.0}, (0.03, None), 0.05, 2.0, 40.0),
    "light_friction_negative": (Model.TMD, {"m_a": 0.1, "k_a": 14.0, "mu": 0.05},
                                (-0.03, None), 0.05, 2.5, 150.0),
    "light_friction_band_2pc": (Model.TMD, {"m_a": 0.2, "k_a": 22.0, "mu": 0.05},
                                (-0.03, None), 0.02, 3.0, 480.0),
    "heavy_friction": (Model.TMD, {"m_a": 0.2, "k_a": 22.0, "mu": 0.2}, (0.03, None), 0.05,
                       2.0, 500.0),
    "damper_released_at_rest": (Model.TMD, {"m_a": 0.1, "k_a": 14.0}, (0.03, 0.0), 0.05, 2.0,
                                270.0),
    "etmd_many_switches": (Model.ETMD, {"m_a": 0.15, "k_a": 18.0}, (0.03, None), 0.05, 8.0,
                           40.0),
    "etmd_negative": (Model.ETMD, {"m_a": 0.2, "k_a": 18.0}, (-0.03, None), 0.05, 2.0, 300.0),
}


@pytest.mark.parametrize("case", sorted(LOCKED_CASES))
def test_locked_damper_settling_time_against_the_event_driven_reference(case):
    """The early-stopped settling time equals the reference record's within 1e-5 s (positions
    agree within 5e-8 m, the band edge is crossed at about 0.02 m/s: 2.5e-6 s)."""
    model, changes, (z1_0, z2_0), band, switching_s, duration = LOCKED_CASES[case]
    p = P.replace(**changes)
    expected = reference_settling_time(model, p, z1_0=z1_0, z2_0=z2_0, band=band,
                                       switching_s=switching_s, duration=duration)
    result = simulated_settling_time(model, p, z1_0=z1_0, z2_0=z2_0, band=band)
    assert result.settled
    assert result.time_s == pytest.approx(expected, abs=1e-5)
    assert result.note.startswith("proved")


def test_the_issue_example_is_proved_by_the_locked_damper_and_stops_early():
    p = P.replace(m_a=0.1, k_a=14.0)
    full = simulate(Model.TMD, p)
    assert full.energy()[-1] > cables.potential_energy(0.0015, p.k_c, p.T_w, p.l_o, p.f_pt)
    early = simulate(Model.TMD, p, stop_band=0.05)
    assert early.status is SimulationStatus.SETTLED and early.duration < 130.0
    assert "locked for good" in early.settling().note
    assert early.settling().time_s == pytest.approx(full.settling().time_s, abs=1e-9)


# 9 x 9 x 2 TMD points (the issue's grid at double steps) and 4 x 5 x 2 ETMD points.
GRID = (
    [(Model.TMD, m_a, k_a, mu) for m_a, k_a, mu in itertools.product(
        np.round(np.arange(0.04, 0.201, 0.02), 3), np.arange(6.0, 38.1, 4.0), (0.05, 0.1))]
    + [(Model.ETMD, m_a, k_a, mu) for m_a, k_a, mu in itertools.product(
        (0.05, 0.1, 0.15, 0.2), (6.0, 14.0, 18.0, 22.0, 30.0), (0.05, 0.1))]
)


def evidently_settled(run, band, tail_s=100.0):
    """Judged from the record alone: inside the band and the damper stuck over its last stretch."""
    tail = run.t >= run.t[-1] - tail_s
    inside = np.all(np.abs(run.z1[tail]) <= band * abs(run.z1[0]))
    return bool(inside and np.all(run.v1[tail] == run.v2[tail]))


def test_design_grid_settles_where_the_record_does_and_early_equals_full():
    band = 0.05
    wrong, differences = [], []
    for model, m_a, k_a, mu in GRID:
        p = P.replace(m_a=float(m_a), k_a=float(k_a), mu=mu)
        full_run = simulate(model, p, duration=1200.0)
        full = full_run.settling(band)
        early = simulated_settling_time(model, p, band=band)
        if evidently_settled(full_run, band) and not full.settled:
            wrong.append((model.value, m_a, k_a, mu, full.note))
        if early.settled != full.settled:
            wrong.append((model.value, m_a, k_a, mu, "early and full verdicts differ"))
        elif full.settled:
            differences.append(abs(early.time_s - full.time_s))
    assert not wrong
    assert max(differences) < 1e-9


def test_unproved_verdicts_say_why():
    run = simulate(Model.TMD, duration=349.5)  # inside the band, energy still too high
    cut = run.settling()
    assert not cut.settled and math.isnan(cut.time_s)
    last_out = run.t[np.flatnonzero(np.abs(run.z1) > 0.0015)[-1]]
    inside_s = float(cut.note.split("inside the band for the last ")[1].split(" s")[0])
    assert 349.5 - last_out - 2e-3 <= inside_s <= 349.5 - last_out
    assert "could still carry z1 to the band edge" in cut.note
    assert "outside the band" in simulate(Model.FREE, duration=50.0).settling().note
    slipping = simulate(Model.TMD, duration=0.75).settling(0.5)  # inside a 50 % band, slipping
    assert not slipping.settled and "the damper is slipping" in slipping.note


def test_a_stuck_damper_that_will_slip_is_not_called_locked():
    """Released stuck with the spring pulling k_a d = 0.06 N against mu m_a g = 0.0657 N: at the
    far turning point the pair needs m_a F(2 mm) / (m_e + m_a) = 0.020 N more, so the damper must
    slip; while it is still stuck (and inside a 90 % band) nothing may be proved."""
    release = {"z1_0": 0.002, "z2_0": 0.007}
    cut = simulate(Model.TMD, duration=0.1, **release)
    assert cut.v1[-1] == cut.v2[-1] and abs(cut.z1[-1]) < 0.9 * 0.002
    s = cut.settling(0.9)
    assert not s.settled and "the damper is stuck, but friction up to" in s.note
    need = float(s.note.split("friction up to ")[1].split(" N")[0])
    hand = P.m_a * paper_spring_force(0.002) / (P.m_e + P.m_a) + P.k_a * 0.005
    assert need == pytest.approx(hand, rel=2e-3)  # the cut state has lost a little energy
    assert simulate(Model.TMD, duration=1.0, **release).switches > 0  # it does slip


@pytest.mark.parametrize(
    ("d", "v2_offset", "exact", "expected"),
    [(4.5e-3, 0.0, True, integrator.PROVEN_BY_LOCK),
     (4.5e-3, 0.0, False, integrator.NOT_PROVEN),  # regularised friction holds nothing
     (4.5e-3, 1e-9, True, integrator.NOT_PROVEN),  # slipping
     (5.4e-3, 0.0, True, integrator.NOT_PROVEN),  # could need more than mu m_a g
     (1e-3, 1e-9, True, integrator.PROVEN_BY_ENERGY)],
)
def test_settling_proof_on_hand_built_states(d, v2_offset, exact, expected):
    """z1 = 0.1 mm at rest, band edge 1.5 mm (V = 9.945e-5 J), mu m_a g = 0.06573 N: the spring
    holds k_a d^2 / 2 = 1.2e-4 J at d = 4.5 mm (more than V, so the energy bound fails) and needs
    k_a d = 0.054 N, plus at most m_a K0 0.1 mm / (m_e + m_a) = 0.001 N; at 5.4 mm 0.0648 + 0.001 N
    is more than mu m_a g; at 1 mm the whole energy is below V."""
    c = coefficients(Model.TMD, P, DEFAULT_FRICTION_VELOCITY)
    edge = cables.potential_energy(1.5e-3, P.k_c, P.T_w, P.l_o, P.f_pt)
    z1 = 1e-4
    assert integrator.settling_proof(z1, 0.0, z1 - d, v2_offset, True, exact, c, edge) == expected
