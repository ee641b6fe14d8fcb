"""`cdpr-bench run` from the outside: exit codes, report, signals."""

import hashlib
import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

from daq.adjustment import Adjustment
from daq.reader import open_recording, validate_recording
from tests.test_recording import wait_for_samples

ROOT = Path(__file__).parent.parent
CLI = [sys.executable, "-m", "app.cli", "run"]


def run(*argv, timeout=180):
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=timeout,
                          check=False, cwd=ROOT)


def test_tmd_protocol_headless(tmp_path):
    out = tmp_path / "out"
    done = run("protocols/tmd.toml", "--simulated-hardware", "--speed", "max", "--json",
               "--out", str(out))
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    tmd = summary["protocols"][0]
    assert summary["status"] == "complete" and tmd["verdict"] == "pass"
    assert [r["verdict"] for r in tmd["repetitions"]] == ["pass"] * 3
    for rep in tmd["repetitions"]:
        assert validate_recording(rep["path"]).ok
        assert abs(rep["settling_time_s"] - rep["simulated_settling_time_s"]) < 3.0
    assert Path(summary["report"]).exists() and (out / "tmd.png").exists()


def test_a_failed_criterion_exits_1(tmp_path):
    text = (ROOT / "protocols/free.toml").read_text().replace(
        "simulated_tolerance = 0.10", "max_settling_time_s = 100")
    strict = tmp_path / "strict.toml"
    strict.write_text(text.replace("repetitions = 3", "repetitions = 1"))
    done = run(str(strict), "--simulated-hardware", "--out", str(tmp_path / "o"))
    assert done.returncode == 1
    assert "free 1/1: fail" in done.stdout


def test_bad_protocol_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "protocols/tmd.toml").read_text().replace("k_a = 12.0", "k_a = 'x'"))
    done = run(str(bad), "--simulated-hardware", "--out", str(tmp_path / "o"))
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "'parameters.k_a': expected a number" in done.stderr
    assert str(bad) in done.stderr and not (tmp_path / "o").exists()


def test_refusals(tmp_path):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "old.h5").write_bytes(b"x")
    done = run("protocols/tmd.toml", "--simulated-hardware", "--out", str(busy))
    assert done.returncode == 2 and "exists and is not empty" in done.stderr
    done = run("protocols/tmd.toml", "--simulated-hardware", "--set", "mu=0.3",
               "--out", str(tmp_path / "o"))
    assert done.returncode == 2 and "'mu' is not adjustable" in done.stderr
    done = run("protocols/nope.toml", "--simulated-hardware", "--out", str(tmp_path / "o2"))
    assert done.returncode == 2 and "no such file" in done.stderr
    done = run("protocols/tmd.toml", "--simulated-hardware", "--note", "x" * 1001,
               "--out", str(tmp_path / "o3"))
    assert done.returncode == 2 and "note: at most 1000" in done.stderr
    assert not (tmp_path / "o3").exists()


def test_operator_and_note_headless(tmp_path):
    free = tmp_path / "free1.toml"
    free.write_text((ROOT / "protocols/free.toml").read_text().replace(
        "repetitions = 3", "repetitions = 1"))
    done = run(str(free), "--simulated-hardware", "--operator", "B. Tester", "--note",
               "new cable 2", "--json", "--out", str(tmp_path / "o"))
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert (summary["operator"], summary["note"]) == ("B. Tester", "new cable 2")
    assert "B. Tester" in Path(summary["report"]).read_text()


