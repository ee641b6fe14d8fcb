"""The gate between repetitions in the window, driven by clicks and keys (pytest-qt, offscreen).

A bench left swinging by a repetition that timed out is waited for (the status panel says what
moves), then zeroed once calm; after a lost device the window asks, and Stop, Abort or Repeat
answer; after the run one test is repeated into a new file and the report lists every attempt.
The short TMD protocol of tests/test_gui_panels.py (band 20 %, 12 s margin), two repetitions.
"""
# ruff: noqa: E402 (the imports follow need(): without those packages the file is skipped)

import dataclasses
import hashlib
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from tests.needs import need_qt

need_qt()

from PySide6 import QtCore, QtWidgets

from app.gui.presenter import RunState
from app.gui.window import MainWindow
from app.run_setup import BenchChoice
from daq.channels import load_channel_map
from daq.checklist import ItemState
from daq.reader import open_recording, validate_recording
from daq.simulated import Fault, FaultKind, Operator, Sensors
from tests.gui_helpers import LEFT, click, open_window
from tests.helpers import ready_to_start
from tests.test_gui_panels import PROTOCOL

RATE = load_channel_map().rate_hz
LOST = Fault(FaultKind.DEVICE_LOST, 8.0)
"""2 s into the first decay (the simulated operator lets go 6 s after the start)."""


@pytest.fixture
def make_window(qtbot, tmp_path):
    def make(choice: BenchChoice, *, timeout: float = 30.0, limit: float = 400.0) -> MainWindow:
        protocols = tmp_path / "protocols"
        protocols.mkdir(exist_ok=True)
        path = protocols / "wide.toml"
        path.write_text(PROTOCOL.format(name="wide", repetitions=2, timeout=timeout,
                                        limit=limit)
                        + "\n[adjustable]\nk_a = { min = 4.0, max = 40.0 }\n")
        window = open_window(qtbot, tmp_path, choice, protocols_dir=protocols,
                             protocol=path)
        click(qtbot, window.bench.connect_button)
        ready_to_start(qtbot, window)
        window.activateWindow()
        qtbot.waitUntil(lambda: QtWidgets.QApplication.activeWindow() is window)
        return window

    return make


def out_dir(window) -> Path:
    return window.results_tab.report_path.parent


def tiles(window) -> list[str]:
    return [tile.text() for tile in window.run_tab.panel.tiles]


def cells(window, column: int) -> list[str]:
    table = window.results_tab.rep_table
    return [table.item(row, column).text() for row in range(table.rowCount())]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# -- waiting for rest ----------------------------------------------------------------------------


def test_a_bench_left_swinging_is_waited_for_then_zeroed(qtbot, make_window):
    # test 1: the operator holds and never lets go within the 8 s, then lets go when it ends
    # at half real time: the 4 s of calming and the 2 s judged take 3 s, seen by many ticks
    window = make_window(BenchChoice(speed=2.0, faults=(Fault(FaultKind.NO_RELEASE, 8.0),)),
                         timeout=8.0)
    panel = window.run_tab.panel
    click(qtbot, window.run_controls.start_button)
    seen = []

    def waiting_in_test_2():
        text = panel.countdown.text()
        if panel.phase.text() == "Waiting for rest" and "Repetition 2/2" in (
                window.run_tab.guidance.text()):
            seen.append(text)
        return any(t.startswith("not at rest: z") for t in seen)

    qtbot.waitUntil(waiting_in_test_2, timeout=40000)
    said = next(t for t in seen if t.startswith("not at rest"))
    # what moves, by how much against its limit, the time waited, and no bound in the window
    assert " SD " in said and "µm (at most 5 µm)" in said and "(waited " in said
    assert "of at most" not in said
    assert window.run_controls.abort_button.isEnabled()
    assert window.status.time.text().endswith("not zeroed yet")
    assert tiles(window)[0] == "Test 1\nERROR\nno release within 8 s of the zero"
    # once calm: zeroed, then the release countdown from the zero
    qtbot.waitUntil(lambda: panel.phase.text() in ("Displace", "Holding", "Free decay"),
                    timeout=20000)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.FAILED, timeout=60000)
    assert tiles(window)[1].startswith("Test 2\nPASS\nsettling")
    with open_recording(out_dir(window) / "wide_rep2.h5") as rec:
        at_rest = next(e.sample_index for e in rec.events if e.kind == "at_rest")
        zero = rec.zero_offsets["z1"]
        assert rec.settings["at_rest"]["max_wait_s"] is None  # the window waits unbounded
    assert at_rest >= Operator().calm_s * RATE  # not before the hand calmed the swing
    assert zero == pytest.approx(Sensors().laser_zero_offsets_m[0], abs=3e-6)


