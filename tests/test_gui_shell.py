"""The window's shell driven by clicks and keys (pytest-qt, offscreen): texts shown as written,
every control reachable on a 1366x768 screen, the run's shortcuts, remembered settings, the
status bar's errors, the calibration panel's claims, and the screenshots of each state.
"""
# ruff: noqa: E402 (the imports follow need(): without those packages the file is skipped)

import importlib.util
import math
import sys
from pathlib import Path

import pytest

from tests.needs import need_qt

need_qt()

from PySide6 import QtCore, QtGui, QtWidgets

import app.gui.main as gui_main
import app.gui.settings as gui_settings
from analysis import Model
from app.cli.commands.gui import SCREENSHOT_STATES
from app.cli.main import main as cli_main
from app.gui.builders import label
from app.gui.presenter import RunState
from app.gui.settings import WindowSettings
from app.gui.window import REVIEW_TAB, MainWindow
from app.run_setup import BenchChoice
from daq import calibration
from daq.channels import load_channel_map
from daq.simulated import SimulatedBench
from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer
from tests.gui_helpers import ROOT, click, connect, open_window

RECORDINGS = ROOT / "fixtures" / "recordings"
GALLERY = ROOT / "docs" / "gui"
FAST = BenchChoice(speed=math.inf)
SMALL_SCREEN = QtCore.QSize(1366, 768)
CONTROLS = (QtWidgets.QAbstractButton, QtWidgets.QLineEdit, QtWidgets.QComboBox,
            QtWidgets.QAbstractSpinBox)


@pytest.fixture
def make_window(qtbot, tmp_path):
    def make(choice=FAST, **kw):
        return open_window(qtbot, tmp_path, choice, **kw)

    return make


def rendered(html: str) -> str:
    """What a rich-text label shows of ``html``."""
    document = QtGui.QTextDocument()
    document.setHtml(html)
    return document.toPlainText()


def open_with_dialog(qtbot, window, monkeypatch, path):
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileNames",
                        lambda *a, **k: ([str(path)], ""))
    window.tabs.setCurrentIndex(REVIEW_TAB)
    click(qtbot, window.review_tab.open_button)


# -- 3. texts shown as written ---------------------------------------------------------------


def test_the_pass_criterion_reads_in_plain_words(make_window):
    window = make_window()
    shown = rendered(window.protocol_panel.info.text())
    assert ("a repetition passes when: settling time < 400 s; within 10% of the simulated "
            "settling time") in shown
    assert "protocols/tmd.toml" in shown.replace("\\", "/")


def test_a_protocols_own_texts_and_errors_are_shown_as_written(make_window, tmp_path):
    folder = tmp_path / "protocols"
    folder.mkdir()
    text = (ROOT / "protocols" / "tmd.toml").read_text()
    text = text.replace('name = "tmd"', 'name = "angled"', 1)
    assert 'description = "' in text
    text = text.replace('description = "', 'description = "k_a <b>not</b> bold, R_l < 20 & ',
                        1)
    (folder / "angled.toml").write_text(text)
    (folder / "broken.toml").write_text(text.replace('name = "angled"',
                                                     'name = "broken"\n"<b>odd</b>" = 1'))
    window = make_window(protocols_dir=folder)
    panel = window.protocol_panel
    panel.combo.setCurrentIndex(panel.combo.findText("angled"))
    assert "k_a <b>not</b> bold, R_l < 20 & " in rendered(panel.info.text())
    panel.combo.setCurrentIndex(panel.combo.findText("broken (invalid)"))
    assert panel.protocol is None
    assert "unknown key 'protocol.<b>odd</b>'" in rendered(panel.info.text())
    assert "unknown key 'protocol.<b>odd</b>'" in window.status_message.full_text
    # a plain label shows any character as it is
    assert label("<b>x</b> < 1").textFormat() is QtCore.Qt.TextFormat.PlainText


def test_a_file_name_with_angle_brackets_is_shown_as_written(qtbot, make_window, tmp_path,
                                                             monkeypatch):
    odd = tmp_path / "run <b>1<i> & 2.h5"
    odd.write_text("not a recording")
    window = make_window(None)
    open_with_dialog(qtbot, window, monkeypatch, odd)
    qtbot.waitUntil(lambda: "cannot open" in window.review_tab.info.text(), timeout=10000)
    assert "run <b>1<i> & 2.h5" in rendered(window.review_tab.info.text())


# -- 9. a small screen, shortcuts, remembered settings ----------------------------------------


def fully_visible(widget: QtWidgets.QWidget) -> bool:
    return widget.visibleRegion().boundingRect().size() == widget.size()


