"""The operator's window driven by clicks and keys (pytest-qt, offscreen).

A whole simulated TMD protocol, abort, closing during a run, refused entries, a bad protocol file,
a lost device, and the review of a recording left by a killed run.
"""
# ruff: noqa: E402 (the imports follow need(): without those packages the file is skipped)

import datetime as dt
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tests.needs import need_qt

need_qt()

from PySide6 import QtCore, QtWidgets

from analysis import Model
from app.cli.main import main as cli_main
from app.gui.presenter import RunState
from app.run_setup import BenchChoice
from daq import calibration
from daq.channels import load_channel_map
from daq.reader import open_recording, validate_recording
from daq.simulated import Fault, FaultKind, SimulatedBench
from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer
from tests.gui_helpers import LEFT, ROOT, click, connect, messages, open_window

ENTER = QtCore.Qt.Key.Key_Return
FAST = BenchChoice(speed=math.inf)


@pytest.fixture
def make_window(qtbot, tmp_path):
    def make(choice=FAST, **kw):
        return open_window(qtbot, tmp_path, choice, **kw)

    return make


def type_into(qtbot, edit, text):
    qtbot.keyClick(edit, QtCore.Qt.Key.Key_A, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.keyClicks(edit, text)
    qtbot.keyClick(edit, ENTER)


def test_a_whole_tmd_protocol_from_the_window(qtbot, make_window, tmp_path):
    window = make_window()
    qtbot.keyClicks(window.protocol_panel.combo, "free")
    assert window.protocol_panel.protocol.name == "free"
    qtbot.wait(QtWidgets.QApplication.keyboardInputInterval() + 50)  # a new keyboard search
    qtbot.keyClicks(window.protocol_panel.combo, "tmd")
    assert window.protocol_panel.protocol.name == "tmd"
    type_into(qtbot, window.protocol_panel.adjust_edits["k_a"], "10")
    assert window.protocol_panel.protocol.parameters.k_a == 10.0
    qtbot.keyClicks(window.operator_panel.operator_edit, "A. Operator")
    qtbot.keyClicks(window.operator_panel.note_edit, "k_a lowered to 10")
    window.run_controls.manual_release.setFocus()
    qtbot.keyClick(window.run_controls.manual_release, QtCore.Qt.Key.Key_Space)
    assert window.run_controls.manual_release.isChecked()
    assert not window.run_controls.start_button.isEnabled()  # not connected yet
    connect(qtbot, window)
    assert window.presenter.state is RunState.CONNECTED
    assert window.setup_tab.live_values.value_text("tension_1") != "—"
    click(qtbot, window.bench.zero_button)
    assert "lasers zeroed" in messages(window)
    # the simulated laser reads +0.030 mm at rest before the zero (its zero offset)
    qtbot.waitUntil(lambda: abs(float(window.setup_tab.live_values.value_text("z1"))) < 0.01)
    click(qtbot, window.run_controls.start_button)
    assert window.presenter.state is RunState.ARMED
    assert not window.run_controls.start_button.isEnabled()
    for k in (1, 2, 3):
        qtbot.waitUntil(window.run_controls.release_button.isEnabled, timeout=20000)
        assert f"Repetition {k}/3" in window.run_tab.guidance.text()
        click(qtbot, window.run_controls.release_button)
        qtbot.waitUntil(lambda k=k: len(window.results_tab.results) == k, timeout=60000)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.DONE, timeout=30000)
    assert window.run_controls.start_button.isEnabled()
    assert window.results_tab.open_report_button.isEnabled()

    out = window.results_tab.report_path.parent
    recordings = sorted(out.glob("*.h5"))
    assert [p.name for p in recordings] == [f"tmd_rep{k}.h5" for k in (1, 2, 3)]
    assert cli_main(["validate", *map(str, recordings)]) == 0
    for path in recordings:
        with open_recording(path) as rec:
            assert rec.parameters.k_a == 10.0
            assert (rec.operator, rec.note) == ("A. Operator", "k_a lowered to 10")
    summary = json.loads((out / "summary.json").read_text())
    # the form cdpr-bench run writes (app.report.summary_dict)
    assert set(summary) >= {"status", "all_passed", "software_version", "started", "finished",
                            "report", "protocols", "operator", "note"}
    assert summary["status"] == "complete" and summary["operator"] == "A. Operator"
    (proto,) = summary["protocols"]
    assert proto["parameters"]["k_a"] == 10.0 and len(proto["repetitions"]) == 3
    for rep in proto["repetitions"]:
        # the simulated bench is the model: measured and simulated settling agree closely
        assert abs(rep["settling_time_s"] - rep["simulated_settling_time_s"]) < 3.0
    report = (out / "report.md").read_text()
    assert "| Simulated |" in report and "| Test 3 |" in report and "A. Operator" in report
    results = window.results_tab
    assert results.table2.rowCount() == 6 and results.rep_table.rowCount() == 3
    table = results.rep_table  # the recording's name is in view beside a long "why"
    assert table.visualItemRect(table.item(0, 6)).right() <= table.viewport().width()
    assert results.table2.item(1, 0).text() == f"{proto['repetitions'][0]['settling_time_s']:.2f}"