def test_the_release_countdown_starts_at_the_zero(qtbot, make_window):
    window = make_window(BenchChoice(speed=2.0, faults=(Fault(FaultKind.NO_RELEASE, 8.0),)),
                         timeout=8.0)
    panel = window.run_tab.panel
    click(qtbot, window.run_controls.start_button)
    shown = []

    def counted():
        acq = window.acquisition
        if acq is not None and acq.zero_index is None:
            assert "release within" not in panel.countdown.text()  # not before the zero
        shown.append(panel.countdown.text())
        return panel.countdown.text().startswith("release within")

    qtbot.waitUntil(counted, timeout=20000)
    # the panel and the status bar of one tick: the zero comes 2.5 s after the start at the
    # earliest (the 2 s window, the 0.5 s zero), so counted from the zero at least 2 s more are
    # left than counted from the start would be (1 s more with the elapsed time's rounding),
    # however late the tick
    left = re.fullmatch(r"release within (\d) s \(limit 8 s from the zero\)",
                        panel.countdown.text())
    status = re.fullmatch(r"elapsed (\d+) s, release within (\d) s", window.status.time.text())
    assert left is not None and status is not None
    assert int(status.group(2)) == int(left.group(1))
    assert int(left.group(1)) >= math.ceil(8 - int(status.group(1))) + 1
    assert any(t.startswith("judging the bench at rest") for t in shown)
    click(qtbot, window.run_controls.abort_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.ABORTED, timeout=20000)


# -- after a device error the window asks --------------------------------------------------------


def test_a_lost_device_asks_and_stop_reports_the_rest_not_run(qtbot, make_window):
    window = make_window(BenchChoice(speed=math.inf, faults=(LOST,)))
    question = window.run_tab.question
    click(qtbot, window.run_controls.start_button)
    window.tabs.setCurrentWidget(window.review_tab)  # the operator looks elsewhere meanwhile
    qtbot.waitUntil(question.isVisible, timeout=30000)
    assert window.tabs.currentWidget() is window.run_tab  # brought into view to be answered
    assert question.text.text().startswith("Test 1 ended in a device or DAQ error: device "
                                           "PXI1Slot2 cannot be accessed")
    assert question.repeat_button.text() == "Reconnect and repeat test 1 (F7)"
    assert question.stop_button.text() == "Stop the run (F8)"
    assert question.repeat_button.hasFocus()  # Space answers it
    assert window.presenter.state.running and window.worker.alive  # the runner waits
    qtbot.waitUntil(lambda: window.run_tab.panel.phase.text() == "Stopped: your answer")
    assert window.status.state.text() == "state: waiting for your answer"
    t, z1 = window.run_tab.decay_view.curves["z1"].getData()  # the whole run up to the error
    assert t[-1] > 1.5 and np.max(z1) > 25.0 and np.min(z1) < -10.0  # mm: release, swings
    assert tiles(window) == ["Test 1\nERROR\ndevice PXI1Slot2 cannot be accessed",
                             "Test 2\nto come"]
    click(qtbot, question.stop_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.FAILED, timeout=20000)
    assert not question.isVisible()
    assert "stopped after the error in test 1: the tests after it are not run" in (
        window.messages.toPlainText())
    assert tiles(window)[1] == "Test 2\nnot run"
    assert window.run_tab.panel.overall.text() == "FAIL\n1 error, 1 not run (of 2 tests)"
    assert [p.name for p in out_dir(window).glob("*.h5")] == ["wide_rep1.h5"]
    report = (out_dir(window) / "report.md").read_text()
    assert ("1 of 2 repetitions not run (repetition 2): stopped after a device or DAQ error in "
            "wide repetition 1: device PXI1Slot2 cannot be accessed") in report


def test_abort_answers_the_question_stop(qtbot, make_window):
    window = make_window(BenchChoice(speed=math.inf, faults=(LOST,)))
    click(qtbot, window.run_controls.start_button)
    qtbot.waitUntil(window.run_tab.question.isVisible, timeout=30000)
    qtbot.keyClick(window, QtCore.Qt.Key.Key_Period, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.waitUntil(lambda: window.worker is None, timeout=20000)
    assert not window.run_tab.question.isVisible()
    assert tiles(window)[1] == "Test 2\nnot run"
    assert [p.name for p in out_dir(window).glob("*.h5")] == ["wide_rep1.h5"]
    assert "**ABORTED**" in (out_dir(window) / "report.md").read_text()


def test_a_lost_device_repeated_by_its_key_records_the_test_again(qtbot, make_window):
    window = make_window(BenchChoice(speed=math.inf, faults=(LOST,)))
    click(qtbot, window.run_controls.start_button)
    qtbot.waitUntil(window.run_tab.question.isVisible, timeout=30000)
    qtbot.keyClick(window, QtCore.Qt.Key.Key_F7)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.DONE, timeout=60000)
    assert "test 1 is repeated into a new file (attempt 2)" in window.messages.toPlainText()
    out = out_dir(window)
    assert sorted(p.name for p in out.glob("*.h5")) == [
        "wide_rep1.h5", "wide_rep1_attempt2.h5", "wide_rep2.h5"]
    assert validate_recording(out / "wide_rep1.h5").verdict.startswith("failed")
    assert validate_recording(out / "wide_rep1_attempt2.h5").ok
    assert cells(window, 0) == ["1, attempt 1 (does not count)", "1, attempt 2 (counts)", "2"]
    assert tiles(window)[0].startswith("Test 1 (attempt 2)\nPASS\nsettling")
    assert window.run_tab.panel.overall.text() == "PASS\n2 passed (of 2 tests)"
    report = (out / "report.md").read_text()
    assert "| 1 | 1 (does not count) | `wide_rep1.h5` | failed |" in report
    assert "| 1 | 2 (counts) | `wide_rep1_attempt2.h5` | complete |" in report


