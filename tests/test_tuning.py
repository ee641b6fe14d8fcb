"""Tuning: the classical formulas against linear systems solved here, and the optimiser against
the grid it starts from."""

import json
import math
import re

import numpy as np
import pytest
from scipy.optimize import brentq, minimize

from analysis import Model, Parameters, cables, simulated_settling_time
from analysis.grid import GridAxis, GridError
from analysis.settling_distribution import UncertainRange, Uncertainty
from analysis.sweep import PointStatus, SweepSpec, run_sweep
from analysis.tuning import (
    Evaluation,
    TuningSpec,
    classical_tunings,
    den_hartog,
    free_decay_optimum,
    linear_primary,
    tune,
    tuning_study,
    valley_starts,
)
from app.cli.main import main

M = 0.128  # mass ratio of Table 1, m_a / m_e


def receptance(f, c, w, m=M):
    """|X1 / X_static| of an undamped unit primary (mass 1, frequency 1) with a damper of mass
    ``m``, frequency ratio ``f`` and viscous coefficient ``c``, at frequencies ``w``."""
    k = m * f * f
    a = k - m * w**2 + 1j * w * c
    det = (1 + k - w**2 + 1j * w * c) * a - (k + 1j * w * c) ** 2
    return np.abs(a / det)


def state_matrix(f, zeta, m=M):
    """State matrix of that system with ``c = 2 zeta m f`` (zeta relative to the damper)."""
    k, c = m * f * f, 2 * zeta * m * f
    mass = np.diag([1.0, m])
    stiff = np.array([[1 + k, -k], [-k, k]])
    damp = np.array([[c, -c], [-c, c]])
    return np.block([[np.zeros((2, 2)), np.eye(2)],
                     [-np.linalg.solve(mass, stiff), -np.linalg.solve(mass, damp)]])


def fixed_points(f):
    """Frequencies where the curves of every damping cross (zeta -> 0 and zeta -> infinity)."""
    w = np.linspace(0.6, 1.4, 400_001)
    diff = receptance(f, 1e-4, w) - receptance(f, 1e4, w)
    k = np.flatnonzero(np.sign(diff[:-1]) != np.sign(diff[1:]))
    return w[k]


def test_den_hartog_frequency_gives_equal_fixed_points():
    f, _ = den_hartog(M)
    heights = receptance(f, 0.05, fixed_points(f))
    assert heights.size == 2
    assert heights[0] == pytest.approx(heights[1], rel=1e-4)
    assert heights[0] == pytest.approx(math.sqrt(1 + 2 / M), rel=1e-4)  # Den Hartog's height
    detuned = receptance(1.05 * f, 0.05, fixed_points(1.05 * f))
    assert abs(detuned[0] - detuned[1]) > 0.05 * detuned[0]


def test_den_hartog_damping_averages_the_flat_fixed_point_conditions():
    """Den Hartog's zeta: the mean square of the two values that make the response flat at one
    fixed point each, c = 2 zeta m_a w1."""
    f, zeta = den_hartog(M)

    def slope(c, w):
        h = 1e-6
        return receptance(f, c, w + h) - receptance(f, c, w - h)

    flat = [brentq(lambda c, w=w: slope(c, w), 1e-3, 1.0) for w in fixed_points(f)]
    assert np.mean(np.square(flat)) == pytest.approx((2 * zeta * M) ** 2, rel=1e-4)


def test_h_infinity_optimum_of_the_frequency_response_is_near_den_hartog():
    f, zeta = den_hartog(M)
    w = np.linspace(0.5, 1.5, 20_001)
    c = 2 * zeta * M
    best = minimize(lambda x: receptance(x[0], x[1], w).max(), [f, c], method="Nelder-Mead",
                    options={"xatol": 1e-9, "fatol": 1e-12})
    assert best.x[0] == pytest.approx(f, rel=1e-3)
    assert best.x[1] == pytest.approx(c, rel=0.02)  # Den Hartog's zeta is an approximation
    assert best.fun == pytest.approx(math.sqrt(1 + 2 / M), rel=5e-3)
    assert receptance(f, c, w).max() == pytest.approx(best.fun, rel=0.01)


def test_free_decay_optimum_maximises_the_slowest_decay_rate():
    def slowest(x):
        return np.max(np.linalg.eigvals(state_matrix(*x)).real)

    best = minimize(slowest, [0.95, 0.2], method="Nelder-Mead",
                    options={"xatol": 1e-10, "fatol": 1e-14})
    f, zeta = free_decay_optimum(M)
    assert best.x[0] == pytest.approx(f, rel=1e-5)
    assert best.x[1] == pytest.approx(zeta, rel=1e-4)


