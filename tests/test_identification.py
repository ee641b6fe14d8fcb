"""Identification: recover known, non-default parameters from noisy, offset, quantised decays."""

import dataclasses
import json
import math
import subprocess
import sys
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi2

from analysis import Model, Parameters, cables, identify, simulate, tension_check
from analysis.grid import MAX_POINT_STEPS
from analysis.identification import (
    DecayRecord,
    FitCostError,
    FitFailedError,
    check_cost,
    unidentifiable,
)
from analysis.parameters import FITTABLE
from app.cli.main import main
from app.errors import UsageError
from app.identification_run import between_runs, identify_recordings
from app.import_record import import_record
from daq.channels import load_channel_map

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"

TRUTH = Parameters(k_c=22_000.0, b_c=80.0, mu=0.12, b_a=0.35, C_em=3.0)
RUNS = [("free", Model.FREE, 20.0), ("tmd", Model.TMD, 20.0), ("etmd_5", Model.ETMD, 5.0),
        ("etmd_100", Model.ETMD, 100.0)]


def measured(z, offset, rng):
    """0.01 mm noise, a zero offset, 0.002 mm quantisation."""
    return np.round((z + offset + rng.normal(0.0, 1e-5, z.size)) / 2e-6) * 2e-6


@pytest.fixture(scope="module")
def runs():
    rng = np.random.default_rng(7)
    out = {}
    for name, model, r_l in RUNS:
        run = simulate(model, TRUTH.replace(R_l=r_l), duration=1200.0)
        z1 = measured(run.z1, 2e-5, rng)
        z2 = measured(run.z2, -2e-5, rng) if run.z2 is not None else None
        out[name] = (model, r_l, run, z1, z2)
    return out


def test_joint_fit_recovers_the_truth_within_its_standard_errors(runs):
    """Measured on these runs (seed 7): errors 0.001 % (mu) to 0.042 % (b_c), at most 1.5
    standard errors; standard errors 0.002 % (k_c) to 0.033 % (b_c) of the values."""
    records = [DecayRecord(model, Parameters(R_l=r_l), run.t, z1, z2, name)
               for name, (model, r_l, run, z1, z2) in runs.items()]
    result = identify(records)
    assert result.success
    for name in ("k_c", "b_c", "mu", "b_a", "C_em"):
        truth = getattr(TRUTH, name)
        assert result.values[name] == pytest.approx(truth, rel=1e-3), name
        assert 0 < result.stderr[name] < 1e-3 * truth, name
        assert abs(result.values[name] - truth) < 4 * result.stderr[name], name
    assert all(9e-6 < rms < 1.2e-5 for rms in result.rms_residual_m.values())  # = the noise
    assert result.correlation.shape == (5, 5) and not result.warnings
    for name, offsets in result.offsets_m.items():
        assert offsets[0] == pytest.approx(2e-5, abs=3e-6), name


def test_noise_free_runs_give_the_truth_to_the_solver_tolerance():
    """Data that are the model itself: all five parameters from Table 1's starting values to
    1e-6 (measured: 1e-13); ETMD at two resistances separates b_a and C_em."""
    records = []
    for r_l in (5.0, 100.0):
        run = simulate(Model.ETMD, TRUTH.replace(R_l=r_l), duration=2.0)
        records.append(DecayRecord(Model.ETMD, Parameters(R_l=r_l), run.t, run.z1, run.z2))
    result = identify(records)
    assert result.success and not result.warnings
    for name in FITTABLE:
        assert result.values[name] == pytest.approx(getattr(TRUTH, name), rel=1e-6), name


REALISATIONS = 6


