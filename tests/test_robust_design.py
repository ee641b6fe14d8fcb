"""Robust design (issue 20): a damper's settling time as a distribution over the release
tolerance and what is not known, design limits, and tuning that optimises a statistic."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from analysis import Model, Parameters
from analysis.settling_distribution import UncertainRange, Uncertainty, percentile
from analysis.simulation import simulate, simulate_tally
from app.cli.main import main
from app.gui.presenter import gauge_target
from app.protocol import load_protocol
from tests.reference_stick_slip import reference_settling_time_locked

ROOT = Path(__file__).resolve().parents[1]
OVER = ["--over", "z0=0.027:0.033:7", "--over", "mu=0.09:0.11:3"]


def test_percentiles_are_numpys_and_a_never_settled_sample_is_infinitely_long():
    x = np.array([3.0, 1.0, 7.0, 2.0, 10.0])
    for q in (0, 25, 50, 90, 100):
        assert percentile(x, q) == pytest.approx(np.percentile(x, q))
    never = np.array([1.0, 2.0, 3.0, 4.0, math.inf])
    assert percentile(never, 50) == 3.0   # rank 2 exactly: the never-settled one not involved
    assert percentile(never, 90) == math.inf  # between 4 s and never: never
    assert percentile(never, 75) == 4.0
    assert percentile(np.array([1.0, 2.0, math.inf, math.inf]), 90) == math.inf  # not NaN


def test_simulate_over_the_tolerance_reproduces_the_independent_table(capsys):
    """The issue's row for tune's old optimum (k_a 10.39, b_a 0.183), from an independent
    exact stick-slip integration: median 1.07, p90 105.0, max 182.3 s over 21 releases."""
    assert main(["simulate", "tmd", "--set", "k_a=10.39", "--set", "b_a=0.183", *OVER,
                 "--stop-when-settled", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    dist = data["distribution"]
    assert dist["n"] == 21 and dist["not_settled"] == 0.0
    assert dist["median"] == pytest.approx(1.07, abs=0.01)
    assert dist["p90"] == pytest.approx(105.0, rel=0.01)
    assert dist["max"] == pytest.approx(182.3, rel=0.01)
    assert dist["worst"]["z0"] == pytest.approx(0.033)
    assert dist["worst"]["mu"] == pytest.approx(0.09)
    assert "long tail" in data["warning"]  # p90 / nominal = 105 / 0.93


def test_latin_hypercube_draws_fill_every_stratum(capsys):
    u = Uncertainty((UncertainRange("z0", 0.027, 0.033), UncertainRange("mu", 0.09, 0.11)),
                    draws=8, seed=3)
    samples = u.samples()
    for name, low, high in (("z0", 0.027, 0.033), ("mu", 0.09, 0.11)):
        strata = sorted(int((s[name] - low) / (high - low) * 8) for s in samples)
        assert strata == list(range(8))  # one sample in each eighth of each range
    assert Uncertainty(u.ranges, draws=8, seed=3).samples() == samples  # seeded
    assert main(["simulate", "tmd", "--over", "z0=0.027:0.033", "--over", "mu=0.09:0.11",
                 "--draws", "8", "--stop-when-settled", "--band", "0.3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["distribution"]["n"] == 8


def test_the_kernels_stroke_is_the_largest_deflection_of_the_whole_decay():
    p = Parameters().replace(k_a=10.39, b_a=0.183)
    tally = simulate_tally(Model.TMD, p, z1_0=0.03, duration=20.0)  # locks at 1.25 s
    whole = simulate(Model.TMD, p, z1_0=0.03, duration=20.0)
    assert tally.stroke_m == pytest.approx(np.max(np.abs(whole.z1 - whole.z2)), rel=1e-9)


def test_a_broken_stroke_limit_is_named(capsys):
    assert main(["simulate", "tmd", "--set", "k_a=10.39", "--set", "b_a=0.183", "--over",
                 "z0=0.029:0.031:2", "--limit", "stroke=0.02", "--stop-when-settled"]) == 0
    out = capsys.readouterr().out
    assert "limit broken   stroke" in out and "> 0.02 m" in out


def test_the_protocols_release_tolerance_is_the_gauge_and_the_range(tmp_path, capsys):
    text = (ROOT / "protocols" / "tmd.toml").read_text()
    path = tmp_path / "tight.toml"
    path.write_text(text.replace("band = 0.05", "band = 0.05\ntolerance_m = 0.002"))
    assert gauge_target(load_protocol(path).release) == pytest.approx((0.03, 0.002))
    assert gauge_target(load_protocol(ROOT / "protocols" / "tmd.toml").release) == \
        pytest.approx((0.03, 0.003))
    assert main(["simulate", "tmd", "--protocol", str(path), "--band", "0.3", "--json",
                 "--stop-when-settled"]) == 0
    dist = json.loads(capsys.readouterr().out)["distribution"]
    assert dist["n"] == 7  # z0 28 to 32 mm, no [variability]


def test_a_robust_tune_claims_what_an_exact_event_driven_evaluation_finds(capsys):
    """A short p90 tuning (one generation after its start designs, about the nominal valley)
    over the issue's 21 releases: its claimed p90 and max within 5 % of the reference
    integrator's on the same 21 points, far below Table 1's p90 (392.5 s in the issue's table).
    The full search (k_a 4 to 40, b_a 0.05 to 3, 400 designs) is benchmarks/bench_robust_tune.py.
    """
    assert main(["tune", "tmd", "--vary", "k_a,b_a", "--bounds", "k_a=9:12", "--bounds",
                 "b_a=0.1:0.3", *OVER, "--objective", "p90", "--grid-points", "3",
                 "--max-evaluations", "70", "--workers", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    best = data["best"]
    assert best["objective"] == "p90" and best["distribution"]["n"] == 21
    assert best["settling_time_s"] == best["distribution"]["p90"]
    p = Parameters().replace(**best["parameters"])
    times = [reference_settling_time_locked(Model.TMD, p.replace(mu=mu), z1_0=z0, max_step=2e-3)
             for z0 in np.linspace(0.027, 0.033, 7) for mu in np.linspace(0.09, 0.11, 3)]
    assert best["distribution"]["p90"] == pytest.approx(np.percentile(times, 90), rel=0.05)
    assert best["distribution"]["max"] == pytest.approx(np.max(times), rel=0.05)
    assert best["distribution"]["p90"] < 392.5 / 2
    assert data["message"].startswith("differential evolution")
    given_up = [e for e in data["evaluations"] if e["status"] == "given_up"]
    assert given_up and all(e["settling_time_s"] is None and "p90" not in e
                            and e["above_s"] >= best["settling_time_s"] for e in given_up)
    released = [e for e in data["evaluations"] if e["status"] != "given_up"]
    assert released and all("p90" in e and "nominal_settling_time_s" not in e for e in released)
    assert data["reference"]["distribution"]["p90"] == pytest.approx(392.5, rel=0.01)
    assert {"min", "median", "p90", "max", "n", "not_settled", "worst"} <= set(
        data["baselines"][0]["distribution"])


def test_sweep_maps_a_statistic_of_each_points_distribution(capsys):
    """Table 1's p90 over the issue's 21 releases is 392.5 s (its independent table)."""
    assert main(["sweep", "tmd", "--grid", "k_a=12:13:2", *OVER, "--statistic", "p90",
                 "--workers", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["statistic"] == "p90" and data["samples"] == 21
    assert data["settling_time_s"][0] == pytest.approx(392.5, rel=0.01)


@pytest.mark.parametrize("argv", [
    ["simulate", "tmd", "--over", "foo=1:2:3"],
    ["simulate", "tmd", "--over", "z0=0.03:0.03:3"],             # empty
    ["simulate", "tmd", "--over", "z0=0.033:0.027:3"],           # reversed
    ["simulate", "tmd", "--over", "z0=0.027:0.033:0"],           # N = 0
    ["simulate", "tmd", "--over", "z0=0.027:0.033:100", "--over", "mu=0.09:0.11:100"],
    ["simulate", "tmd", "--over", "z0=27:33:3"],                 # mm for m
    ["simulate", "tmd", "--over", "z0=0.027:0.033"],             # no N, no --draws
    ["simulate", "tmd", "--draws", "5"],
    ["simulate", "tmd", "--limit", "stroke=0.02"],
    ["simulate", "tmd", "--over", "mu=0.09:0.11:3", "--limit", "reach=2"],
    ["tune", "tmd", "--vary", "k_a", "--over", "k_a=5:6:3"],     # uncertain and varied
    ["tune", "tmd", "--vary", "k_a", "--objective", "p90"],      # no uncertainty
    ["sweep", "tmd", "--grid", "k_a=5:6:3", "--over", "k_a=5:6:3"],
    ["sweep", "tmd", "--grid", "k_a=5:6:3", "--over", "mu=0.09:0.11:3", "--out", "x.txt"],
    ["sweep", "--resume", "x.h5", "--over", "mu=0.09:0.11:3"],
    ["sweep", "tmd", "--grid", "k_a=5:6:3", "--over", "mu=0.09:0.11:3", "--limit",
     "stroke=0.02"],
    ["sweep", "tmd", "--grid", "k_a=5:6:3", "--statistic", "p90"],
])
def test_bad_uncertainty_input_is_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err


def test_a_mass_ratio_limit_keeps_the_optimum_within_it_and_names_who_breaks_it(capsys):
    assert main(["tune", "tmd", "--vary", "m_a,k_a", "--bounds", "m_a=0.02:0.2", "--bounds",
                 "k_a=4:40", "--limit", "mass_ratio=0.1", "--grid-points", "3",
                 "--max-evaluations", "20", "--band", "0.3", "--workers", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["best"]["parameters"]["m_a"] <= 0.1 * Parameters().m_e
    assert data["best"]["limits_broken"] == []
    broken = [e for e in data["evaluations"][:9] if e["parameters"]["m_a"] == 0.2]
    assert len(broken) == 3  # the coarse grid's m_a = 0.2 row: 0.2 / 0.5225 = 0.383 > 0.1
    assert all(e["limits_broken"][0].startswith("mass_ratio 0.383") for e in broken)