def test_every_control_is_reachable_on_a_1366x768_screen(qtbot, make_window):
    window = make_window()
    window.resize(SMALL_SCREEN)
    qtbot.waitUntil(lambda: window.size() == SMALL_SCREEN)  # the window fits the screen
    # Start, Release, Abort in view without scrolling
    window.left_scroll.verticalScrollBar().setValue(0)
    QtWidgets.QApplication.processEvents()
    for button in (window.run_controls.start_button, window.run_controls.release_button,
                   window.run_controls.abort_button, window.run_controls.manual_release):
        assert fully_visible(button), button.objectName()
    # every other control of the left column: in view once its scroll area shows it
    left = [w for kind in CONTROLS for w in window.left_scroll.widget().findChildren(kind)
            if w.isVisibleTo(window)]
    assert window.calibration_panel.shunt_button in left
    for widget in left:
        window.left_scroll.ensureWidgetVisible(widget)
        QtWidgets.QApplication.processEvents()
        assert fully_visible(widget), widget.objectName() or widget.text()
    # and every control of each tab, in view when its tab is
    for index in range(window.tabs.count()):
        window.tabs.setCurrentIndex(index)
        QtWidgets.QApplication.processEvents()
        tab = window.tabs.widget(index)
        for widget in (w for kind in CONTROLS for w in tab.findChildren(kind)):
            if widget.isVisibleTo(tab) and not widget.objectName().startswith("qt_"):
                assert fully_visible(widget), (window.tabs.tabText(index), widget.objectName())


def test_a_new_window_fits_a_small_screen(make_window, monkeypatch):
    # the offscreen platform's screen is a stand-in (the window keeps its default size there):
    # a real 1366x768 one, less its task bar
    monkeypatch.setattr(QtGui.QGuiApplication, "platformName", lambda: "xcb")
    monkeypatch.setattr(QtGui.QScreen, "availableSize", lambda self: QtCore.QSize(1366, 728))
    window = make_window()
    assert window.size() == QtCore.QSize(1366, 728)


