"""The pre-run checklist and the note asked again, driven by clicks and keys (pytest-qt,
offscreen); the checklist's items and texts (``app.gui.presenter``).

A short TMD protocol (band 20 %, one repetition, the simulated bench as fast as possible): a
pretension out of its tolerance keeps Start from starting until "start anyway" is ticked, and
the recordings, report.md and summary.json then hold the checklist and that the operator
started anyway; a change of k_a clears the note and asks for it again, and the window's title,
the protocol's description, every recording and report.md name k_a = 20 N/m marked.
"""
# ruff: noqa: E402 (the imports follow need(): without those packages the file is skipped)

import json
from pathlib import Path

import numpy as np
import pytest

from tests.needs import need_qt

need_qt()

from PySide6 import QtCore, QtWidgets

import app.gui.bench_panel
from analysis import Parameters
from app.gui import presenter as say
from app.gui.presenter import RunState
from app.gui.window import DEFAULT_SIZE, MainWindow
from app.run_setup import BenchChoice
from daq.at_rest import AtRestLimits
from daq.channels import load_channel_map
from daq.checklist import ITEMS, ItemState
from daq.reader import open_recording
from daq.simulated import Operator, SimulatedBench
from tests.gui_helpers import click, messages, open_window

ENTER = QtCore.Qt.Key.Key_Return
MARKED = "k_a = 20 N/m (protocol: 12 N/m)"

PROTOCOL = """\
[protocol]
name = "{name}"
title = "TMD, band 20 %"
model = "tmd"
repetitions = 1

[parameters]
m_a = 0.067
k_a = 12.0
b_a = 0.4
mu = 0.1

[adjustable]
k_a = {{ min = 5.0, max = 25.0 }}

[release]
displacement_m = 0.03
max_duration_s = 120
band = 0.2
settle_margin_s = 12

[pretension]
tolerance = 0.05

[sensors]
required = ["z1", "z2", "tension_1", "tension_2", "tension_3", "tension_4"]

[acceptance]
max_settling_time_s = 400
"""


@pytest.fixture
def make_window(qtbot, tmp_path):
    def make() -> MainWindow:
        protocols = tmp_path / "protocols"
        protocols.mkdir(exist_ok=True)
        for name in ("short", "other"):
            (protocols / f"{name}.toml").write_text(PROTOCOL.format(name=name))
        return open_window(qtbot, tmp_path, BenchChoice(), protocols_dir=protocols,
                           protocol=protocols / "short.toml")

    return make


def pretension_off(monkeypatch, f_pt: float) -> None:
    """The idle monitor reads a bench whose pretension is ``f_pt`` (the protocol's is 10 N)."""
    def backend(choice, protocol):
        at_rest = Operator(displacement_m=0.0, tremor_m=0.0, release_after_hold=False)
        return SimulatedBench(protocol.model, protocol.parameters.replace(f_pt=f_pt),
                              operator=at_rest, speed=1.0, seed=choice.seed)
    monkeypatch.setattr(app.gui.bench_panel, "monitor_backend", backend)


def item(window, name):
    return window.checklist_panel.items[name].text()


def connect_and_zero(qtbot, window):
    """Connect, zero the lasers and wait until the bench is judged at rest."""
    click(qtbot, window.bench.connect_button)
    bench = window.bench
    qtbot.waitUntil(lambda: bench.monitor is not None and bench.monitor.device is not None
                    and bench.monitor.live.samples_written > 300, timeout=15000)
    click(qtbot, bench.zero_button)
    qtbot.waitUntil(lambda: item(window, "at rest").startswith("✔"), timeout=15000)
    assert item(window, "lasers zeroed").startswith("✔ lasers zeroed: offsets z1")


def press_f5(qtbot, window, widget):
    """Start's key, typed into ``widget`` (the window active, as the operator's is); the
    button it presses clicks a moment later."""
    window.activateWindow()
    qtbot.waitUntil(lambda: QtWidgets.QApplication.activeWindow() is window)
    widget.setFocus()
    qtbot.keyClick(widget, QtCore.Qt.Key.Key_F5)


def run_to_the_end(qtbot, window):
    qtbot.waitUntil(lambda: window.presenter.state is RunState.DONE, timeout=60000)
    return window.results_tab.report_path.parent