def test_sigterm_during_the_second_repetition(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([*CLI, "protocols/tmd.toml", "--simulated-hardware", "--speed", "150",
                             "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    wait_for_samples(out / "tmd_rep2.h5", 1, timeout=60)  # the second repetition records
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert validate_recording(out / "tmd_rep1.h5").ok
    assert validate_recording(out / "tmd_rep2.h5").verdict.startswith("aborted")
    assert not (out / "tmd_rep3.h5").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "aborted"
    assert [r["status"] for r in summary["protocols"][0]["repetitions"]] == ["complete", "aborted"]
    report = (out / "report.md").read_text()
    assert "ABORTED" in report
    assert "| Test 2 |" in report and "Test 3" not in report  # only repetitions that ran
    assert "1 of 3 repetitions not run" in report
    assert summary["protocols"][0]["repetitions_not_run"] == 1
    assert "stopped (SIGTERM)" in stderr


PROTOCOL_VALUE = re.compile(r"k_a\W{1,6}12(?:\.0+)?(?![\d.])|(?<![\d.])12(?:\.0+)? ?N/m")
"""k_a's protocol value stated as a value: ``k_a = 12``, ``"k_a": 12.0``, ``12 N/m``."""
MARKED = "k_a = 20 N/m (protocol: 12 N/m)"


def recorded_strings(path: Path) -> list[str]:
    """Every string of a recording (datasets and attributes) but the protocol file's text,
    which /entry/protocol keeps as the file says, with its sha256."""
    strings = []

    def text(value) -> None:
        if isinstance(value, bytes | np.bytes_):
            strings.append(bytes(value).decode())
        elif isinstance(value, str):
            strings.append(value)
        elif isinstance(value, np.ndarray) and value.dtype.kind in "OSU":
            strings.extend(str(v) for v in value.ravel())

    def visit(name, item) -> None:
        for value in item.attrs.values():
            text(value)
        if isinstance(item, h5py.Dataset) and name != "entry/protocol" and (
                item.dtype.kind in "OS"):
            text(item[()])

    with h5py.File(path, "r") as f:
        visit("", f)
        f.visititems(visit)
    return strings


def test_a_change_is_named_everywhere_and_the_protocol_value_only_marked(tmp_path):
    """run --set k_a=20: report.md, summary.json and every recording name k_a = 20, and the
    protocol's 12 appears only marked as the protocol's."""
    out = tmp_path / "out"
    done = run("protocols/tmd.toml", "--simulated-hardware", "--speed", "max", "--set",
               "k_a=20", "--out", str(out))
    assert done.returncode == 0, done.stderr
    report = (out / "report.md").read_text()
    summary_text = (out / "summary.json").read_text()
    tmd = json.loads(summary_text)["protocols"][0]
    heading = f"TMD, Table 1 (m_a = 0.067 kg, {MARKED})"
    assert f"## tmd: {heading}" in report
    sha256 = hashlib.sha256((ROOT / "protocols/tmd.toml").read_bytes()).hexdigest()
    assert f"sha256 `{sha256}`" in report and tmd["sha256"] == sha256
    assert ("- adjusted for this run (the parameters used differ from the protocol file's): "
            f"{MARKED}\n") in report
    assert tmd["title"] == heading and tmd["parameters"]["k_a"] == 20.0
    assert tmd["adjustments"] == [{"name": "k_a", "protocol_value": 12.0, "value": 20.0,
                                   "unit": "N/m"}]
    texts = {"report.md": report, "summary.json": summary_text}
    for k, rep in enumerate(tmd["repetitions"], 1):
        with open_recording(rep["path"]) as rec:
            assert rec.title == f"{heading}, repetition {k}/3"
            assert rec.parameters.k_a == 20.0
            assert rec.adjustments == (Adjustment("k_a", 12.0, 20.0, "N/m"),)
        texts[rep["path"]] = "\n".join(recorded_strings(Path(rep["path"])))
    assert len(texts) == 5
    for where, text in texts.items():
        assert MARKED in text, where
        stated = PROTOCOL_VALUE.search(text.replace(MARKED, ""))
        assert stated is None, f"{where}: {stated.group()!r} unmarked"


def test_a_headless_run_records_its_checklist_with_what_it_can_check(tmp_path):
    """No idle monitor: pretension, lasers zeroed and at rest are not checked, the calibration
    is (the simulated bench needs none); nothing not ok, so not started anyway."""
    free = tmp_path / "free1.toml"
    free.write_text((ROOT / "protocols/free.toml").read_text().replace(
        "repetitions = 3", "repetitions = 1"))
    done = run(str(free), "--simulated-hardware", "--json", "--out", str(tmp_path / "o"))
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    not_checked = {"name": "", "state": "not checked",
                   "value": "no idle monitor in a headless run (each repetition still waits "
                            "for rest before its zero)"}
    assert summary["checklist"] == {
        "items": [{**not_checked, "name": "pretension"}, {**not_checked, "name": "lasers zeroed"},
                  {"name": "calibration", "state": "ok", "value": "simulated bench: not needed"},
                  {**not_checked, "name": "at rest"}],
        "all_ok": True, "started_anyway": False}
    (rep,) = summary["protocols"][0]["repetitions"]
    with open_recording(rep["path"]) as rec:
        checklist = rec.checklist
        assert rec.settings["pretension_tolerance"] == 0.025
    assert checklist.as_json() == summary["checklist"]
    report = Path(summary["report"]).read_text()
    assert ("Pre-run checklist at Start: pretension: not checked (no idle monitor in a headless "
            "run (each repetition still waits for rest before its zero)); lasers zeroed: not "
            "checked") in report
    assert "started anyway" not in report


def test_a_stale_calibration_headless_is_recorded_as_started_anyway():
    from app.run_setup import BenchChoice, headless_checklist
    from daq.checklist import ItemState

    stale = headless_checklist(BenchChoice(backend="ni"), "calibration older than 365 days: "
                               "z1 400 days old (cdpr-bench calibrate)")
    assert [i.state for i in stale.items] == [ItemState.NOT_CHECKED, ItemState.NOT_CHECKED,
                                              ItemState.NOT_OK, ItemState.NOT_CHECKED]
    assert stale.started_anyway and not stale.ok
    current = headless_checklist(BenchChoice(backend="ni"), "")
    assert current.items[2].state is ItemState.OK and not current.started_anyway
