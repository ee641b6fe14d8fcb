"""Identified parameters as the start of a study: the file, the draws, the propagated interval."""

import json

import numpy as np
import pytest

from analysis import Model, Parameters, simulated_settling_time
from analysis.uncertainty import draw, identified_from_summary, settling_uncertainty
from app.cli.main import main


def summary(b_c=(90.0, 0.9), mu=(0.1, 0.002), rho=-0.5):
    """An object shaped like ``identify --json``'s (names in another order in the matrix)."""
    return {
        "parameters": {"b_c": {"value": b_c[0], "stderr": b_c[1]},
                       "mu": {"value": mu[0], "stderr": mu[1]}},
        "correlation": {"names": ["mu", "b_c"], "matrix": [[1.0, rho], [rho, 1.0]]},
    }


def test_draws_follow_the_identified_covariance():
    identified = identified_from_summary(summary())
    expected = np.array([[0.81, -0.5 * 0.9 * 0.002], [-0.5 * 0.9 * 0.002, 0.002**2]])
    np.testing.assert_allclose(identified.covariance, expected, rtol=1e-12)
    drawn = draw(identified, Parameters(), 4000, np.random.default_rng(3))
    x = np.array([[p.b_c, p.mu] for p in drawn])
    np.testing.assert_allclose(x.mean(axis=0), [90.0, 0.1], rtol=2e-3)
    np.testing.assert_allclose(np.cov(x.T), expected, rtol=0.1, atol=1e-9)


def test_sampled_interval_matches_the_linearisation_where_it_is_smooth():
    """Free model, b_c known to 1 %: the settling time is locally linear in b_c."""
    identified = identified_from_summary({
        "parameters": {"b_c": {"value": 90.0, "stderr": 0.9}},
        "correlation": {"names": ["b_c"], "matrix": [[1.0]]},
    })
    band = 0.2  # a short run
    result = settling_uncertainty(Model.FREE, Parameters(), identified, samples=100, seed=1,
                                  band=band)

    def settling(b_c):
        return simulated_settling_time(Model.FREE, Parameters(b_c=b_c), band=band).time_s

    slope = (settling(90.9) - settling(89.1)) / 1.8
    assert result.nominal_s == pytest.approx(settling(90.0))
    assert result.low_s < result.nominal_s < result.high_s
    assert result.half_width_s == pytest.approx(1.96 * abs(slope) * 0.9, rel=0.3)


def test_no_spread_without_uncertainty():
    identified = identified_from_summary(summary(b_c=(90.0, 0.0), mu=(0.1, 0.0)))
    result = settling_uncertainty(Model.TMD, Parameters(), identified, samples=10)
    assert result.low_s == result.high_s == pytest.approx(result.nominal_s, abs=1e-12)