def test_abort_mid_recording_keeps_the_file_and_the_window_ready(qtbot, make_window):
    window = make_window(BenchChoice(speed=20.0))
    connect(qtbot, window)
    click(qtbot, window.run_controls.start_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.RECORDING, timeout=20000)
    assert "in use by the run" in window.bench.devices_label.text()  # not a stale "connecting…"
    qtbot.waitUntil(lambda: "to go" in window.run_tab.labels["expected"].text(), timeout=5000)
    click(qtbot, window.run_controls.abort_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.ABORTED, timeout=20000)
    assert "to go" not in window.run_tab.labels["expected"].text()  # nothing left to wait for
    assert "run aborted: stopped by the operator" in messages(window)
    (path,) = window.results_tab.report_path.parent.glob("*.h5")
    verdict = validate_recording(path)
    assert not verdict.ok and verdict.verdict.startswith("aborted")
    assert "ABORTED" in window.results_tab.report_path.read_text()
    assert window.run_controls.start_button.isEnabled()
    assert not window.run_controls.abort_button.isEnabled()
    qtbot.waitUntil(lambda: window.bench.monitor is not None and window.bench.monitor.running)


def test_closing_during_a_run_asks_then_aborts(qtbot, make_window, monkeypatch):
    window = make_window(BenchChoice(speed=20.0))
    connect(qtbot, window)
    click(qtbot, window.run_controls.start_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.RECORDING, timeout=20000)
    out = Path(window.worker.runner.out_dir)
    asked = []
    no, yes = QtWidgets.QMessageBox.StandardButton.No, QtWidgets.QMessageBox.StandardButton.Yes
    monkeypatch.setattr(QtWidgets.QMessageBox, "question",
                        lambda *a, **k: asked.append(a) or no)
    window.close()
    assert asked and window.isVisible() and window.worker is not None  # "no": still running
    monkeypatch.setattr(QtWidgets.QMessageBox, "question", lambda *a, **k: yes)
    window.close()
    assert not window.isVisible() and window.worker is None
    assert validate_recording(out / "tmd_rep1.h5").verdict.startswith("aborted")
    assert (out / "report.md").exists()


def test_a_bad_adjustable_value_is_refused_with_the_reason(qtbot, make_window):
    window = make_window()
    panel = window.protocol_panel
    edit = panel.adjust_edits["k_a"]
    type_into(qtbot, edit, "1000")
    assert "outside the protocol's limits [4, 40]" in panel.adjust_error.text()
    assert edit.text() == "12" and panel.protocol.parameters.k_a == 12.0
    type_into(qtbot, edit, "stiff")
    assert "refused" in panel.adjust_error.text() and panel.protocol.parameters.k_a == 12.0
    type_into(qtbot, edit, "20")
    assert panel.adjust_error.text() == "" and panel.protocol.parameters.k_a == 20.0