# -- repeat one test after the run ---------------------------------------------------------------


def test_repeat_test_k_after_the_run_writes_a_new_file_and_the_report_anew(qtbot, make_window):
    window = make_window(BenchChoice(speed=math.inf), limit=3.0)  # settles in 6.5 s > 3 s
    repeat = window.results_tab.repeat
    assert not repeat.button.isEnabled()  # no run yet
    click(qtbot, window.run_controls.start_button)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.DONE, timeout=60000)
    out = out_dir(window)
    kept = {p.name: digest(p) for p in out.glob("*.h5")}
    assert sorted(kept) == ["wide_rep1.h5", "wide_rep2.h5"]
    assert repeat.button.text() == "Repeat test (F9)" and repeat.test == 1  # the first failed
    assert window.tabs.currentWidget() is window.results_tab  # where its button is
    table = window.results_tab.rep_table
    table.clearSelection()
    qtbot.mouseClick(table.viewport(), LEFT, pos=table.visualItemRect(table.item(1, 1)).center())
    assert repeat.test == 2  # the selected row's test
    repeat.spin.setFocus()
    qtbot.keyClick(repeat.spin, QtCore.Qt.Key.Key_Down)
    qtbot.keyClick(repeat.spin, QtCore.Qt.Key.Key_Up)
    assert repeat.test == 2
    judged = window.checklist
    now = judged()
    not_ok = dataclasses.replace(now.items[0], state=ItemState.NOT_OK, value="moved since")
    window.checklist = lambda: dataclasses.replace(now, items=(not_ok, *now.items[1:]))
    qtbot.keyClick(window, QtCore.Qt.Key.Key_F9)  # the checklist judged now, not at Start
    qtbot.waitUntil(lambda: f"not ok ({not_ok.name}" in window.messages.toPlainText())
    assert not window.presenter.state.running and sorted(kept) == sorted(
        p.name for p in out.glob("*.h5"))
    window.checklist = judged
    ready_to_start(qtbot, window)  # zeroed, at rest: as before Start
    qtbot.keyClick(window, QtCore.Qt.Key.Key_F9)
    qtbot.waitUntil(lambda: window.presenter.state.running, timeout=5000)
    assert not repeat.button.isEnabled()
    assert tiles(window)[1] == "Test 2\nrunning…" and tiles(window)[0].startswith("Test 1\nFAIL")
    qtbot.waitUntil(lambda: window.presenter.state is RunState.DONE, timeout=60000)
    assert sorted(p.name for p in out.glob("*.h5")) == [
        "wide_rep1.h5", "wide_rep2.h5", "wide_rep2_attempt2.h5"]
    assert {name: digest(out / name) for name in kept} == kept  # never overwritten
    assert validate_recording(out / "wide_rep2_attempt2.h5").ok
    assert cells(window, 0) == ["1", "2, attempt 1 (does not count)", "2, attempt 2 (counts)"]
    assert window.results_tab.counting_label.text().endswith(
        "each repetition counts its last complete attempt (its last attempt when none completed)")
    assert tiles(window)[1].startswith("Test 2 (attempt 2)\nFAIL\nsettling")
    assert window.results_tab.report_path == out / "report.md"
    report = (out / "report.md").read_text()
    assert "| 2 | 1 (does not count) | `wide_rep2.h5` | complete |" in report
    assert "| 2 | 2 (counts) | `wide_rep2_attempt2.h5` | complete |" in report
    assert "Pre-run checklist before the repeat of wide test 2 (attempt 2): " in report
    summary = json.loads((out / "summary.json").read_text())
    (again,) = summary["repeat_checklists"]
    assert (again["repetition"], again["attempt"], again["checklist"]["all_ok"]) == (2, 2, True)
    assert repeat.button.isEnabled()
    # other parameters: the last run's tests are no longer repeated
    edit = window.protocol_panel.adjust_edits["k_a"]
    qtbot.keyClick(edit, QtCore.Qt.Key.Key_A, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.keyClicks(edit, "20")
    qtbot.keyClick(edit, QtCore.Qt.Key.Key_Return)
    assert window.protocol_panel.protocol.parameters.k_a == 20.0
    assert not repeat.button.isEnabled()
