"""The operator's main window: a shell that composes the panels and tabs, owns the run in its
worker thread, and renders what ``app.gui.presenter`` decides. Presentation only: the run is set
up by ``app.run_setup`` and runs in a worker thread (``app.gui.worker``) that a timer polls;
nothing here acquires or analyses by itself.
"""

from __future__ import annotations

import concurrent.futures
import datetime as dt
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from app.catalogue.hook import CatalogueWriter, catalogue_path
from app.catalogue.store import CatalogueError
from app.errors import UsageError
from app.gui import presenter as say
from app.gui.bench_panel import BenchPanel
from app.gui.builders import ElidedLabel
from app.gui.calibration_panel import CalibrationPanel
from app.gui.checklist_panel import ChecklistPanel
from app.gui.history_tab import HistoryTab
from app.gui.presenter import Presenter, RunState
from app.gui.protocol_panel import OperatorPanel, ProtocolPanel
from app.gui.results_tab import ResultsTab
from app.gui.review_tab import ReviewTab
from app.gui.run_controls import RunControls
from app.gui.run_tab import RunTab
from app.gui.settings import WindowSettings
from app.gui.setup_tab import CORNERS, SetupTab
from app.gui.status_line import StatusLine
from app.gui.worker import RunWorker
from app.outputs import claim_default_folder
from app.protocol import Protocol
from app.run_setup import (
    BenchChoice,
    BenchUnavailableError,
    RunRequest,
    RunSetupError,
    prepare_run,
)
from app.runner import Decision, RepetitionResult
from daq.acquisition import Acquisition
from daq.at_rest import RestCheck
from daq.calibration_age import calibration_status
from daq.channels import ChannelMap
from daq.checklist import Checklist
from daq.simulated import SimulatedBench

TICK_MS = 40
"""Display refresh (25 Hz)."""
CHECKLIST_TICKS = 6
"""The pre-run checklist is judged again every this many ticks (0.24 s)."""
ABORT_WAIT_S = 30.0
SETUP_TAB, RUN_TAB, RESULTS_TAB, REVIEW_TAB, HISTORY_TAB = range(5)
"""The tabs, in their order."""
DEFAULT_SIZE = QtCore.QSize(1500, 940)
"""The first window's size (at most the screen's): later ones are remembered."""
ERROR_STYLE = "color: #b00000;"


@dataclass(frozen=True)
class GuiOptions:
    choice: BenchChoice | None
    """None: review only, no backend."""
    channels: ChannelMap
    protocols_dir: Path
    out_root: Path
    log_path: Path
    protocol: Path | None = None
    open_file: Path | None = None
    bench_path: Path | None = None
    """The bench file given with --bench: the calibration panel writes its results there."""
    shunt_check: bool = False
    """NI backend: check the bridges with their shunt before each run (as ``run --shunt-check``)."""
    bench_variability: str | None = None
    """Simulated bench: ``--bench-variability`` (None: each protocol's own table)."""
    settings_file: Path | None = None
    """Where the window remembers the operator, the last protocol, its geometry and the output
    folder (``app.gui.settings``); None: nothing is remembered (tests, screenshots)."""
    catalogue: Path | None = None
    """The run catalogue (``--catalog``); None: ``app.catalogue.hook.catalogue_path``'s default."""