def test_the_standard_errors_match_the_scatter_over_noise_realisations():
    """(estimate - truth) / stderr over seeded noise draws has an RMS of 1 when the standard
    errors are right. Bounds: the 0.1 % and 99.9 % points of sqrt(chi2_n / n) with n the number
    of realisations (as if a realisation's four errors were one draw: the safe side for
    correlated parameters). Measured over 20 draws of this case: RMS 1.00."""
    fit = ("k_c", "b_c", "mu", "b_a")
    run = simulate(Model.TMD, TRUTH, duration=4.0)
    errors = []
    for seed in range(REALISATIONS):
        rng = np.random.default_rng(seed)
        z1, z2 = measured(run.z1, 2e-5, rng), measured(run.z2, -2e-5, rng)
        # started at the truth: the scatter about the optimum is the question, not convergence
        result = identify([DecayRecord(Model.TMD, TRUTH, run.t, z1, z2)], fit)
        assert result.success and not result.warnings
        errors += [(result.values[n] - getattr(TRUTH, n)) / result.stderr[n] for n in fit]
    rms = math.sqrt(np.mean(np.square(errors)))
    low, high = np.sqrt(chi2.ppf([0.001, 0.999], REALISATIONS) / REALISATIONS)
    assert low < rms < high, f"RMS of error / stderr = {rms:.2f}, expected {low:.2f} .. {high:.2f}"


def test_one_load_resistance_cannot_separate_b_a_and_c_em(runs):
    model, r_l, run, z1, z2 = runs["etmd_5"]
    short = slice(0, 50_001)
    records = [DecayRecord(model, Parameters(R_l=r_l), run.t[short], z1[short], z2[short])]
    result = identify(records, ("b_a", "C_em"))
    assert any("cannot be separated" in w for w in result.warnings)


def test_load_cells_give_k_c_and_f_pt_independently(runs):
    _, _, run, _, _ = runs["free"]
    rng = np.random.default_rng(3)
    tension = cables.corner_tensions(run.z1, run.v1, TRUTH.k_c, TRUTH.b_c, TRUTH.T_w,
                                     TRUTH.l_o, TRUTH.f_pt)[2] + rng.normal(0, 0.01, run.t.size)
    check = tension_check(run.t, run.z1, tension, TRUTH.l_o)
    assert check.k_c == pytest.approx(TRUTH.k_c, rel=0.01)
    assert check.f_pt == pytest.approx(TRUTH.f_pt, rel=0.001)


def test_fit_names_are_checked():
    with pytest.raises(ValueError, match="cannot fit 'm_e'"):
        identify([DecayRecord(Model.FREE, Parameters(), np.arange(3.0), np.zeros(3))], ["m_e"])