def test_start_release_and_abort_by_their_keys(qtbot, make_window):
    window = make_window(BenchChoice(speed=20.0))
    controls = window.run_controls
    assert [b.text() for b in (controls.start_button, controls.release_button,
                               controls.abort_button)] == [
        "Start (F5)", "Release (F6)", "Abort (Ctrl+.)"]
    controls.manual_release.setChecked(True)
    connect(qtbot, window)
    window.activateWindow()
    qtbot.waitUntil(lambda: QtWidgets.QApplication.activeWindow() is window)
    operator = window.operator_panel.operator_edit
    operator.setFocus()  # the keys are not a text field's: they work from one
    qtbot.keyClick(operator, QtCore.Qt.Key.Key_F5)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.ARMED, timeout=5000)
    qtbot.waitUntil(controls.release_button.isEnabled, timeout=20000)
    qtbot.keyClick(window, QtCore.Qt.Key.Key_F6)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.RECORDING, timeout=10000)
    qtbot.keyClick(window, QtCore.Qt.Key.Key_Period, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.waitUntil(lambda: window.presenter.state is RunState.ABORTED, timeout=20000)
    assert operator.text() == ""  # nothing typed into the field


def test_the_settings_are_remembered_from_one_window_to_the_next(qtbot, make_window,
                                                                 tmp_path):
    ini = tmp_path / "settings" / "gui.ini"
    first = make_window(settings_file=ini)
    assert first.operator_panel.operator == "" and first.protocol_panel.protocol.name == "tmd"
    qtbot.keyClicks(first.operator_panel.operator_edit, "B. Operator")
    panel = first.protocol_panel
    panel.combo.setCurrentIndex(panel.combo.findText("free"))
    first.resize(1200, 700)
    qtbot.waitUntil(lambda: first.size() == QtCore.QSize(1200, 700))
    geometry = first.saveGeometry()
    first.close()
    assert ini.is_file() and WindowSettings(ini).geometry == geometry
    second = make_window(settings_file=ini)
    assert second.operator_panel.operator == "B. Operator"
    assert second.protocol_panel.protocol.name == "free"
    # restored (the offscreen screen is 800 wide: Qt narrows the width to it, then to the
    # window's minimum; the height stays)
    assert second.height() == 700  # the default is 940
    assert WindowSettings(ini).out_root == (tmp_path / "out").resolve()
    # a protocol named at start wins over the remembered one; no file remembers nothing
    third = make_window(settings_file=ini, protocol=ROOT / "protocols" / "etmd.toml")
    assert third.protocol_panel.protocol.name == "etmd"
    fourth = make_window()
    assert fourth.operator_panel.operator == "" and fourth.protocol_panel.protocol.name == "tmd"


def test_the_command_uses_the_remembered_output_folder(tmp_path, monkeypatch):
    ini = tmp_path / "gui.ini"
    WindowSettings(ini).save(operator="", protocol=None, out_root=tmp_path / "kept",
                             geometry=QtCore.QByteArray())
    monkeypatch.setattr(gui_settings, "user_settings_file", lambda: ini)
    opened = []
    monkeypatch.setattr(gui_main, "run_window", lambda options: opened.append(options) or 0)
    assert cli_main(["gui", "--simulated-hardware"]) == 0
    assert opened[0].out_root == (tmp_path / "kept").resolve()
    assert opened[0].settings_file == ini and opened[0].log_path.parent == opened[0].out_root
    assert cli_main(["gui", "--simulated-hardware", "--out", str(tmp_path / "given")]) == 0
    assert opened[1].out_root == tmp_path / "given"


# -- 10. the status bar's errors, the calibration panel --------------------------------------


def test_a_status_bar_error_is_whole_in_its_tooltip_and_cleared_by_a_good_file(
        qtbot, make_window, monkeypatch):
    window = make_window(None)
    window.resize(SMALL_SCREEN)
    open_with_dialog(qtbot, window, monkeypatch, RECORDINGS / "flip_data.h5")
    status = window.status_message
    qtbot.waitUntil(lambda: "cannot open" in status.full_text, timeout=10000)
    said = status.full_text
    assert len(said) > 150  # longer than the room it has: cut with "…", whole elsewhere
    assert status.text().endswith("…") and said.startswith(status.text()[:-1])
    assert status.toolTip() == said
    assert said.removeprefix("error: ") in window.messages.toPlainText()
    open_with_dialog(qtbot, window, monkeypatch, RECORDINGS / "tmd.h5")
    qtbot.waitUntil(lambda: (review := window.review_tab.review) is not None
                    and review.path.name == "tmd.h5", timeout=10000)
    assert status.full_text == "" and status.text() == "" and status.toolTip() == ""


def test_an_error_stays_until_something_succeeds(qtbot, make_window):
    window = make_window()
    window.message("the bench is on fire", error=True)
    window.message("connecting to the bench")  # progress: the error stays
    assert "on fire" in window.status_message.full_text
    connect(qtbot, window)  # the operator's Connect succeeded
    assert window.status_message.full_text == ""


def test_the_calibration_panel_in_review_only_claims_no_bench(make_window):
    review = make_window(None).calibration_panel
    assert review.unavailable.startswith("review only")
    assert "simulated" not in review.label.text() and "simulated" not in review.unavailable
    assert "review only" in review.label.text()
    assert review.shunt_button.toolTip() == review.unavailable
    simulated = make_window().calibration_panel
    assert "simulated bench" in simulated.label.text()
    assert "simulated bench" in simulated.unavailable


def test_review_only_has_no_checklist_and_asks_no_note_again(make_window):
    review = make_window(None)
    panel = review.checklist_panel
    assert panel.unavailable.isVisible() and panel.unavailable.text().startswith("review only")
    assert not panel.start_anyway.isVisible()
    assert not any(item.isVisible() for item in panel.items.values())
    # nothing changed at start-up: the note is not said to be asked again
    assert "changed" not in review.operator_panel.note_edit.placeholderText()
    assert not review.operator_panel.note_prompt.isVisible()
    simulated = make_window().checklist_panel
    assert not simulated.unavailable.isVisible() and simulated.start_anyway.isVisible()


def test_a_shunt_check_shows_in_the_calibration_panel(qtbot, make_window, tmp_path):
    bench_file = tmp_path / "bench.toml"
    bench_file.write_text(Path(load_channel_map().source).read_text())
    channels = load_channel_map(bench_file)

    def bench():
        return SimulatedBench(Model.TMD, seed=3, speed=5.0, block_size=50)

    with SimulatedDaqmxServer(bench, channels) as server:
        window = make_window(BenchChoice("ni", ni_grpc=server.address), bench_path=bench_file)
        panel = window.calibration_panel
        assert "shunt check" not in panel.label.text()
        connect(qtbot, window, ready=False)  # no run: the monitor reading is enough
        click(qtbot, panel.shunt_button)
        qtbot.waitUntil(lambda: "calibration written" in window.messages.toPlainText(),
                        timeout=30000)
        (date,) = {e.date for e in calibration.history(bench_file)}
        assert f"last shunt check: {date[:10]} {date[11:16]} UTC, passed" in rendered(
            panel.label.text())
        window.shutdown()


# -- 11. screenshots of each state -------------------------------------------------------------


@pytest.fixture
def pictured(monkeypatch):
    """What each screenshot pictured: (current tab, review, backend)."""
    shots = []

    class Recorded(MainWindow):
        def grab(self, *args):
            shots.append((self.tabs.currentIndex(), self.review_tab.review,
                          self.options.choice))
            return super().grab(*args)

    monkeypatch.setattr(gui_main, "MainWindow", Recorded)
    return shots


def test_the_screenshot_of_an_opened_file_is_its_review(tmp_path, pictured):
    shot = tmp_path / "review.png"
    recording = RECORDINGS / "tmd.h5"
    assert cli_main(["gui", "--open", str(recording), "--screenshot", str(shot),
                     "--out", str(tmp_path / "out")]) == 0
    ((tab, review, choice),) = pictured
    assert tab == REVIEW_TAB and review is not None and review.path == recording
    assert choice is None  # review only: no bench was run for it
    image = QtGui.QImage(str(shot))
    assert image.width() == gui_main.SCREENSHOT_SIZE.width()
    assert not list((tmp_path / "out").glob("*/*.h5"))  # nothing recorded


def test_the_screenshot_of_the_idle_state(tmp_path, pictured):
    shot = tmp_path / "idle.png"
    assert cli_main(["gui", "--screenshot", str(shot), "--screenshot-state", "idle",
                     "--out", str(tmp_path / "out")]) == 0
    ((tab, review, choice),) = pictured
    assert tab == 0 and review is None and choice.simulated
    assert shot.is_file()


def test_the_screenshot_states_are_the_ones_the_command_offers():
    assert tuple(gui_main.PICTURES) == SCREENSHOT_STATES


@pytest.mark.parametrize(("argv", "said"), [
    (["--screenshot-state", "run"], "give --screenshot FILE.png too"),
    (["--screenshot", "{tmp}/a.png", "--screenshot-state", "review"], "give --open FILE.h5"),
    (["--screenshot", "{tmp}/a.png", "--screenshot-state", "run", "--open", "{recording}"],
     "drop --open or --screenshot-state"),
    (["--screenshot", "{tmp}/a.png", "--screenshot-state", "run", "--speed", "max"],
     "needs a finite --speed"),
    (["--screenshot", "{tmp}/a.png", "--backend", "ni"], "use --simulated-hardware"),
])
def test_screenshot_mistakes_are_refused_before_any_window(tmp_path, capsys, argv, said,
                                                           pictured):
    argv = [a.format(tmp=tmp_path, recording=RECORDINGS / "tmd.h5") for a in argv]
    assert cli_main(["gui", *argv]) == 2
    assert said in capsys.readouterr().err
    assert not pictured and not (tmp_path / "a.png").exists()


def test_an_unknown_screenshot_state_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as raised:
        cli_main(["gui", "--screenshot", str(tmp_path / "a.png"), "--screenshot-state", "lunch"])
    assert raised.value.code == 2 and "invalid choice: 'lunch'" in capsys.readouterr().err


def test_the_gallery_pictures_every_state(monkeypatch):
    spec = importlib.util.spec_from_file_location("make_gallery", GALLERY / "make_gallery.py")
    gallery = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "make_gallery", gallery)
    spec.loader.exec_module(gallery)
    assert {picture.state for picture in gallery.PICTURES} == set(SCREENSHOT_STATES)
    for picture in gallery.PICTURES:
        assert (GALLERY / f"{picture.name}.png").is_file(), picture.name


def test_the_screenshot_of_a_run_stopped_by_a_lost_device_pictures_the_question(
        tmp_path, monkeypatch):
    """It waited for a decay that never comes (300 s, then a timeout): the question is the
    state to picture, the status bar saying what the run waits for."""
    seen = []

    class Recorded(MainWindow):
        def grab(self, *args):
            seen.append((self.run_tab.question.isVisible(), self.status.state.text()))
            return super().grab(*args)

    monkeypatch.setattr(gui_main, "MainWindow", Recorded)
    shot = tmp_path / "error.png"
    assert cli_main(["gui", "--simulated-hardware", "--screenshot", str(shot),
                     "--screenshot-state", "run", "--fault", "device_lost@2", "--speed", "100",
                     "--out", str(tmp_path / "out")]) == 0
    assert seen == [(True, "state: waiting for your answer")] and shot.is_file()
