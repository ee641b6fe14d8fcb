"""A sweep started from ``--parameters`` keeps the estimate in its file: interrupted (a real
SIGINT) and resumed, it is the uninterrupted sweep, its uncertainty interval included; the same
``--parameters`` may be given again with ``--resume``, another is refused in one line."""

import json
import signal
from pathlib import Path

import numpy as np
import pytest

from analysis import Model, Parameters
from analysis.grid import GridAxis
from analysis.sweep import SweepResult, SweepSpec
from analysis.uncertainty import identified_from_summary, settling_uncertainty
from app.cli.commands.sweep import RESULT_FORMATS
from app.cli.main import main
from app.outputs import claim_new_file
from app.sweep_file import ParametersGiven, read_sweep, write_sweep
from tests.test_sweep_exits import GRID, finish, last_lines, points_at_least, read_until, sweep

ESTIMATE = {"parameters": {"b_c": {"value": 80.0, "stderr": 0.8},
                           "mu": {"value": 0.09, "stderr": 0.001}},
            "correlation": {"names": ["mu", "b_c"], "matrix": [[1.0, -0.5], [-0.5, 1.0]]}}
STUDY = [*GRID, "--set", "mu=0.1", "--samples", "10"]
"""mu is set: only b_c stays uncertain (the resumed interval must not draw mu)."""
SAME = ("model", "axes", "settling_time_s", "status", "stick_slip_switches", "best",
        "uncertainty", "parameters", "parameters_file", "band", "z1_0_m", "duration_s")


@pytest.fixture
def estimate(tmp_path):
    path = tmp_path / "ident.json"
    path.write_text(json.dumps(ESTIMATE))
    return path


def run_json(capsys, argv: list[str]) -> dict:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


def test_an_interrupted_sweep_from_parameters_resumes_with_its_interval(tmp_path, estimate,
                                                                       capsys):
    out = tmp_path / "cut.csv"
    proc = sweep(*STUDY, "--parameters", str(estimate), "--workers", "2", "--points-per-task",
                 "1", "--progress", "--out", str(out))
    read_until(proc, points_at_least(5))
    proc.send_signal(signal.SIGINT)
    err = finish(proc)
    assert proc.returncode == 130 and "interrupted after" in last_lines(err)[-1], err
    partial, given = read_sweep(out)
    assert not partial.complete and given.file == str(estimate) and given.uncertain == ("b_c",)

    other = tmp_path / "other.json"
    other.write_text(json.dumps({**ESTIMATE, "parameters": {
        **ESTIMATE["parameters"], "b_c": {"value": 80.0, "stderr": 0.9}}}))
    before = out.read_bytes()
    assert main(["sweep", "--resume", str(out), "--parameters", str(other)]) == 2
    refusal = capsys.readouterr().err.strip().splitlines()
    assert len(refusal) == 1 and f"--parameters {other}: not the estimate" in refusal[0]
    assert main(["sweep", "--resume", str(out), "--samples", "20"]) == 2
    assert "no --samples 20" in capsys.readouterr().err
    assert out.read_bytes() == before

    resumed = run_json(capsys, ["sweep", "--resume", str(out), "--parameters", str(estimate),
                                "--workers", "1", "--json"])
    whole = run_json(capsys, ["sweep", *STUDY, "--parameters", str(estimate), "--workers", "1",
                              "--json"])
    assert resumed["uncertainty"] is not None and resumed["counts"]["pending"] == 0
    assert {k: resumed[k] for k in SAME} == {k: whole[k] for k in SAME}
    best = Parameters(b_c=80.0, mu=0.1, **resumed["best"]["parameters"])  # b_c alone drawn
    alone = settling_uncertainty(Model.TMD, best, identified_from_summary(ESTIMATE).without(
        ["mu", "k_a", "m_a"]), samples=10, z1_0=0.03, band=0.3, duration=60.0)
    assert resumed["uncertainty"]["low_s"] == alone.low_s
    assert resumed["uncertainty"]["high_s"] == alone.high_s


def test_the_estimate_survives_both_formats_and_a_resume_without_it_is_refused(tmp_path,
                                                                               capsys):
    spec = SweepSpec(Model.TMD, Parameters(b_c=80.0), (GridAxis("k_a", 4.0, 30.0, 3),))
    given = ParametersGiven("ident.json", identified_from_summary(ESTIMATE), ("b_c",), 10)
    for name in ("p.h5", "p.csv"):
        path = write_sweep(claim_new_file(tmp_path / name, "--out", RESULT_FORMATS),
                           SweepResult.empty(spec), given)
        _, back = read_sweep(path)
        assert back.file == "ident.json" and back.uncertain == ("b_c",) and back.samples == 10
        assert back.same_estimate(given.estimate)
        np.testing.assert_array_equal(back.identified.covariance, [[0.8**2]])
    bare = write_sweep(claim_new_file(tmp_path / "bare.h5", "--out", RESULT_FORMATS),
                       SweepResult.empty(spec))
    (tmp_path / "ident.json").write_text(json.dumps(ESTIMATE))
    assert main(["sweep", "--resume", str(bare), "--parameters",
                 str(tmp_path / "ident.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "keeps no --parameters estimate" in err


def test_a_resume_refuses_any_flag_other_than_its_files_value(tmp_path, capsys):
    """The release, band and duration given with ``--resume`` are the file's or refused in one
    line naming the flag and both values, the default value given too (it used to be taken as
    'not given' and the file's value used silently)."""
    path = tmp_path / "half.h5"
    spec = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 30.0, 3),), z1_0=0.025,
                     band=0.3, duration=60)
    write_sweep(claim_new_file(path, "--out", RESULT_FORMATS), SweepResult.empty(spec))
    before = path.read_bytes()
    for flag, value, kept in (("--band", "0.2", "0.3"), ("--band", "0.05", "0.3"),
                              ("--z0", "0.03", "0.025"), ("--duration", "600", "60")):
        assert main(["sweep", "--resume", str(path), flag, value]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{flag} {value}: this sweep was computed with {flag} {kept} " \
            in err[0], err
    assert main(["sweep", "--resume", str(path), "--log", "k_a"]) == 2
    assert "give none of them" in capsys.readouterr().err
    assert path.read_bytes() == before
    assert main(["sweep", "--resume", str(path), "--band", "0.3", "--z0", "0.025",
                 "--duration", "60"]) == 0
    assert read_sweep(path)[0].complete


def test_a_file_another_process_completes_is_refused_at_once(tmp_path, capsys):
    """Seen: two `--resume` of one file both computed every pending point; the second then
    threw all of its work away ('replaced by another process')."""
    import shutil

    from app.cli.main import main
    from daq import bench_lease
    from daq.file_lock import hold_if_free

    partial = tmp_path / "p.h5"
    shutil.copy(Path(__file__).resolve().parent.parent / "fixtures" / "sweep_files" /
                "partial.h5", partial)
    before = partial.read_bytes()
    st = partial.stat()
    other = hold_if_free(bench_lease.lease_dir() / f"completing-{st.st_dev}-{st.st_ino}.lock")
    assert other is not None
    try:
        assert main(["sweep", "--resume", str(partial), "--workers", "1"]) == 2
        err = capsys.readouterr().err
        assert "another process is completing this file now" in err and err.count("\n") == 1
        assert partial.read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["p.h5"]  # nothing beside it
    finally:
        other.close()
    assert main(["sweep", "--resume", str(partial), "--workers", "1"]) == 0  # free again