def test_a_refused_protocol_at_start_up_leaves_the_default_usable(qtbot, make_window, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('title = "x"\n')
    window = make_window(protocol=bad)
    panel = window.protocol_panel
    assert "refused" in panel.adjust_error.text() and "bad.toml" in panel.adjust_error.text()
    # the protocol shown in the list is the one described and run, and the bench can be reached
    assert panel.combo.currentText() == "tmd" and panel.protocol.name == "tmd"
    assert "TMD" in panel.info.text()
    connect(qtbot, window)
    assert window.run_controls.start_button.isEnabled()
    window.shutdown()


def test_a_bad_protocol_file_is_refused_in_the_window(qtbot, make_window, tmp_path,
                                                      monkeypatch):
    window = make_window()
    bad = tmp_path / "bad.toml"
    bad.write_text('[protocol]\nname = "bad"\nmodel = "tmd"\n[release]\ndisplacement_m = 3\n')
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileName",
                        lambda *a, **k: (str(bad), ""))
    click(qtbot, window.protocol_panel.open_button)
    assert "refused" in window.protocol_panel.info.text() and "displacement_m" in messages(window)
    assert window.protocol_panel.protocol.name == "tmd"  # the previous choice stays
    assert "displacement_m" in (tmp_path / "gui.log").read_text()
    garbage = tmp_path / "garbage.toml"
    garbage.write_bytes(b"\x00\xff not toml [[[")
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileName",
                        lambda *a, **k: (str(garbage), ""))
    click(qtbot, window.protocol_panel.open_button)
    assert "garbage.toml" in window.protocol_panel.info.text() and window.isVisible()


def test_a_lost_device_fails_the_run_with_a_message_and_the_window_goes_on(qtbot, make_window):
    # lost 2 s into the decay (the operator lets go at 6 s: 3 s at rest, 1 s ramp, 2 s hold)
    choice = BenchChoice(speed=20.0, faults=(Fault(FaultKind.DEVICE_LOST, 8.0),))
    window = make_window(choice)
    connect(qtbot, window)
    click(qtbot, window.run_controls.start_button)
    # the window asks whether to repeat the test or stop (tests/test_gui_gate.py): stop
    qtbot.waitUntil(window.run_tab.question.isVisible, timeout=30000)
    click(qtbot, window.run_tab.question.stop_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.FAILED, timeout=30000)
    assert "cannot be accessed" in messages(window)
    assert window.results_tab.rep_table.item(0, 4).text() == "error"
    table = window.results_tab.rep_table
    table.clearSelection()
    qtbot.mouseClick(table.viewport(), LEFT, pos=table.visualItemRect(table.item(0, 1)).center())
    assert table.selectedItems()[0].row() == 0
    title = window.results_tab.plot.title.text()
    assert "settling none (simulated none)" in title and "— s" not in title
    assert "cannot be accessed" in (Path(window.options.log_path)).read_text()
    recordings = sorted(window.results_tab.report_path.parent.glob("*.h5"))
    # a device error stops the run: repetitions 2 and 3 are not run (issue #17; before, the
    # runner went on and wrote three failed recordings)
    assert len(recordings) == 1
    assert all(validate_recording(p).verdict.startswith("failed") for p in recordings)
    assert window.run_controls.start_button.isEnabled()  # the bench reconnected: ready again
    # the run's last line says what failed and what to do, not only "not all passed"
    assert "run failed: 1 of 1 repetitions ended in an error (first: device" in messages(window)
    assert "check the bench, then Start again" in window.status_message.full_text