class MainWindow(QtWidgets.QMainWindow):
    """See the module docstring; ``presenter`` holds the run state."""

    catalogue_failed = QtCore.Signal(str)
    """A recording could not be indexed (emitted from the run's thread)."""

    def __init__(self, options: GuiOptions, log: logging.Logger):
        super().__init__()
        self.options = options
        self.log = log
        self.presenter = Presenter()
        self.settings = WindowSettings(options.settings_file)
        self._logged_state = self.presenter.state
        self.worker: RunWorker | None = None
        """The run (or the repeat of one of its tests) going on."""
        self.last_run: RunWorker | None = None
        """The finished run whose tests the Repeat test button repeats (None: none, or the
        work chosen since differs)."""
        self.acquisition: Acquisition | None = None
        """The current repetition's acquisition while a run shows it."""
        self._release_shown: int | None = None
        self._last_drawn: Acquisition | None = None
        """The ended acquisition drawn once more, whole, after its last samples."""
        self._ticks = 0
        self._tensions: np.ndarray | None = None
        """The four corner tensions the idle monitor read last (None: none)."""
        # one thread for the window's short jobs off the GUI thread: a recording's review, a
        # calibration measurement
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="window-job")
        self.setWindowTitle(say.window_title(None))
        self._build()
        self.protocol_panel.load(options.protocol or self.settings.protocol)
        self.operator_panel.operator_edit.setText(self.settings.operator or "")
        self._timer = QtCore.QTimer(self)
        self._timer.setInterval(TICK_MS)
        self._timer.timeout.connect(self._tick)
        self._timer.start()
        self._refresh_controls()
        if options.open_file is not None:
            self.open_recording(options.open_file)

    # -- layout -------------------------------------------------------------------------------

    def _build(self) -> None:
        self._place()
        menu = self.menuBar().addMenu("&File")
        self.open_protocol_action = menu.addAction("Open &protocol…", self._ask_protocol)
        self.open_protocol_action.setShortcut(QtGui.QKeySequence("Ctrl+P"))
        self.open_recording_action = menu.addAction("&Open recording…", self._ask_recording)
        self.open_recording_action.setShortcut(QtGui.QKeySequence.StandardKey.Open)
        menu.addSeparator()
        quit_action = menu.addAction("&Quit", self.close)
        quit_action.setShortcut(QtGui.QKeySequence.StandardKey.Quit)

        o = self.options
        self.protocol_panel = ProtocolPanel(o.protocols_dir, message=self.message,
                                            on_chosen=self._protocol_chosen,
                                            on_adjusted=self._parameters_changed)
        self.operator_panel = OperatorPanel()
        self.bench = BenchPanel(o.choice, o.channels.source, message=self.message,
                                connect=self.connect_bench, disconnect=self.disconnect_bench)
        self.calibration_panel = CalibrationPanel(
            self._pool, o.choice, o.bench_path, o.channels, message=self.message,
            pause=self._pause_for_calibration, resume=self._start_monitor,
            on_saved=self._channels_saved)
        self.run_controls = RunControls(o.choice is not None and o.choice.simulated, o.out_root,
                                        start=self.start_run, release=self.release,
                                        abort=self.abort_run)
        if o.choice is None:
            self.run_controls.out_label.setText(say.NOTHING_RECORDED)
        self.checklist_panel = ChecklistPanel()
        panels = QtWidgets.QWidget()
        column = QtWidgets.QVBoxLayout(panels)
        for panel in (self.protocol_panel, self.operator_panel, self.bench,
                      self.calibration_panel):
            column.addWidget(panel)
        column.addStretch(1)
        self.left_scroll = QtWidgets.QScrollArea()
        self.left_scroll.setWidget(panels)
        self.left_scroll.setWidgetResizable(True)
        pinned = QtWidgets.QWidget()  # the checklist, Start, Release, Abort: always in view
        pinned_column = QtWidgets.QVBoxLayout(pinned)
        pinned_column.addWidget(self.checklist_panel)
        pinned_column.addWidget(self.run_controls)
        left = QtWidgets.QWidget()
        left_column = QtWidgets.QVBoxLayout(left)
        left_column.setContentsMargins(0, 0, 0, 0)
        left_column.setSpacing(0)
        left_column.addWidget(self.left_scroll, 1)
        left_column.addWidget(pinned)
        left.setMinimumWidth(400)
        left.setMaximumWidth(460)

        self.setup_tab = SetupTab()
        self.run_tab = RunTab(answer=self.answer_device_error)
        self.results_tab = ResultsTab(self.message, repeat=self.repeat_test)
        self.review_tab = ReviewTab(self._pool, o.out_root, self.message)
        self.catalogue = catalogue_path(o.catalogue)
        self.history_tab = HistoryTab(self.catalogue, self.open_recordings, self.message)
        self.catalogue_failed.connect(self._say_catalogue_failed)  # queued: from the run
        self.tabs = QtWidgets.QTabWidget()
        for tab, title in ((self.setup_tab, "Set-up"), (self.run_tab, "Run"),
                           (self.results_tab, "Results"), (self.review_tab, "Review"),
                           (self.history_tab, "History")):
            self.tabs.addTab(tab, title)
        self.tabs.currentChanged.connect(self._tab_shown)
        self.messages = QtWidgets.QPlainTextEdit()
        self.messages.setObjectName("messages")
        self.messages.setReadOnly(True)
        self.messages.setMaximumBlockCount(2000)
        right = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        right.addWidget(self.tabs)
        right.addWidget(self.messages)
        right.setStretchFactor(0, 6)
        right.setStretchFactor(1, 1)
        right.setSizes([800, 120])

        splitter = QtWidgets.QSplitter()
        splitter.addWidget(left)
        splitter.addWidget(right)
        splitter.setStretchFactor(1, 1)
        self.setCentralWidget(splitter)

        self.status_message = ElidedLabel("status_message")
        self.status_message.setStyleSheet(ERROR_STYLE)
        self.statusBar().addWidget(self.status_message, 1)
        self.status = StatusLine(self.statusBar(), o.log_path)

    def _place(self) -> None:
        """The remembered geometry, else the default size within the screen."""
        geometry = self.settings.geometry
        if geometry is not None and self.restoreGeometry(geometry):
            return
        screen = QtGui.QGuiApplication.primaryScreen()
        placeholder = QtGui.QGuiApplication.platformName() == "offscreen"  # a stand-in screen
        self.resize(DEFAULT_SIZE if screen is None or placeholder
                    else DEFAULT_SIZE.boundedTo(screen.availableSize()))

    # -- messages -----------------------------------------------------------------------------

    def message(self, text: str, *, error: bool = False, success: bool = False) -> None:
        """One line in the window's message list and the log file. An error also stays in the
        status bar (cut to its width, whole in its tooltip) until something succeeds:
        ``success`` (a recording opened, a protocol chosen, ...), or see ``_clears_errors``."""
        stamp = dt.datetime.now().strftime("%H:%M:%S")
        line = f"{stamp}  {'ERROR: ' if error else ''}{text}"
        self.messages.appendPlainText(line)
        if error:
            self.status_message.set_full_text(f"error: {text}")
        elif success:
            self.status_message.set_full_text("")
        (self.log.error if error else self.log.info)(text)

    # -- the controls -------------------------------------------------------------------------

    def _refresh_controls(self) -> None:
        """Enable what the presenter says for the state; log a change of state."""
        p = self.presenter
        if p.state is not self._logged_state:
            self.log.info("state %s -> %s", self._logged_state.value, p.state.value)
            if _clears_errors(self._logged_state, p.state):
                self.status_message.set_full_text("")
            self._logged_state = p.state
        acq = self.acquisition
        c = p.controls(phase=None if acq is None else acq.phase,
                       manual_release=self.run_controls.by_hand,
                       protocol_ok=self.protocol_panel.protocol is not None,
                       backend=self.options.choice is not None,
                       calibrating=self.calibration_panel.busy,
                       repeatable=self.last_run is not None)
        self.protocol_panel.set_editable(c.choose_work)
        self.operator_panel.set_editable(c.choose_work)
        self.checklist_panel.set_editable(c.choose_work)
        self.run_controls.manual_release.setEnabled(c.choose_work)
        self.open_protocol_action.setEnabled(c.choose_work)
        self.bench.connect_button.setEnabled(c.connect)
        self.bench.disconnect_button.setEnabled(c.disconnect)
        self.bench.zero_button.setEnabled(c.zero)
        self.calibration_panel.set_allowed(c.calibrate)
        self.run_controls.start_button.setEnabled(c.start)
        self.run_controls.release_button.setEnabled(c.release)
        self.run_controls.abort_button.setEnabled(c.abort)
        self.results_tab.repeat.set_enabled(c.repeat)
        self.review_tab.open_button.setEnabled(c.open_recording)
        self.open_recording_action.setEnabled(c.open_recording)
        self.status.state.setText(say.status_state(p.state))

    # -- the protocol -------------------------------------------------------------------------

    @QtCore.Slot()
    def _ask_protocol(self) -> None:
        self.protocol_panel.ask()

    def _protocol_chosen(self) -> None:
        self.last_run = None  # other work: the last run's tests are not repeated into it
        protocol = self.protocol_panel.protocol
        self.setWindowTitle(say.window_title(protocol))
        if protocol is not None:
            self._parameters_changed()
            if self.bench.monitor is not None and not self.presenter.state.running:
                self.bench.stop()  # the monitor reads the new protocol's channels
                self.connect_bench()
        self._refresh_controls()

    def _parameters_changed(self) -> None:
        """Another protocol, or an accepted change of a field: the title, the targets and the
        checklist follow; the results of the other parameters are cleared and the note is
        asked for again (the previous one never carries silently into the next report)."""
        self.last_run = None  # changed parameters: the last run's tests are not repeated
        protocol = self.protocol_panel.protocol
        assert protocol is not None
        self.setWindowTitle(say.window_title(protocol))
        targets, explanation = say.pretension_targets(protocol.parameters)
        self.setup_tab.pretension.set_targets(
            targets, explanation, protocol.pretension_tolerance,
            say.pretension_tolerance_line(protocol.pretension_tolerance))
        self.run_tab.set_target(protocol.release)
        self.results_tab.reset(protocol.release.band)
        if self.results_tab.report_path is not None:
            self.results_tab.report_label.setText(
                say.report_of_other_parameters(self.results_tab.report_path))
        if self.operator_panel.ask_note_again():
            self.message(say.NOTE_ASKED_AGAIN)
        self._show_checklist()
        self._refresh_controls()

    # -- the bench ----------------------------------------------------------------------------

    @QtCore.Slot()
    def connect_bench(self) -> None:
        if self._start_monitor():
            self.presenter.connected()
            self._refresh_controls()
        self._show_checklist()

    def _start_monitor(self) -> bool:
        protocol = self.protocol_panel.protocol
        if protocol is None:
            return False
        channels = self.options.channels
        channels = channels.without(*[c for c in channels.names
                                      if c not in protocol.required_sensors])
        if not self.bench.start(protocol, channels):
            return False
        self._tensions = None  # the new monitor's come with its first reading
        self.setup_tab.live_values.set_channels(channels)
        return True

    @QtCore.Slot()
    def disconnect_bench(self) -> None:
        self.bench.stop()
        self.bench.show_devices(say.NOT_CONNECTED)
        self.setup_tab.clear()
        self.message("disconnected")
        self.presenter.disconnected()
        self._refresh_controls()
        self._show_checklist()

    def _show_monitor(self) -> None:
        reading = self.bench.poll()
        if reading is None:  # the bench is lost (said so)
            self.presenter.disconnected()
            self._refresh_controls()
            return
        self.setup_tab.show_values(reading.values, reading.channels)
        self._tensions = (None if reading.values is None
                          or not all(name in reading.channels for name in CORNERS)
                          else np.array([reading.values[reading.channels.index(name)]
                                         for name in CORNERS]))
        if self._ticks % CHECKLIST_TICKS == 0:
            self._show_checklist()
        self.status.samples.setText(say.monitor_samples(reading.samples))
        if reading.values is not None:
            self.run_tab.gauge.show_z1(float(reading.values[reading.channels.index("z1")]))

    def checklist(self) -> Checklist | None:
        """The pre-run checklist now, from the idle monitor (None: no protocol or no bench)."""
        protocol = self.protocol_panel.protocol
        choice = self.options.choice
        if protocol is None or choice is None:
            return None
        monitor = self.bench.monitor
        rest = None
        if monitor is not None and monitor.device is not None:
            window = round(protocol.at_rest.window_s * monitor.channels.rate_hz)
            _, raw = monitor.live.latest(window)
            rest = say.rest_check(monitor.channels, protocol.at_rest, raw)
        tensions = self._tensions if monitor is not None else None
        warning = "" if choice.simulated else calibration_status(self.options.channels).warning()
        return say.window_checklist(
            choice, warning, tensions=tensions,
            targets=say.pretension_targets(protocol.parameters)[0],
            tolerance=protocol.pretension_tolerance,
            zero_offsets=None if monitor is None else self.bench.zero_offsets, rest=rest)

    def _show_checklist(self) -> None:
        checklist = self.checklist()
        if checklist is not None:
            self.checklist_panel.show_checklist(checklist)
        else:
            self.checklist_panel.show_unavailable(
                say.no_checklist(backend=self.options.choice is not None))

    def _pause_for_calibration(self) -> None:
        self.bench.stop()
        QtCore.QTimer.singleShot(0, self._refresh_controls)  # once the measurement is under way

    def _channels_saved(self, channels: ChannelMap) -> None:
        """A calibration was written: the bench file's channel map from now on."""
        self.options = replace(self.options, channels=channels)

    # -- the run ------------------------------------------------------------------------------

    def _run_request(self, protocol: Protocol, checklist: Checklist) -> RunRequest:
        """What ``cdpr-bench run`` would be given for the chosen protocol and the fields."""
        assert self.options.choice is not None
        choice = replace(self.options.choice, manual_release=self.run_controls.by_hand)
        return RunRequest(protocols=(Path(protocol.path),), choice=choice,
                          assignments=self.protocol_panel.choice.assignments(),
                          bench=self.options.bench_path,
                          bench_variability=self.options.bench_variability,
                          shunt_check=self.options.shunt_check,
                          operator=self.operator_panel.operator,
                          note=self.operator_panel.note, checklist=checklist)

    def _confirm_calibration(self, warning: str) -> bool:
        """The operator confirms a run on an old calibration (``run`` warns and goes on)."""
        answer = QtWidgets.QMessageBox.warning(
            self, "Old calibration", f"{warning}.\n\nRun anyway?",
            QtWidgets.QMessageBox.StandardButton.Yes | QtWidgets.QMessageBox.StandardButton.No,
            QtWidgets.QMessageBox.StandardButton.No)
        if answer != QtWidgets.QMessageBox.StandardButton.Yes:
            return False
        self.log.warning("run started despite: %s", warning)
        return True

    def _ready_to_start(self) -> tuple[Protocol, Checklist] | None:
        """The fields applied, the note not cleared by a change at Start, the checklist green
        or started anyway: the protocol and the checklist to run with (None: said why not)."""
        note = self.operator_panel.note
        if not self.protocol_panel.apply_adjustments():
            self.message("not started: correct the refused value first", error=True)
            return None
        if note and not self.operator_panel.note:  # a change at Start cleared it: ask first
            self.message(say.NOT_STARTED_NOTE_ASKED, error=True)
            return None
        protocol = self.protocol_panel.protocol
        checklist = self._checklist_to_start()
        assert protocol is not None
        return None if checklist is None else (protocol, checklist)

    def _checklist_to_start(self) -> Checklist | None:
        """The pre-run checklist now, green or started anyway (None: said why not)."""
        checklist = self.checklist()
        assert checklist is not None
        self.checklist_panel.show_checklist(checklist)
        checklist = self.checklist_panel.at_start(checklist)
        if not checklist.ok and not checklist.started_anyway:
            self.message(say.checklist_refused(checklist), error=True)
            return None
        return checklist

    @QtCore.Slot()
    def start_run(self) -> None:
        """Set the run up as ``cdpr-bench run`` does (``app.run_setup.prepare_run``), then start
        it in the worker thread."""
        state = self.presenter.state
        if self.protocol_panel.protocol is None or state.running or not state.connected:
            return
        ready = self._ready_to_start()
        if ready is None:
            return
        protocol, checklist = ready
        self.bench.stop()  # the probe and the run need the hardware
        try:
            prepared = prepare_run(self._run_request(protocol, checklist))
        except (RunSetupError, BenchUnavailableError) as err:
            self.message(f"not started: {err}", error=True)
            self._start_monitor()
            return
        if prepared.protocols[0].sha256 != protocol.sha256:
            self.protocol_panel.reload()
            self.message(say.changed_on_disk(protocol), error=True)
            self._start_monitor()
            return
        if prepared.calibration_warning and not self._confirm_calibration(
                prepared.calibration_warning):
            self.message("not started: the calibration is too old")
            self._start_monitor()
            return
        try:
            out = claim_default_folder(self.options.out_root, protocol.name).path
        except UsageError as err:
            self.message(f"cannot create the output folder: {err}", error=True)
            self._start_monitor()
            return
        self.worker = RunWorker(prepared, out, CatalogueWriter(self.catalogue,
                                                               self.catalogue_failed.emit))
        self.last_run = None
        self.results_tab.reset(protocol.release.band)
        self.run_tab.start(protocol.repetitions)
        self.status.reset_lost()
        self.run_controls.out_label.setText(say.out_folder_line(out))
        self.acquisition = None
        self.bench.show_devices(say.IN_USE)
        self.worker.start()
        if checklist.started_anyway:
            self.message(say.started_anyway_message(checklist))
        self.message(say.run_started_message(protocol, out))
        self.tabs.setCurrentIndex(RUN_TAB)
        self.presenter.run_started()
        self._refresh_controls()

    @QtCore.Slot()
    def release(self) -> None:
        acq = self.acquisition
        if acq is not None and isinstance(acq.backend, SimulatedBench):
            acq.backend.release()
            self.message("released")

    @QtCore.Slot()
    def abort_run(self) -> None:
        if self.worker is None or not self.presenter.state.running:
            return
        self.presenter.abort_requested()
        self.worker.request_stop()
        self.message(say.ABORT_REQUESTED)
        self._refresh_controls()

    @QtCore.Slot()
    def repeat_test(self) -> None:
        """Repeat the chosen test of the last run into a new file, in the worker thread; the
        report is written anew with every attempt."""
        run, state = self.last_run, self.presenter.state
        if run is None or state.running or not state.connected:
            return
        protocol = run.runner.protocols[0]
        k = self.results_tab.repeat.test
        checklist = self._checklist_to_start()  # judged now, not as it stood at Start
        if checklist is None:
            return
        self.bench.stop()  # the repeat needs the hardware
        self.worker, self.last_run, self.acquisition = run, None, None
        run.repeat(protocol.name, k, checklist)
        if checklist.started_anyway:
            self.message(say.started_anyway_message(checklist))
        self.run_tab.repeat_started(k)
        self.status.reset_lost()
        self.bench.show_devices(say.IN_USE)
        self.message(say.repeat_started_message(protocol.name, k, run.runner.out_dir))
        self.tabs.setCurrentIndex(RUN_TAB)
        self.presenter.run_started()
        self._refresh_controls()

    def answer_device_error(self, decision: Decision) -> None:
        """The operator's answer to the question after a device or DAQ error."""
        asked = self.run_tab.question.asked
        if self.worker is None or asked is None:
            return
        self.worker.answer(decision)
        self.run_tab.question.clear()
        self.message(say.device_error_answered(asked, decision))

    def _show_question(self, failed: RepetitionResult | None) -> None:
        """Ask after a device or DAQ error (once per error); hide the question once
        answered (also by Abort)."""
        question = self.run_tab.question
        if failed is not None and question.asked is not failed:
            question.ask(failed)
            self.tabs.setCurrentIndex(RUN_TAB)  # the question and its keys in view
            self.message(say.device_error_question(failed).replace("\n", " "), error=True)
        elif failed is None and question.asked is not None:
            question.clear()

    def _show_run(self) -> None:
        worker = self.worker
        assert worker is not None
        snap = worker.poll()
        protocol = worker.runner.protocols[0]  # one protocol per run in the window
        nominal = worker.runner.nominal_settling_time_s.get(protocol.name)
        for rep in snap.finished:
            self.results_tab.add(rep)
            self.run_tab.add_result(rep)
            self.results_tab.fill_table2(protocol, nominal, self.results_tab.results,
                                         final=False)
        acq = snap.acquisition
        if acq is not None and acq is not self.acquisition:
            self.acquisition = acq
            self._release_shown = None
            self.run_tab.begin(acq.channels, acq.settings, snap.repetition)
            self.message(say.zeroing_message(snap.repetition, snap.repetitions))
        ended = self.acquisition
        if acq is None and ended is not None and self._last_drawn is not ended:
            self._last_drawn = ended  # its last samples and the whole run, not 12 frames old
            self.run_tab.draw(ended, ended.release_index, 0)
        if acq is not None:
            rest = None if snap.progress is None else snap.progress.rest
            self._draw_acquisition(acq, protocol, nominal, snap.repetition, snap.repetitions,
                                   rest)
        self._show_question(snap.question)
        result = None if self.acquisition is None else self.acquisition.result
        self.status.show_lost(say.lost_samples(None if result is None else result.error))
        stage = say.stage_display(snap.stage, snap.repetition, asking=snap.question is not None)
        if stage is not None:
            self.run_tab.show_stage(*stage)
        self.presenter.run_progressed(snap.stage, None if acq is None else acq.phase,
                                      asking=snap.question is not None)
        self._refresh_controls()
        if snap.done:
            self._finish_run(worker)

    def _draw_acquisition(self, acq: Acquisition, protocol: Protocol, nominal: float | None,
                          k: int, n: int, rest: RestCheck | None) -> None:
        rate = acq.channels.rate_hz
        release = acq.release_index
        if release is not None and self._release_shown != release:
            self._release_shown = release
            self.message(say.release_message(k, n, release / rate))
        figures = self.run_tab.draw(acq, release, self._ticks)
        display = say.run_display(acq.phase, k, n, written=figures.written, rate_hz=rate,
                                  zero_index=acq.zero_index, release_index=release,
                                  amplitude_m=figures.amplitude_m, nominal_s=nominal,
                                  settings=acq.settings, band=figures.band, rest=rest,
                                  manual_release=self.run_controls.by_hand)
        self.run_tab.show(display, figures.z1_m)
        self.status.time.setText(display.status_time)
        self.status.samples.setText(display.status_samples)

    def _finish_run(self, worker: RunWorker) -> None:
        self.worker = None
        self.acquisition = None
        self.last_run = worker if worker.summary is not None else None
        outcome = self.presenter.run_finished(worker.summary, worker.error, worker.report)
        if outcome.report is not None:
            self.results_tab.set_report(outcome.report)
        self.message(outcome.message, error=outcome.error)
        if worker.summary is not None and worker.error is None:
            for p in worker.summary.protocols:
                self.results_tab.fill_table2(p.protocol, p.simulated_settling_time_s,
                                             list(p.repetitions), final=True)
            self._compare_with_earlier(worker)
        self.run_tab.finish(outcome, say.overall_tile(worker.summary, worker.error))
        self.checklist_panel.start_anyway.setChecked(False)  # each run is asked afresh
        if self.last_run is not None:
            n = self.last_run.runner.protocols[0].repetitions
            self.results_tab.repeat.offer(n, say.first_to_repeat(n, self.results_tab.results))
        self.tabs.setCurrentIndex(RESULTS_TAB)
        self.status.time.setText("")
        self.bench.stop()
        self._start_monitor()
        self._refresh_controls()

    # -- review -------------------------------------------------------------------------------

    @QtCore.Slot()
    def _ask_recording(self) -> None:
        self.tabs.setCurrentIndex(REVIEW_TAB)
        self.review_tab.ask()

    @QtCore.Slot(int)
    def _tab_shown(self, index: int) -> None:
        if index == HISTORY_TAB:  # the catalogue as it is now (runs add to it)
            self.history_tab.refresh()

    @QtCore.Slot(str)
    def _say_catalogue_failed(self, text: str) -> None:
        self.message(text, error=True)

    def open_recordings(self, paths: list[Path]) -> None:
        """Review ``paths`` overlaid (from the History tab)."""
        self.tabs.setCurrentIndex(REVIEW_TAB)
        self.review_tab.open(paths)

    def _compare_with_earlier(self, worker: RunWorker) -> None:
        """The Results tab's line on the earlier runs of the same protocol and parameters."""
        from app.catalogue.compare import comparison_line, earlier_rows

        assert worker.summary is not None
        p = worker.summary.protocols[0]
        try:
            earlier = earlier_rows(self.catalogue, p.protocol, worker.runner.out_dir)
        except CatalogueError as err:
            self.results_tab.set_earlier(f"No comparison with earlier runs: {err}")
            return
        current = [r.settling_time_s for r in p.repetitions if r.settling_time_s is not None]
        self.results_tab.set_earlier(comparison_line(earlier, current))

    def open_recording(self, path: Path) -> None:
        """Review ``path`` (read and analysed off the GUI thread) in the Review tab."""
        self.tabs.setCurrentIndex(REVIEW_TAB)
        self.review_tab.open([path])

    # -- the timer ----------------------------------------------------------------------------

    @QtCore.Slot()
    def _tick(self) -> None:
        self._ticks += 1
        try:
            if self.worker is not None:
                self._show_run()
            elif self.bench.monitor is not None:
                self._show_monitor()
            self.review_tab.poll()
            if self.calibration_panel.poll():
                self._refresh_controls()
        except Exception as err:  # a display error is logged and shown, never fatal
            self.log.exception("display error")
            self.message(f"display error: {type(err).__name__}: {err}", error=True)

    # -- closing ------------------------------------------------------------------------------

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:  # noqa: N802 (Qt)
        """Ask before aborting a run; remember the settings; shut down."""
        if self.worker is not None:
            answer = QtWidgets.QMessageBox.question(
                self, "A run is in progress",
                "A run is in progress. Abort it (the current recording is kept, marked "
                "aborted) and close?",
                QtWidgets.QMessageBox.StandardButton.Yes | QtWidgets.QMessageBox.StandardButton.No,
                QtWidgets.QMessageBox.StandardButton.No)
            if answer != QtWidgets.QMessageBox.StandardButton.Yes:
                event.ignore()
                return
        protocol = self.protocol_panel.protocol
        self.settings.save(operator=self.operator_panel.operator,
                           protocol=None if protocol is None else Path(protocol.path),
                           out_root=self.options.out_root, geometry=self.saveGeometry())
        self.shutdown()
        event.accept()

    def shutdown(self) -> None:
        """Abort a run (waiting for its files to close), stop the monitor and the timer."""
        self._timer.stop()
        worker = self.worker
        if worker is not None:
            worker.request_stop()
            worker.join(ABORT_WAIT_S)
            if worker.alive:
                self.log.error("the run did not stop within %s s", ABORT_WAIT_S)
            else:
                self.log.info("run aborted on close; report %s", worker.report)
            self.worker = None
        self.bench.stop()
        self._pool.shutdown(wait=False, cancel_futures=True)


def _clears_errors(before: RunState, after: RunState) -> bool:
    """The operator connected, a run started, or a run ended without an error: the status
    bar's error is stale."""
    return ((before is RunState.IDLE and after is RunState.CONNECTED)
            or (after.running and not before.running)
            or after in (RunState.DONE, RunState.ABORTED))
