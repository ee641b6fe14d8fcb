"""Cable forces, energy and corner tensions against hand-derived expressions."""

import numpy as np
import pytest

from analysis import Parameters, cables

P = Parameters()
ARGS = (P.k_c, P.T_w, P.l_o, P.f_pt)


def paper_eq_17_19(z):
    """Eq. 16-19 written out literally, eight cables."""
    root = np.sqrt(P.l_o**2 + z**2)
    upper = z * ((P.f_pt + P.T_w) - P.k_c * (P.l_o - root)) / root
    lower = z * (P.f_pt - P.k_c * (P.l_o - root)) / root
    return 4 * upper + 4 * lower


@pytest.mark.parametrize("z", [-0.05, -0.03, -1e-3, 0.0, 2e-4, 0.01, 0.03, 0.3])
def test_spring_force_is_the_papers_equation(z):
    assert cables.spring_force(z, *ARGS) == pytest.approx(paper_eq_17_19(z), rel=1e-12, abs=1e-15)


def test_damping_force_is_eq_21():
    z, v = 0.02, -0.7
    expected = 8 * P.b_c * z**2 / (P.l_o**2 + z**2) * v
    assert cables.damping_force(z, v, P.b_c, P.l_o) == pytest.approx(expected, rel=1e-14)


def test_elongation_has_no_cancellation_at_small_z():
    z = 1e-7
    assert cables.elongation(z, P.l_o) == pytest.approx(z**2 / (2 * P.l_o), rel=1e-9)


def test_spring_force_is_the_gradient_of_the_potential():
    z = np.linspace(-0.05, 0.05, 41)
    h = 1e-7
    energy = cables.potential_energy
    numeric = (energy(z + h, *ARGS) - energy(z - h, *ARGS)) / (2 * h)
    assert np.allclose(numeric, cables.spring_force(z, *ARGS), rtol=1e-6, atol=1e-9)
    assert cables.potential_energy(0.0, *ARGS) == 0.0


def test_linear_stiffness_from_pretension():
    z = 1e-6
    assert cables.spring_force(z, *ARGS) / z == pytest.approx(P.linear_stiffness, rel=1e-8)


def test_corner_tensions_at_rest_are_the_pretensions():
    t = cables.corner_tensions(0.0, 0.0, P.k_c, P.b_c, P.T_w, P.l_o, P.f_pt)
    assert t.tolist() == [2 * (P.f_pt + P.T_w)] * 2 + [2 * P.f_pt] * 2


def test_corner_tensions_resolve_to_the_cable_force():
    """The z components of the eight segment tensions sum to eq. 16-21."""
    z = np.array([0.03, -0.012, 0.004])
    v = np.array([0.2, 0.5, -0.1])
    t = cables.corner_tensions(z, v, P.k_c, P.b_c, P.T_w, P.l_o, P.f_pt)
    assert t.shape == (4, 3)
    along_z = t.sum(axis=0) * z / np.sqrt(P.l_o**2 + z**2)
    expected = cables.spring_force(z, *ARGS) + cables.damping_force(z, v, P.b_c, P.l_o)
    assert np.allclose(along_z, expected, rtol=1e-12)