KILLED_RUN = textwrap.dedent("""
    import os, signal, sys
    from analysis import Model
    from daq.acquisition import Acquisition, AcquisitionSettings
    from daq.channels import load_channel_map
    from daq.recording import RecordingWriter, RunMetadata
    from daq.simulated import SimulatedBench

    channels = load_channel_map()
    opened = []
    def writer(device):
        meta = RunMetadata(software_version="test", device=device, model=Model.TMD)
        opened.append(RecordingWriter.create(sys.argv[1], channels, meta))
        return opened[0]
    def progress(p):  # killed right after a flush 40 s into the decay, whatever the load
        if p.since_release_s is not None and p.since_release_s > 40:
            opened[0].flush()
            os.kill(os.getpid(), signal.SIGKILL)
    Acquisition(SimulatedBench(Model.TMD, speed=200.0, seed=3), channels, writer,
                AcquisitionSettings(max_duration_s=600), on_progress=progress,
                progress_interval_s=0.05).run()
""")


def test_reopening_the_file_of_a_killed_run(qtbot, make_window, tmp_path, monkeypatch):
    path = tmp_path / "killed.h5"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", KILLED_RUN, str(path)], env=env, timeout=120,
                          capture_output=True, check=False)
    assert done.returncode == -9, done.stderr.decode()
    window = make_window(None)  # review only: no backend
    assert not window.bench.connect_button.isEnabled()
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileNames",
                        lambda *a, **k: ([str(path)], ""))
    window.tabs.setCurrentIndex(3)
    click(qtbot, window.review_tab.open_button)
    qtbot.waitUntil(lambda: window.review_tab.review is not None, timeout=30000)
    assert "interrupted at sample" in window.review_tab.info.text()
    events = window.review_tab.events
    kinds = [events.item(r, 1).text() for r in range(events.rowCount())]
    assert kinds[:4] == ["at_rest", "zeroed", "armed", "release"]
    review = window.review_tab.review
    assert review.decay.t[-1] > 39.0  # at least the 40 s flushed before the kill
    assert review.comparison is not None
    assert window.review_tab.plot.simulated.getData()[0].size > 0
    bad = tmp_path / "not.h5"
    bad.write_text("not a recording")
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileNames",
                        lambda *a, **k: ([str(bad)], ""))
    click(qtbot, window.review_tab.open_button)
    qtbot.waitUntil(lambda: "cannot open" in window.review_tab.info.text(), timeout=10000)
    assert "not an HDF5 file" in messages(window)
    # nothing of the killed run's file stays beside the refused one
    assert window.review_tab.events.rowCount() == 0
    shown = window.review_tab.plot.simulated.getData()[0]
    assert shown is None or shown.size == 0
    assert not window.review_tab.reload_button.isEnabled()


def test_a_backend_that_will_not_connect_is_a_message(qtbot, make_window):
    window = make_window(BenchChoice("ni", ni_grpc="127.0.0.1:1"))  # nothing listens there
    click(qtbot, window.bench.connect_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.IDLE
                    and window.bench.monitor is None,
                    timeout=15000)
    assert "does not answer" in messages(window)
    assert "then press Connect again" in messages(window)  # what to do next
    assert window.bench.connect_button.isEnabled()
    assert not window.run_controls.start_button.isEnabled()