def test_linear_primary_is_the_cable_stiffness_at_equilibrium():
    p = Parameters()
    h = 1e-7
    slope = (cables.spring_force(h, p.k_c, p.T_w, p.l_o, p.f_pt)
             - cables.spring_force(-h, p.k_c, p.T_w, p.l_o, p.f_pt)) / (2 * h)
    primary = linear_primary(p)
    assert primary.stiffness_n_per_m == pytest.approx(slope, rel=1e-8)
    assert primary.frequency_rad_s == pytest.approx(math.sqrt(88.30188679 / 0.5225), rel=1e-8)


def test_classical_tunings_as_parameters():
    p = Parameters()
    w1 = linear_primary(p).frequency_rad_s
    m = p.m_a / p.m_e
    dh, fd = classical_tunings(Model.TMD, p)
    assert dh.changes["k_a"] == pytest.approx(p.m_a * (w1 / (1 + m)) ** 2, rel=1e-12)
    assert dh.changes["b_a"] == pytest.approx(
        2 * math.sqrt(3 * m / (8 * (1 + m) ** 3)) * p.m_a * w1, rel=1e-12)
    assert fd.changes["b_a"] == pytest.approx(2 * math.sqrt(m / (1 + m)) * p.m_a * w1 / (1 + m))
    strong = p.replace(C_em=8.0, b_a=0.05)
    for tuning in classical_tunings(Model.ETMD, strong):
        assert tuning.feasible
        tuned = strong.replace(**tuning.changes)
        assert Model.ETMD.relative_damping(tuned) == pytest.approx(tuning.viscous_n_s_per_m)
    weak = classical_tunings(Model.ETMD, p)  # Table 1: b_a = 0.4 alone exceeds Den Hartog's c
    assert not weak[0].feasible and "open circuit" in weak[0].note
    assert not weak[1].feasible and weak[1].changes["R_l"] == 0.0
    with pytest.raises(GridError):
        classical_tunings(Model.FREE, p)


def test_tuning_is_at_least_as_good_as_the_best_grid_point():
    bounds = {"k_a": (4.0, 30.0)}
    grid = run_sweep(SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 30.0, 14),)))
    settled = grid.status == PointStatus.SETTLED
    result = tune(TuningSpec(Model.TMD, Parameters(), bounds, grid_points=5, max_evaluations=45))
    assert result.best.status is PointStatus.SETTLED
    assert result.best.settling_time_s <= np.min(grid.settling_time_s[settled]) + 1e-9
    again = simulated_settling_time(Model.TMD, Parameters(**result.best.parameters))
    assert again.time_s == pytest.approx(result.best.settling_time_s, abs=1e-9)
    assert 5 < len(result.evaluations) <= 45


def test_the_local_refinement_improves_on_the_optimisers_best():
    """Inside the nominal valley (k_a 9-12, b_a 0.1-0.3) the designs after the differential
    evolution are the refinement's: about half the budget, and the best of all among them,
    strictly better than the evolution's, its settling time that of a fresh simulation."""
    spec = TuningSpec(Model.TMD, Parameters(), {"k_a": (9.0, 12.0), "b_a": (0.1, 0.3)},
                      grid_points=3, max_evaluations=80)
    result = tune(spec)
    refined = int(re.search(r"local refinement of its best: (\d+) designs", result.message)[1])
    assert len(result.evaluations) == 80 and refined >= (80 - 9) // 3
    before, after = result.evaluations[:-refined], result.evaluations[-refined:]
    assert result.best in after
    assert result.best.settling_time_s < min(e.settling_time_s for e in before)
    again = simulated_settling_time(Model.TMD, Parameters(**result.best.parameters))
    assert again.time_s == pytest.approx(result.best.settling_time_s, abs=1e-9)


def test_a_robust_tuning_starts_from_the_nominal_valley_spread():
    """tuning_study's statistic tuning evaluates valley_starts of its nominal tuning."""
    spec = TuningSpec(Model.TMD, Parameters(), {"k_a": (9.0, 12.0), "b_a": (0.1, 0.3)},
                      grid_points=3, max_evaluations=45, objective="p90", band=0.3,
                      duration=60.0, uncertainty=Uncertainty((UncertainRange("z0", 0.027,
                                                                             0.033, 3),)))
    study = tuning_study(spec, samples=2)
    ranked = sorted(study.nominal_tuning.evaluations,
                    key=lambda e: (math.isnan(e.settling_time_s), e.settling_time_s))
    starts = valley_starts(ranked, spec.bounds, spec.duration)
    tried = [e.parameters for e in study.tuning.evaluations]
    assert len(starts) == 15 and all(s in tried for s in starts)