def test_identify_command_on_imported_recordings(runs, tmp_path):
    paths = []
    part = slice(0, 150_001)  # 300 s: the plumbing; the accuracy is checked above
    for name, (model, r_l, run, z1, z2) in runs.items():
        frame = {"time_s": run.t[part], "z1_m": z1[part]}
        if z2 is not None:
            frame["z2_m"] = z2[part]
        csv = tmp_path / f"{name}.csv"
        pd.DataFrame(frame).to_csv(csv, index=False)
        out = tmp_path / f"{name}.h5"
        done = subprocess.run([sys.executable, "-m", "app.cli", "import", str(csv), "--model",
                               model.value, "--set", f"R_l={r_l}", "--out", str(out)],
                              capture_output=True, text=True, check=False)
        assert done.returncode == 0, done.stderr
        paths.append(str(out))
    done = subprocess.run([sys.executable, "-m", "app.cli", "identify", *paths, "--json",
                           "--plot", str(tmp_path / "fit.png")],
                          capture_output=True, text=True, check=False, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    for name in ("k_c", "b_c", "mu", "b_a", "C_em"):
        assert summary["parameters"][name]["value"] == pytest.approx(getattr(TRUTH, name),
                                                                     rel=0.01)
    assert set(summary["rms_residual_m"]) == {"free", "tmd", "etmd_5", "etmd_100"}
    assert len(summary["runs"]) == 4 and (tmp_path / "fit.png").exists()
    bad = subprocess.run([sys.executable, "-m", "app.cli", "identify", paths[0], "--fit", "m_e"],
                         capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "fittable parameters are" in bad.stderr


# Which parameters act in which configuration (the equations of motion, eq. 25-26 and 31-32):
# the damper's frictions need a damper, the coupling C_em the ETMD's coil.
HIDDEN = {Model.FREE: {"mu", "b_a", "C_em"}, Model.TMD: {"C_em"}, Model.ETMD: set()}


@pytest.mark.parametrize("model", list(Model))
def test_a_parameter_no_run_can_show_is_refused(model):
    """Every parameter × every configuration in which it does not act: refused before fitting,
    naming it, instead of "converged, C_em = 2.65 ± 0"."""
    run = simulate(model, TRUTH, duration=5.0)
    record = DecayRecord(model, Parameters(), run.t, run.z1, run.z2)
    assert set(unidentifiable([record], FITTABLE)) == HIDDEN[model]
    for name in HIDDEN[model]:
        with pytest.raises(ValueError, match=f"cannot fit {name}: .*no .*run"):
            identify([record], ("k_c", name))
    other = {Model.FREE: Model.ETMD, Model.TMD: Model.ETMD, Model.ETMD: Model.FREE}[model]
    mixed = [record, DecayRecord(other, Parameters(), run.t, run.z1, run.z2)]
    assert set(unidentifiable(mixed, FITTABLE)) == HIDDEN[model] & HIDDEN[other]


def test_a_parameter_the_fit_is_insensitive_to_has_no_standard_error():
    """An ETMD with an open coil (R_l huge): C_em has no effect; it is flagged, never ± 0."""
    p = TRUTH.replace(R_l=1e15)
    run = simulate(Model.ETMD, p, duration=12.0)
    result = identify([DecayRecord(Model.ETMD, Parameters(R_l=1e15), run.t, run.z1, run.z2)],
                      ("k_c", "C_em"))
    assert math.isnan(result.stderr["C_em"]) and result.stderr["k_c"] > 0
    assert any("C_em is not identifiable" in w for w in result.warnings)


def test_identify_command_refuses_unidentifiable_parameters_and_names_every_bad_file():
    recordings = FIXTURES / "recordings"
    for files, fit in (([recordings / "free.h5"], "C_em"), ([recordings / "tmd.h5"], "C_em"),
                       ([recordings / "free.h5"], "k_c,b_a")):
        done = subprocess.run([sys.executable, "-m", "app.cli", "identify", *map(str, files),
                               "--fit", fit], capture_output=True, text=True, check=False)
        hidden = fit.split(",")[-1]
        assert done.returncode == 2 and f"--fit {hidden}: not identifiable" in done.stderr
        assert "± 0" not in done.stdout
    bad = ["truncated_100.h5", "flip_data.h5", "negative_k_a.h5", "killed.h5"]
    done = subprocess.run([sys.executable, "-m", "app.cli", "identify",
                           str(recordings / "tmd.h5"), *(str(recordings / b) for b in bad)],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "4 of 5 recordings" in done.stderr
    for name in bad:
        assert name in done.stderr


def test_the_default_fit_leaves_out_what_the_recordings_cannot_show_and_what_is_fixed():
    """No --fit: C_em is not fitted to a TMD run (named on stderr) nor mu when --fix sets it;
    an explicit --fit C_em stays refused (above)."""
    done = subprocess.run([sys.executable, "-m", "app.cli", "identify",
                           str(FIXTURES / "recordings" / "tmd.h5"), "--fix", "mu=0.1", "--json"],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert "note: not fitting C_em" in done.stderr
    assert set(json.loads(done.stdout)["parameters"]) == {"k_c", "b_c", "b_a"}


# -- the same, from a script ------------------------------------------------------------------


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """A free and a TMD decay of TRUTH (120 s, no noise) as recording files, as a bench
    that is not this program's would leave them."""
    folder = tmp_path_factory.mktemp("recordings")
    for model in (Model.FREE, Model.TMD):
        run = simulate(model, TRUTH, duration=120.0)
        frame = {"time_s": run.t, "z1_m": run.z1}
        if run.z2 is not None:
            frame["z2_m"] = run.z2
        source = folder / f"{model.value}.csv"
        pd.DataFrame(frame).to_csv(source, index=False)
        import_record(source, folder / f"{model.value}.h5", model, Parameters(),
                      load_channel_map())
    return folder


def test_a_script_identifies_from_recording_files(recordings, tmp_path):
    notes = []
    found = identify_recordings([recordings], FITTABLE, drop_unidentifiable=True,
                                note=notes.append, plot=tmp_path / "fit.png")
    assert found.fit == ("k_c", "b_c", "mu", "b_a") and set(found.not_fitted) == {"C_em"}
    assert len(notes) == 1 and notes[0].startswith("not fitting C_em (")
    assert [r.name for r in found.decays.records] == ["free", "tmd"]
    assert found.converged and found.per_run == [] and found.between_runs is None
    for name in found.fit:
        assert found.joint.values[name] == pytest.approx(getattr(TRUTH, name), rel=1e-3), name
    assert found.decays.load_cells == {} and found.decays.bench_truth == {}  # lasers only
    assert (tmp_path / "fit.png").read_bytes()[:4] == b"\x89PNG"


def test_a_parameter_one_run_alone_cannot_show_is_refused_before_fitting(recordings):
    with pytest.raises(UsageError, match=r"--fit mu: not identifiable from free alone"):
        identify_recordings([recordings], ("k_c", "mu"), per_run=True)
    with pytest.raises(UsageError, match=r"--fit C_em: not identifiable from these recordings"):
        identify_recordings([recordings], ("k_c", "C_em"))


def test_the_scatter_between_runs_is_the_sample_sd_and_its_standard_error():
    errors = {"k_c": 1.0, "mu": 0.01}
    fits = [(None, SimpleNamespace(values={"k_c": 1.0, "mu": 0.1}, stderr=errors)),
            (None, SimpleNamespace(values={"k_c": 3.0, "mu": 0.1}, stderr=errors))]
    spread = between_runs(fits, ("k_c", "mu"))
    assert spread["k_c"] == pytest.approx({"mean": 2.0, "sd": math.sqrt(2.0), "sem": 1.0,
                                           "n": 2, "chi2": 2.0, "consistent": True})
    assert spread["mu"] == pytest.approx({"mean": 0.1, "sd": 0.0, "sem": 0.0, "n": 2,
                                          "chi2": 0.0, "consistent": True})


@pytest.mark.parametrize(("fix", "run"), [("k_a=1e12", "tmd"), ("m_a=1e-9", "tmd"),
                                          ("k_c=1e15", "free")])
def test_a_fit_too_costly_to_compute_is_refused_before_fitting(fix, run, monkeypatch, capsys):
    """--fix k_a=1e12 ran until killed: now the cost check of one evaluation (the limit of one
    point of a study) refuses it in one line, naming the run, before any fitting."""
    def fitted(*args, **kwargs):
        raise AssertionError("the fit started before the refusal")

    monkeypatch.setattr("analysis.identification.least_squares", fitted)
    code = main(["identify", str(FIXTURES / "recordings" / f"{run}.h5"), "--fix", fix])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.strip().splitlines() if not line.startswith("note:")]
    assert len(lines) == 1 and "error" in lines[0], err
    assert f"{run}: one evaluation of the fit integrates" in lines[0]
    assert f"at most {MAX_POINT_STEPS:.0e}" in lines[0]


def test_a_script_gets_the_same_cost_check():
    rec = DecayRecord(Model.TMD, TRUTH.replace(k_a=1e12), np.arange(0.0, 20.0, 0.002),
                      np.zeros(10_000), np.zeros(10_000), "stiff")
    with pytest.raises(FitCostError, match="stiff: one evaluation"):
        identify([rec], ("k_c",))
    check_cost([dataclasses.replace(rec, parameters=TRUTH)])  # the bench's values pass


# -- issue 18: duplicates, --per-run over mixed configurations, runs that disagree --------------


def test_a_parameter_named_twice_is_refused_before_fitting(monkeypatch, capsys):
    """--fit k_c,k_c listed k_c twice, the first "not identifiable" (its column shadowed)."""
    def fitted(*args, **kwargs):
        raise AssertionError("the fit started before the refusal")

    monkeypatch.setattr("analysis.identification.least_squares", fitted)
    code = main(["identify", str(FIXTURES / "recordings" / "tmd.h5"), "--fit", "k_c,b_c,k_c"])
    err = capsys.readouterr().err
    assert code == 2 and err.strip().splitlines() == [
        "cdpr-bench identify: error: --fit k_c,b_c,k_c: k_c is named twice (name each "
        "parameter once)"]
    rec = DecayRecord(Model.FREE, Parameters(), np.arange(3.0), np.zeros(3))
    with pytest.raises(ValueError, match="cannot fit k_c twice"):
        identify([rec], ("k_c", "k_c"))


def _fake_identify(per_run_values):
    """An ``identify`` that fits nothing: it records what each call fits and returns, for one
    run alone, ``per_run_values[run]`` (for the joint fit, Table 1), standard errors 1."""
    calls = []

    def fake(records, fit, **budget):
        calls.append(([r.name for r in records], tuple(fit)))
        values = (per_run_values[records[0].name] if len(records) == 1
                  else {n: getattr(Parameters(), n) for n in fit})
        values = {n: values[n] for n in fit}
        return SimpleNamespace(values=values, stderr={n: 1.0 for n in fit}, names=tuple(fit),
                               correlation=np.eye(len(fit)), warnings=(), success=True,
                               message="fake", rms_residual_m={r.name: 1e-6 for r in records})
    return fake, calls


def test_per_run_over_free_tmd_and_etmd_fits_each_run_its_own_parameters(monkeypatch, capsys):
    """Refused before ("--fit C_em: not identifiable from free alone") though C_em was not
    asked and an ETMD run is there: the default fit now gives each run alone the parameters
    its configuration shows (eq. 25-26, 31-32: HIDDEN), the joint fit all five."""
    values = {name: {"k_c": 25_000.0 + i, "b_c": 90.0, "mu": 0.1, "b_a": 0.4, "C_em": 2.65}
              for i, name in enumerate(("free", "tmd", "etmd"))}
    fake, calls = _fake_identify(values)
    monkeypatch.setattr("app.identification_run.identify", fake)
    paths = [str(FIXTURES / "recordings" / f"{m}.h5") for m in ("free", "tmd", "etmd")]
    assert main(["identify", *paths, "--per-run", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert calls[0] == (["free", "tmd", "etmd"], FITTABLE)
    for (runs, fit), model in zip(calls[1:], (Model.FREE, Model.TMD, Model.ETMD), strict=True):
        assert runs == [model.value]
        assert set(fit) == set(FITTABLE) - HIDDEN[model]
    assert [set(r["parameters"]) for r in summary["per_run"]] == [
        set(FITTABLE) - HIDDEN[m] for m in Model]
    spread = summary["between_runs"]
    assert set(spread) == {"k_c", "b_c", "mu", "b_a"}  # C_em: one run alone has it
    assert (spread["k_c"]["n"], spread["mu"]["n"]) == (3, 2)
    assert spread["k_c"]["consistent"] and not summary["warnings"]  # 1 apart, stderr 1


def test_a_joint_fit_of_several_runs_says_its_errors_assume_they_agree(monkeypatch, capsys):
    """Bench variability: k_c 25659.6 +- 8.2 jointly while the runs scatter by 760 N/m; without
    --per-run nothing tested it, and nothing said so."""
    values = {name: {n: 1.0 for n in FITTABLE} for name in ("free", "tmd")}
    fake, _ = _fake_identify(values)
    monkeypatch.setattr("app.identification_run.identify", fake)
    paths = [str(FIXTURES / "recordings" / f"{m}.h5") for m in ("free", "tmd")]
    assert main(["identify", *paths, "--fit", "k_c,b_c"]) == 0
    assert "assume the 2 runs share the fitted values; --per-run" in capsys.readouterr().err
    assert main(["identify", *paths, "--fit", "k_c,b_c", "--per-run"]) == 0
    assert "assume the" not in capsys.readouterr().err  # tested instead
    assert main(["identify", paths[1], "--fit", "k_c,b_c"]) == 0
    assert "assume the" not in capsys.readouterr().err  # one run: nothing to assume


def test_runs_that_disagree_beyond_their_errors_are_warned_about(tmp_path, capsys,
                                                                 monkeypatch):
    """Bench variability (f_pt and mu drawn per repetition, f_pt not taken from the load
    cells): two 15 s free decays alone give k_c hundreds of N/m apart with standard errors of
    a few N/m; the joint fit's ± alone looked like a precise k_c. The warning names the
    between-run SD, in the text and in --json."""
    protocol = tmp_path / "free_short.toml"
    protocol.write_text((ROOT / "protocols" / "free.toml").read_text()
                        .replace("repetitions = 3", "repetitions = 2")
                        .replace("max_duration_s = 1200", "max_duration_s = 15")
                        .replace("settle_margin_s = 30", "settle_margin_s = 10"))
    out = tmp_path / "runs"
    main(["run", str(protocol), "--simulated-hardware", "--speed", "max",
          "--bench-variability", "default", "--out", str(out)])  # exit 1: none settles in 15 s
    capsys.readouterr()
    found = identify_recordings(sorted(out.glob("*.h5")), ("k_c", "b_c"), per_run=True)
    values = [one.values["k_c"] for _, one in found.per_run]
    errors = [one.stderr["k_c"] for _, one in found.per_run]
    assert len(values) == 2 and np.ptp(values) > 20 * max(errors)  # the premise: they disagree
    spread = found.between_runs["k_c"]
    assert spread["sd"] == pytest.approx(np.std(values, ddof=1))
    assert not spread["consistent"] and spread["chi2"] > chi2.isf(1e-3, 1)
    warning = [w for w in found.warnings if "disagree on k_c" in w]
    assert len(warning) == 1 and f"between-run SD {spread['sd']:.3g}" in warning[0]
    b_c_warned = any("disagree on b_c" in w for w in found.warnings)
    assert b_c_warned is not found.between_runs["b_c"]["consistent"]
    monkeypatch.setattr("app.identification_run.identify_recordings", lambda *a, **k: found)
    assert main(["identify", str(out), "--fit", "k_c,b_c", "--per-run"]) == 0
    assert f"  warning: {warning[0]}\n" in capsys.readouterr().out
    assert main(["identify", str(out), "--fit", "k_c,b_c", "--per-run", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert warning[0] in summary["warnings"]
    assert summary["between_runs"]["k_c"]["consistent"] is False


def test_the_consistency_of_separate_fits_is_chi_squared_against_their_errors():
    """Two fits 3 apart: with standard errors of 1 each, chi-squared (3/2)^2 * 2 = 4.5 for one
    degree of freedom (p = 0.034): consistent at 1e-3; with 0.1 each, 450: not."""
    def fits(error):
        return [(None, SimpleNamespace(values={"k_c": v}, stderr={"k_c": error}))
                for v in (1.0, 4.0)]
    wide, narrow = between_runs(fits(1.0), ("k_c",)), between_runs(fits(0.1), ("k_c",))
    assert wide["k_c"]["chi2"] == pytest.approx(4.5) and wide["k_c"]["consistent"]
    assert narrow["k_c"]["chi2"] == pytest.approx(450.0) and not narrow["k_c"]["consistent"]


def test_a_nearly_singular_fit_gives_no_numpy_warning():
    """identify printed "RuntimeWarning: invalid value encountered in sqrt": pinv of a nearly
    singular J^T J returned a negative variance (here: z2 of a TMD record on half its clock,
    as a TDMS file with two increments was imported). The covariance is now positive
    semi-definite by construction; an undefined error is NaN, never a warning. Fitting all
    four to this record drives b_c and mu to their bound 0 (the clamp at 0 that made J^T J
    singular is now a bound): a FitFailedError, without a warning either."""
    run = simulate(Model.TMD, Parameters(), z1_0=0.03, duration=1.5)
    rec = DecayRecord(Model.TMD, Parameters(), np.arange(run.t.size) * 0.004, run.z1, run.z2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        result = identify([rec], ("k_c", "mu"))
        with pytest.raises(FitFailedError, match="drove b_c and mu to the bound"):
            identify([rec], ("k_c", "b_c", "mu", "b_a"))
    assert all(math.isnan(e) or e > 0 for e in result.stderr.values())