def test_a_bench_file_damaged_while_the_window_is_open_is_not_measured_into(
        qtbot, make_window, tmp_path, monkeypatch):
    bench_file = tmp_path / "bench.toml"
    bench_file.write_text(Path(load_channel_map().source).read_text())
    channels = load_channel_map(bench_file)
    with SimulatedDaqmxServer(lambda: SimulatedBench(Model.TMD, seed=3, speed=5.0),
                              channels) as server:
        window = make_window(BenchChoice("ni", ni_grpc=server.address), bench_path=bench_file)
        connect(qtbot, window, ready=False)
        # hand-edited meanwhile: the history as a table, a file a save could not update
        damaged = (ROOT / "fixtures" / "bench_files" / "history_table.toml").read_bytes()
        bench_file.write_bytes(damaged)
        monkeypatch.setattr(QtWidgets.QMessageBox, "question",
                            lambda *a, **k: QtWidgets.QMessageBox.StandardButton.Yes)
        qtbot.waitUntil(window.calibration_panel.tare_button.isEnabled, timeout=15000)
        click(qtbot, window.calibration_panel.tare_button)
        assert "tare: not measured" in messages(window) and "history" in messages(window)
        assert not window.calibration_panel.busy and bench_file.read_bytes() == damaged
        # a layout the file reads in but a save cannot edit in place: refused as well
        inline = (ROOT / "fixtures" / "bench_files" / "layout_inline_table.toml").read_bytes()
        bench_file.write_bytes(inline)
        click(qtbot, window.calibration_panel.tare_button)
        assert "defines tension_1 as an inline table" in messages(window)
        assert not window.calibration_panel.busy and bench_file.read_bytes() == inline
        window.shutdown()


def test_the_calibration_panel_through_the_ni_backend(qtbot, make_window, tmp_path,
                                                      monkeypatch):
    bench_file = tmp_path / "bench.toml"
    bench_file.write_text(Path(load_channel_map().source).read_text())
    channels = load_channel_map(bench_file)

    def bench():
        return SimulatedBench(Model.TMD, seed=3, speed=5.0, block_size=50)

    with SimulatedDaqmxServer(bench, channels,
                              bridge_zero_mv_per_v={"tension_1": 0.05}) as server:
        window = make_window(BenchChoice("ni", ni_grpc=server.address), bench_path=bench_file)
        assert "tension_4: nominal, never calibrated" in window.calibration_panel.label.text()
        assert "never calibrated" in window.calibration_panel.warning.text()
        connect(qtbot, window, ready=False)  # the server's bench is displaced: never at rest
        warned = []
        no = QtWidgets.QMessageBox.StandardButton.No
        monkeypatch.setattr(QtWidgets.QMessageBox, "warning",
                            lambda *a, **k: warned.append(a[2]) or no)
        # an old calibration: a red item of the checklist, so Start does not start
        click(qtbot, window.run_controls.start_button)
        assert not warned and window.worker is None
        assert "calibration, at rest); put them right" in messages(window)
        # started anyway: asked once more, declined, not started
        click(qtbot, window.checklist_panel.start_anyway)
        assert window.checklist_panel.start_anyway.isChecked(), messages(window)
        click(qtbot, window.run_controls.start_button)
        assert warned and "never calibrated" in warned[0] and window.worker is None
        assert window.calibration_panel.shunt_button.isEnabled()
        click(qtbot, window.calibration_panel.shunt_button)
        qtbot.waitUntil(lambda: "calibration written" in messages(window), timeout=30000)
        assert "shunt check passed" in messages(window)
        assert {e.method for e in calibration.history(bench_file)} == {"shunt check"}
        monkeypatch.setattr(QtWidgets.QMessageBox, "question",
                            lambda *a, **k: QtWidgets.QMessageBox.StandardButton.Yes)
        server.slack_cables = True
        # the bench file's backups are named by the second: one calibration per second
        saved_at = dt.datetime.now(dt.UTC).replace(microsecond=0)
        qtbot.waitUntil(lambda: dt.datetime.now(dt.UTC).replace(microsecond=0) > saved_at,
                        timeout=5000)
        qtbot.waitUntil(window.calibration_panel.tare_button.isEnabled, timeout=15000)
        click(qtbot, window.calibration_panel.tare_button)
        qtbot.waitUntil(lambda: messages(window).count("calibration written") == 2,
                        timeout=30000)
        today = load_channel_map(bench_file)["tension_1"].calibration.date[:10]
        assert f"tension_1, tension_2, tension_3, tension_4: tare, {today}" in (
            window.calibration_panel.label.text())
        zero = load_channel_map(bench_file)["tension_1"].bridge.zero_mv_per_v
        assert zero == pytest.approx(0.05, abs=0.005)  # the server's zero balance
        qtbot.waitUntil(lambda: window.bench.monitor is not None and window.bench.monitor.running)
        window.shutdown()


