"""Identification: recover known, non-default parameters from noisy, offset, quantised decays."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi2

from analysis import Model, Parameters, cables, identify, simulate, tension_check
from analysis.grid import MAX_POINT_STEPS
from analysis.identification import DecayRecord, FitCostError, check_cost, unidentifiable
from analysis.parameters import FITTABLE
from app.cli.main import main
from app.errors import UsageError
from app.identification_run import between_runs, identify_recordings
from app.import_record import import_record
from daq.channels import load_channel_map

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"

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
    fits = [(None, SimpleNamespace(values={"k_c": 1.0, "mu": 0.1})),
            (None, SimpleNamespace(values={"k_c": 3.0, "mu": 0.1}))]
    spread = between_runs(fits, ("k_c", "mu"))
    assert spread["k_c"] == pytest.approx({"mean": 2.0, "sd": math.sqrt(2.0), "sem": 1.0})
    assert spread["mu"] == pytest.approx({"mean": 0.1, "sd": 0.0, "sem": 0.0})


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