def test_a_red_pretension_needs_start_anyway_and_the_record_says_so(qtbot, make_window,
                                                                    monkeypatch):
    # lower corners 21.2 N for 20 N: +6 %, beyond ±5 %; upper 28.0 N for 26.8 N: +4.5 %, within
    pretension_off(monkeypatch, 10.6)
    window = make_window()
    connect_and_zero(qtbot, window)
    pretension = item(window, "pretension")
    assert pretension.startswith("✘ pretension: corner 3 21.2")
    assert "corner 1" not in pretension and "corner 2" not in pretension
    assert "+6.0% of 20.00 N" in pretension and "(at most ±5.0%)" in pretension
    assert window.checklist_panel.items["pretension"].property("colour") == say.ERROR_COLOUR
    assert window.checklist_panel.items["at rest"].property("colour") == say.PASS_COLOUR
    assert "tolerance ±5.0% of each target" in (
        window.setup_tab.pretension.tolerance_label.text())

    click(qtbot, window.run_controls.start_button)
    assert window.presenter.state is RunState.CONNECTED and window.worker is None
    refused = ("not started: the checklist has 1 item(s) not ok (pretension); put them right, "
               'or tick "start anyway"')
    assert messages(window).count(refused) == 1
    assert window.status_message.full_text == f"error: {refused}"
    press_f5(qtbot, window, window.operator_panel.operator_edit)  # the key: refused the same
    qtbot.waitUntil(lambda: messages(window).count(refused) == 2)
    assert window.worker is None

    click(qtbot, window.checklist_panel.start_anyway)
    assert window.checklist_panel.start_anyway.isChecked()
    click(qtbot, window.run_controls.start_button)
    assert window.presenter.state.running
    assert "started anyway with the checklist not ok: pretension: not ok (corner 3" in (
        messages(window))
    out = run_to_the_end(qtbot, window)
    assert not window.checklist_panel.start_anyway.isChecked()  # the next run asks afresh

    (recording,) = sorted(out.glob("*.h5"))
    with open_recording(recording) as rec:
        checklist = rec.checklist
        assert rec.settings["pretension_tolerance"] == 0.05
    assert checklist.started_anyway
    assert [i.name for i in checklist.items] == list(ITEMS)
    states = {i.name: i.state for i in checklist.items}
    assert states == {"pretension": ItemState.NOT_OK, "lasers zeroed": ItemState.OK,
                      "calibration": ItemState.OK, "at rest": ItemState.OK}
    assert "+6.0% of 20.00 N" in checklist.items[0].value
    summary = json.loads((out / "summary.json").read_text())
    assert summary["checklist"]["started_anyway"] is True
    assert summary["checklist"]["all_ok"] is False
    assert summary["checklist"]["items"][0]["state"] == "not ok"
    assert summary["protocols"][0]["pretension_tolerance"] == 0.05
    report = (out / "report.md").read_text()
    assert ("Pre-run checklist at Start (**started anyway** with 1 not ok: pretension): "
            "pretension: not ok (corner 3 21.2") in report