def test_a_short_record_keeps_its_time_axis_in_seconds(qtbot, make_window, monkeypatch):
    # fixtures' killed.h5 ends 0.1 s after its release: pyqtgraph would relabel the axis
    # "time since the release (s) (x0.001)" with its automatic SI prefix
    path = ROOT / "fixtures" / "recordings" / "killed.h5"
    window = make_window(None)
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileNames",
                        lambda *a, **k: ([str(path)], ""))
    window.tabs.setCurrentIndex(3)
    click(qtbot, window.review_tab.open_button)
    qtbot.waitUntil(lambda: window.review_tab.review is not None, timeout=30000)
    assert window.review_tab.review.decay.t[-1] < 1.0
    qtbot.wait(100)
    for plot in (window.review_tab.plot.whole, window.review_tab.plot.start):
        for axis in ("bottom", "left"):
            label = plot.getAxis(axis).labelString()
            assert "(s)" in label or "(mm)" in label
            assert "x0.001" not in label and "x1e" not in label


def test_paths_inside_the_working_folder_are_shown_short(qtbot, make_window, monkeypatch):
    monkeypatch.chdir(ROOT)
    window = make_window()
    assert f"<span style='color:#666'>{Path('protocols', 'tmd.toml')}</span>" in (
        window.protocol_panel.info.text())
    bench = window.findChildren(QtWidgets.QLabel)
    assert any(lab.text().endswith(f"channel map {Path('daq', 'bench.toml')}") for lab in bench)
    assert not any(str(ROOT) in lab.text() for lab in bench if "channel map" in lab.text())


def test_abort_while_holding_before_the_release(qtbot, make_window):
    window = make_window(BenchChoice(speed=20.0))
    window.run_controls.manual_release.setFocus()
    qtbot.keyClick(window.run_controls.manual_release, QtCore.Qt.Key.Key_Space)
    connect(qtbot, window)
    click(qtbot, window.run_controls.start_button)
    qtbot.waitUntil(window.run_controls.release_button.isEnabled, timeout=20000)
    click(qtbot, window.run_controls.abort_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.ABORTED, timeout=20000)
    table2 = window.results_tab.table2
    assert [table2.item(k, 0).text() for k in (1, 2, 3)] == ["aborted", "not run", "not run"]
    table = window.results_tab.rep_table
    table.clearSelection()
    qtbot.mouseClick(table.viewport(), LEFT, pos=table.visualItemRect(table.item(0, 1)).center())
    # no decay was recorded: the empty plot says so rather than a generic title
    title = window.results_tab.plot.title.text()
    assert "aborted, no decay recorded" in title
    assert window.run_controls.start_button.isEnabled()
    assert not window.run_controls.release_button.isEnabled()


def test_a_reading_at_zero_is_never_shown_as_minus_zero(qtbot):
    from app.gui.views import PretensionView, Z1Gauge

    gauge = Z1Gauge()
    qtbot.addWidget(gauge)
    gauge.show_z1(-2e-6)  # -0.002 mm: noise about a zeroed laser
    assert gauge.format().startswith("z1 = +0.00 mm")
    tiles = PretensionView()
    qtbot.addWidget(tiles)
    tiles.set_targets(np.array([26.8, 26.8, 20.0, 20.0]), "", 0.025, "")
    tiles.show_tensions(np.array([26.799, 26.8, 20.0, 20.004]))
    assert "+0.00 N)" in tiles.tiles[0].text() and "-0.00" not in tiles.tiles[0].text()