def test_the_robust_starts_spread_over_the_nominal_valley():
    """A nominal valley along k_a = 100 m_a, its optimum at one end (m_a 0.145, 0.7 s), the
    others up to 1.4 s (twice the best) and two outside it: the starts are the optimum, then
    the valley's far end, then its middle, never the designs outside it while the valley has
    more; a valley of fewer designs than asked is filled with the next best."""
    valley = [Evaluation({"m_a": m, "k_a": 100 * m}, 0.7 + 7 * (0.145 - m), PointStatus.SETTLED)
              for m in np.linspace(0.145, 0.045, 11)]
    outside = [Evaluation({"m_a": 0.15, "k_a": 4.0}, 1.5, PointStatus.SETTLED),
               Evaluation({"m_a": 0.02, "k_a": 40.0}, math.nan, PointStatus.NOT_SETTLED)]
    ranked = valley + outside
    bounds = {"m_a": (0.02, 0.2), "k_a": (4.0, 40.0)}
    starts = valley_starts(ranked, bounds, 600.0, count=3)
    assert [round(s["m_a"], 3) for s in starts] == [0.145, 0.045, 0.095]
    every = valley_starts(ranked, bounds, 600.0, count=11)
    assert sorted(s["m_a"] for s in every) == sorted(e.parameters["m_a"] for e in valley)
    assert valley_starts(ranked, bounds, 600.0, count=13)[11:] == [e.parameters for e in outside]


def test_a_grid_smaller_than_the_optimisers_first_population(capsys):
    """Two grid points, and differential evolution needs five to start: random designs within
    the bounds complete its first population, and the evaluations stay within the budget."""
    spec = TuningSpec(Model.TMD, Parameters(), {"k_a": (4.0, 30.0)}, grid_points=2,
                      max_evaluations=12, band=0.3)
    result = tune(spec)
    assert result.message.startswith("differential evolution")
    assert 2 < len(result.evaluations) <= 12
    assert all(4.0 <= e.parameters["k_a"] <= 30.0 for e in result.evaluations)
    again = simulated_settling_time(Model.TMD, Parameters(**result.best.parameters), band=0.3)
    assert again.time_s == pytest.approx(result.best.settling_time_s, abs=1e-9)
    assert main(["tune", "tmd", "--vary", "k_a,b_a", "--grid-points", "2", "--max-evaluations",
                 "14", "--band", "0.3", "--workers", "1", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["evaluations"]) <= 14


def test_tune_json_contract(capsys):
    code = main(["tune", "tmd", "--vary", "k_a,b_a", "--grid-points", "3",
                 "--max-evaluations", "20", "--workers", "1", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0
    assert set(data["best"]) >= {"parameters", "settling_time_s"}
    assert set(data["best"]["parameters"]) == {"k_a", "b_a"}
    assert [b["name"] for b in data["baselines"]] == ["den_hartog", "free_decay"]
    for b in data["baselines"]:
        expected = simulated_settling_time(Model.TMD, Parameters(**b["parameters"]))
        assert b["settling_time_s"] == pytest.approx(expected.time_s, abs=1e-9)
    assert 9 <= len(data["evaluations"]) <= 20
    best = min(e["settling_time_s"] for e in data["evaluations"] if e["settling_time_s"])
    assert data["best"]["settling_time_s"] == best


@pytest.mark.parametrize("argv", [
    ["tmd", "--vary", "R_l"],
    ["tmd", "--vary", "foo"],
    ["tmd", "--vary", "k_c"],                         # no default range
    ["tmd", "--vary", "k_a", "--bounds", "k_a=5:4"],
    ["tmd", "--vary", "k_a", "--bounds", "mu=0:1"],
    ["tmd", "--vary", "mu", "--bounds", "mu=-1:1"],
    ["tmd", "--vary", "k_a", "--max-evaluations", "0"],
    ["tmd", "--vary", "k_a,m_a", "--grid-points", "30", "--max-evaluations", "100"],
    ["tmd", "--vary", "k_a", "--set", "k_a=3"],
    ["tmd", "--vary", "k_a", "--bounds", "k_a=1e-6:1e9"],  # a corner too stiff to integrate
    ["tmd", "--vary", "k_a,b_a,m_a"],                 # the coarse grid has at most two axes
])
def test_tune_bad_input(argv, capsys):
    assert main(["tune", *argv]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_full_coarse_grid_says_what_to_do(capsys):
    assert main(["tune", "tmd", "--vary", "k_a,b_a", "--max-evaluations", "12"]) == 2
    err = capsys.readouterr().err
    assert "coarse grid (49 points) exceeds --max-evaluations 12" in err
    assert "raise --max-evaluations or lower --grid-points" in err