def test_simulate_with_parameters_file(tmp_path, capsys):
    path = tmp_path / "ident.json"
    path.write_text(json.dumps(summary(b_c=(80.0, 0.8), mu=(0.09, 0.001))))
    code = main(["simulate", "tmd", "--parameters", str(path), "--samples", "20", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0
    assert data["parameters"]["b_c"] == 80.0 and data["parameters"]["mu"] == 0.09
    expected = simulated_settling_time(Model.TMD, Parameters(b_c=80.0, mu=0.09))
    assert data["settling_time_s"] == pytest.approx(expected.time_s, abs=1e-9)
    low, high = data["settling_time_95_s"]
    assert low <= data["settling_time_s"] <= high and data["uncertainty_method"] == "sampling"
    # a parameter fixed with --set is no longer uncertain: with both fixed, no interval at all
    main(["simulate", "tmd", "--parameters", str(path), "--set", "b_c=85", "--set", "mu=0.1",
          "--json"])
    data = json.loads(capsys.readouterr().out)
    assert data["settling_time_95_s"] is None and data["parameters"]["b_c"] == 85.0


@pytest.mark.parametrize("content", ["{", "[]", '{"parameters": {"mu": {"value": 0.1}}}',
                                     json.dumps(summary(mu=(-1.0, 0.1)))])
def test_bad_parameters_file(tmp_path, capsys, content):
    path = tmp_path / "bad.json"
    path.write_text(content)
    assert main(["simulate", "tmd", "--parameters", str(path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_sweep_and_tune_start_from_the_identified_bench(tmp_path, capsys):
    path = tmp_path / "ident.json"
    path.write_text(json.dumps(summary(b_c=(80.0, 0.8), mu=(0.09, 0.001))))
    out = tmp_path / "s.csv"
    quick = ["--band", "0.3", "--samples", "10", "--workers", "1", "--json"]  # short runs
    code = main(["sweep", "tmd", "--grid", "k_a=8:12:2", "--parameters", str(path),
                 "--out", str(out), *quick])
    data = json.loads(capsys.readouterr().out)
    assert code == 0
    assert data["parameters"]["b_c"] == 80.0 and data["parameters_file"] == str(path)
    best = data["best"]["settling_time_s"]
    assert data["uncertainty"]["low_s"] <= best <= data["uncertainty"]["high_s"]
    expected = simulated_settling_time(Model.TMD, Parameters(b_c=80.0, mu=0.09, k_a=8.0),
                                       band=0.3)
    assert data["settling_time_s"][0] == pytest.approx(expected.time_s, abs=1e-9)
    code = main(["tune", "tmd", "--vary", "k_a", "--grid-points", "3", "--max-evaluations", "3",
                 "--parameters", str(path), *quick])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and data["uncertainty_method"] == "sampling"
    low, high = data["best"]["uncertainty_95_s"]
    assert low <= data["best"]["settling_time_s"] <= high


def three(matrix, stderr=(0.9, 0.002, 0.001)):
    """b_c, mu and m_a with the given correlation matrix (in that order)."""
    values = (90.0, 0.1, Parameters().m_a)
    return {"parameters": {n: {"value": v, "stderr": e}
                           for n, v, e in zip(("b_c", "mu", "m_a"), values, stderr, strict=True)},
            "correlation": {"names": ["b_c", "mu", "m_a"], "matrix": matrix}}


NOT_AN_ESTIMATE = {
    "nan correlation": (summary(rho=float("nan")), "not finite"),
    "inf correlation": (summary(rho=float("inf")), "not finite"),
    "correlation above 1": (summary(rho=1.5), "outside -1 to 1"),
    "correlation below -1": (summary(rho=-1.01), "outside -1 to 1"),
    "asymmetric": ({**summary(), "correlation": {"names": ["mu", "b_c"],
                                                 "matrix": [[1.0, 0.5], [0.2, 1.0]]}},
                   "not symmetric"),
    "diagonal not 1": ({**summary(), "correlation": {"names": ["mu", "b_c"],
                                                     "matrix": [[2.0, 0.5], [0.5, 1.0]]}},
                       "with itself is 2"),
    "not positive semi-definite": (three([[1.0, 0.9, 0.9], [0.9, 1.0, -0.9],
                                          [0.9, -0.9, 1.0]]), "not positive semi-definite"),
    "stderr far above the value": (summary(mu=(0.1, 1e6)), "mu = 0.1 with a standard error"),
    "stderr just above the value": (summary(b_c=(90.0, 90.5)), "b_c = 90 with a standard error"),
    "nan value": (summary(b_c=(float("nan"), 0.9)), "b_c"),
}


@pytest.mark.parametrize("case", NOT_AN_ESTIMATE)
@pytest.mark.parametrize("command", [
    ["simulate", "tmd"],
    ["sweep", "tmd", "--grid", "k_a=8:12:2"],
    ["tune", "tmd", "--vary", "k_a", "--grid-points", "3", "--max-evaluations", "3"],
], ids=["simulate", "sweep", "tune"])
def test_a_covariance_no_estimate_has_is_refused_before_computing(tmp_path, capsys, case,
                                                                   command):
    content, words = NOT_AN_ESTIMATE[case]
    path = tmp_path / "ident.json"
    path.write_text(json.dumps(content))
    argv = [*command, "--parameters", str(path), "--band", "0.3", "--samples", "10"]
    out = tmp_path / "s.csv"
    if command[0] == "sweep":
        argv += ["--out", str(out)]
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    captured = capsys.readouterr()
    assert exc.value.code == 2, captured.err
    assert len(captured.err.strip().splitlines()) == 1 and "Traceback" not in captured.err
    assert f"--parameters {path}" in captured.err and words in captured.err, captured.err
    assert captured.out == "" and not out.exists()


def test_the_largest_plausible_errors_and_rounded_correlations_are_accepted():
    """A standard error equal to the value, and a singular matrix printed to four digits."""
    rounded = three([[1.0, 0.7072, 0.7072], [0.7072, 1.0, 0.0], [0.7072, 0.0, 1.0]],
                    stderr=(90.0, 0.1, 0.0))
    identified = identified_from_summary(rounded)
    assert identified.stderr[0] == 90.0
    assert np.linalg.eigvalsh(identified.correlation)[0] < 0  # just below 0 from the rounding