def test_a_parameter_change_asks_for_the_note_again_and_is_named_everywhere(qtbot,
                                                                          make_window):
    window = make_window()
    assert window.windowTitle() == ("cdpr-bench: release tests: TMD, band 20 % (k_a = 12 N/m)")
    connect_and_zero(qtbot, window)
    assert all(item(window, name).startswith("✔") for name in ITEMS)
    note = window.operator_panel.note_edit
    qtbot.keyClicks(note, "first run, k_a as the protocol says")
    click(qtbot, window.run_controls.start_button)  # all green: no start anyway needed
    out = run_to_the_end(qtbot, window)
    assert window.results_tab.rep_table.rowCount() == 1
    with open_recording(next(out.glob("*.h5"))) as rec:
        assert rec.note == "first run, k_a as the protocol says"
        assert rec.checklist.ok and not rec.checklist.started_anyway

    edit = window.protocol_panel.adjust_edits["k_a"]
    qtbot.keyClick(edit, QtCore.Qt.Key.Key_A, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.keyClicks(edit, "20")
    qtbot.keyClick(edit, ENTER)
    assert window.protocol_panel.protocol.parameters.k_a == 20.0
    # the note is asked for again, visibly
    assert note.text() == "" and note.placeholderText() == say.NOTE_PROMPT
    prompt = window.operator_panel.note_prompt
    assert prompt.isVisibleTo(window) and prompt.text() == say.NOTE_ASKED_AGAIN
    assert say.NOTE_ASKED_AGAIN in messages(window)
    # the results of the other parameters are cleared, their report marked
    assert window.results_tab.rep_table.rowCount() == 0 and not window.results_tab.results
    assert window.results_tab.report_label.text().startswith(
        "report of the previous parameters (not these): ")
    # the change marked in the title and the description
    assert window.windowTitle() == f"cdpr-bench: release tests: TMD, band 20 % ({MARKED})"
    assert MARKED in window.protocol_panel.info.text()

    qtbot.keyClicks(note, "k_a raised")
    assert not prompt.isVisibleTo(window)
    connect_and_zero_again(qtbot, window)
    click(qtbot, window.run_controls.start_button)
    second = run_to_the_end(qtbot, window)
    assert second != out
    (recording,) = sorted(second.glob("*.h5"))
    with open_recording(recording) as rec:
        assert rec.title == f"TMD, band 20 % ({MARKED}), repetition 1/1"
        assert rec.note == "k_a raised" and rec.parameters.k_a == 20.0
    report = (second / "report.md").read_text()
    assert f"## short: TMD, band 20 % ({MARKED})" in report
    assert "Note: k_a raised." in report and "first run" not in report


def connect_and_zero_again(qtbot, window):
    """After a run the monitor reads again: its zero is new, so Zero lasers again."""
    qtbot.waitUntil(lambda: item(window, "lasers zeroed").startswith("✘"), timeout=15000)
    bench = window.bench
    qtbot.waitUntil(lambda: bench.monitor is not None and bench.monitor.device is not None
                    and bench.monitor.live.samples_written > 300, timeout=15000)
    click(qtbot, bench.zero_button)
    qtbot.waitUntil(lambda: item(window, "at rest").startswith("✔"), timeout=15000)


def test_a_change_at_start_clears_the_note_and_does_not_start(qtbot, make_window):
    window = make_window()
    connect_and_zero(qtbot, window)
    qtbot.keyClicks(window.operator_panel.note_edit, "a note on k_a = 12")
    edit = window.protocol_panel.adjust_edits["k_a"]
    qtbot.keyClick(edit, QtCore.Qt.Key.Key_A, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.keyClicks(edit, "20")  # no Enter: Start (F5) applies it
    press_f5(qtbot, window, edit)
    qtbot.waitUntil(lambda: say.NOT_STARTED_NOTE_ASKED in messages(window))
    assert window.worker is None and window.presenter.state is RunState.CONNECTED
    assert window.operator_panel.note == ""
    assert say.NOT_STARTED_NOTE_ASKED in messages(window)
    assert window.protocol_panel.protocol.parameters.k_a == 20.0


def test_another_protocol_asks_for_the_note_again(qtbot, make_window):
    window = make_window()
    qtbot.keyClicks(window.operator_panel.note_edit, "about short")
    window.protocol_panel.combo.setCurrentIndex(window.protocol_panel.combo.findText("other"))
    assert window.protocol_panel.protocol.name == "other"
    assert window.operator_panel.note == ""
    assert window.operator_panel.note_prompt.isVisibleTo(window)
    assert window.windowTitle().startswith("cdpr-bench: release tests: TMD, band 20 %")


def test_every_item_is_shown_whole_within_the_panel_at_the_default_size(qtbot, make_window,
                                                                       monkeypatch):
    """A long item (two corners out of tolerance, their tensions, errors and targets) wraps
    onto more lines inside the panel, never cut at its width."""
    pretension_off(monkeypatch, 10.6)
    window = make_window()
    assert window.size() == DEFAULT_SIZE
    connect_and_zero(qtbot, window)
    panel = window.checklist_panel

    def shown_whole_within_the_panel():  # the layout follows a new text on the next events
        for shown in panel.checklist.items:
            widget = panel.items[shown.name]
            assert widget.text() == say.checklist_text(shown)
            assert widget.wordWrap()
            assert 0 < widget.geometry().right() <= panel.contentsRect().right()
            assert widget.height() >= widget.heightForWidth(widget.width())

    qtbot.waitUntil(shown_whole_within_the_panel, timeout=5000)
    pretension = panel.items["pretension"]
    assert "corner 4 21.20 N, +6.0% of 20.00 N (at most ±5.0%)" in pretension.text()
    assert pretension.height() > 2 * pretension.fontMetrics().height()  # on several lines


# -- the items and their texts (no window) ------------------------------------------------------


def test_the_pretension_item_against_the_tolerance():
    targets, _ = say.pretension_targets(Parameters())
    assert targets.tolist() == pytest.approx([26.8, 26.8, 20.0, 20.0])
    good = say.pretension_item(targets * np.array([1.02, 0.99, 1.0, 1.0]), targets, 0.025)
    assert good.state is ItemState.OK
    assert good.value == "all four within ±2.5% (farthest corner 1 +2.0%)"
    bad = say.pretension_item(targets * np.array([1.0, 1.03, 1.0, 0.9]), targets, 0.025)
    assert bad.state is ItemState.NOT_OK
    assert bad.value == ("corner 2 27.60 N, +3.0% of 26.80 N; corner 4 18.00 N, -10.0% of "
                         "20.00 N (at most ±2.5%): adjust the tensioners")
    assert say.pretension_item(None, targets, 0.025).state is ItemState.NOT_OK


def test_the_rest_item_is_the_gate_s_judgement_of_the_monitor_s_samples():
    channels = load_channel_map().without("z2")
    limits = AtRestLimits()
    n = round(limits.window_s * channels.rate_hz)
    rng = np.random.default_rng(1)
    still = np.zeros((len(channels.names), n))
    for row, name in enumerate(channels.names):
        still[row] = (20.0 if name.startswith("tension") else 0.0) + rng.normal(0, 1e-7, n)
    assert say.rest_item(say.rest_check(channels, limits, still)).state is ItemState.OK
    swinging = still.copy()
    swinging[channels.index("z1")] += 1e-3 * np.sin(np.arange(n) / channels.rate_hz * 14.0)
    moving = say.rest_item(say.rest_check(channels, limits, swinging))
    assert moving.state is ItemState.NOT_OK and moving.value.startswith("not at rest: z1 SD")
    short = say.rest_item(say.rest_check(channels, limits, still[:, : n // 2]))
    assert short.state is ItemState.NOT_OK and short.value.startswith("judging the bench")
    assert say.rest_item(None).value == say.NOT_READ


def test_the_zeroed_and_calibration_items():
    assert say.zeroed_item(None).state is ItemState.NOT_OK
    zeroed = say.zeroed_item({"z1": 3e-5, "z2": -1e-5, "tension_1": 0.0})
    assert (zeroed.state, zeroed.value) == (ItemState.OK, "offsets z1 +0.030 mm, z2 -0.010 mm")
    ni = BenchChoice(backend="ni")
    stale = say.window_checklist(ni, "calibration older than 365 days: z1 400 days old",
                                 tensions=None, targets=np.ones(4), tolerance=0.025,
                                 zero_offsets=None, rest=None)
    assert [i.state for i in stale.items] == [ItemState.NOT_OK] * 4
    assert stale.items[2].value == "calibration older than 365 days: z1 400 days old"
    assert say.checklist_refused(stale).startswith(
        "not started: the checklist has 4 item(s) not ok (pretension, lasers zeroed, "
        "calibration, at rest)")
    current = say.window_checklist(ni, "", tensions=None, targets=np.ones(4), tolerance=0.025,
                                   zero_offsets=None, rest=None)
    assert current.items[2].state is ItemState.OK


def test_the_window_title_names_the_parameters_used(tmp_path):
    from app.protocol import load_protocol

    path = tmp_path / "short.toml"
    path.write_text(PROTOCOL.format(name="short"))
    protocol = load_protocol(path)
    assert say.window_title(None) == "cdpr-bench: release tests"
    assert say.window_title(protocol.with_adjustments(["k_a=20"])) == (
        f"cdpr-bench: release tests: TMD, band 20 % ({MARKED})")
    assert say.report_of_other_parameters(Path("r.md")) == (
        "report of the previous parameters (not these): r.md")
