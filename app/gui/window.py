"""The operator's main window: choose the work, connect, set up, run the repetitions, read the
results, review recordings. Presentation only: the run is ``app.run_setup``'s, in a worker
thread (``app.gui.worker``) that a timer polls; nothing here acquires or analyses by itself.
"""

from __future__ import annotations

import concurrent.futures
import datetime as dt
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from analysis import Parameters, cables
from app.errors import UsageError
from app.gui.calibration_panel import CalibrationPanel
from app.gui.review_tab import ReviewTab
from app.gui.state import RunState, controls
from app.gui.views import (
    MM,
    DecayView,
    LiveValues,
    OverlayPlot,
    PretensionView,
    Z1Gauge,
    fmt,
    shown_path,
)
from app.gui.worker import RunWorker
from app.outputs import claim_default_folder
from app.protocol import Protocol, ProtocolError, load_protocol
from app.run_setup import (
    BenchChoice,
    BenchUnavailableError,
    RunRequest,
    RunSetupError,
    monitor_backend,
    prepare_run,
)
from app.runner import MAX_NOTE_CHARS, MAX_OPERATOR_CHARS, RepetitionResult, RunnerStage, Verdict
from daq.acquisition import Acquisition, Phase
from daq.channels import ChannelMap
from daq.errors import DaqError
from daq.monitor import Monitor
from daq.simulated import SimulatedBench

TICK_MS = 40
"""Display refresh (25 Hz); the whole-run overview is redrawn every OVERVIEW_TICKS ticks."""
OVERVIEW_TICKS = 12
DETAIL_S = 10.0
HOLD_TOLERANCE = 0.1
"""The z1 gauge is green within this fraction of the release displacement."""
ABORT_WAIT_S = 30.0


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


@dataclass
class ProtocolEntry:
    path: Path
    protocol: Protocol | None
    error: str = ""


def _group(title: str) -> tuple[QtWidgets.QGroupBox, QtWidgets.QVBoxLayout]:
    box = QtWidgets.QGroupBox(title)
    return box, QtWidgets.QVBoxLayout(box)


def _label(text: str = "", *, wrap: bool = True, name: str = "") -> QtWidgets.QLabel:
    label = QtWidgets.QLabel(text)
    label.setWordWrap(wrap)
    label.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
    if name:
        label.setObjectName(name)
    return label


def _button(text: str, name: str, slot) -> QtWidgets.QPushButton:
    button = QtWidgets.QPushButton(text)
    button.setObjectName(name)
    button.clicked.connect(slot)
    return button


class MainWindow(QtWidgets.QMainWindow):
    """See the module docstring; ``state`` decides which controls are enabled."""

    def __init__(self, options: GuiOptions, log: logging.Logger):
        super().__init__()
        self.options = options
        self.log = log
        self.state = RunState.IDLE
        self.entries: list[ProtocolEntry] = []
        self.protocol: Protocol | None = None  # the chosen protocol with the operator's changes
        self.monitor: Monitor | None = None
        self.worker: RunWorker | None = None
        self.results: list[RepetitionResult] = []
        self.report_path: Path | None = None
        self._acq: Acquisition | None = None
        self._release_shown: int | None = None
        self._cursor = 0
        self._ticks = 0
        self._aborting = False
        # one thread for the window's short jobs off the GUI thread: a recording's review, a
        # calibration measurement
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="window-job")
        self.setWindowTitle("cdpr-bench: release tests")
        self._build()
        self._load_protocols(options.protocol)
        self._timer = QtCore.QTimer(self)
        self._timer.setInterval(TICK_MS)
        self._timer.timeout.connect(self._tick)
        self._timer.start()
        self._set_state(RunState.IDLE)
        if options.open_file is not None:
            self.open_recording(options.open_file)

    # -- layout -------------------------------------------------------------------------------

    def _build(self) -> None:
        self.resize(1500, 940)
        menu = self.menuBar().addMenu("&File")
        self.open_protocol_action = menu.addAction("Open &protocol…", self._ask_protocol)
        self.open_protocol_action.setShortcut(QtGui.QKeySequence("Ctrl+P"))
        self.open_recording_action = menu.addAction("&Open recording…", self._ask_recording)
        self.open_recording_action.setShortcut(QtGui.QKeySequence.StandardKey.Open)
        menu.addSeparator()
        quit_action = menu.addAction("&Quit", self.close)
        quit_action.setShortcut(QtGui.QKeySequence.StandardKey.Quit)

        left = QtWidgets.QWidget()
        column = QtWidgets.QVBoxLayout(left)
        column.addWidget(self._build_protocol())
        column.addWidget(self._build_operator())
        column.addWidget(self._build_bench())
        self.calibration_panel = CalibrationPanel(
            self._pool, self.options.choice, self.options.bench_path, self.options.channels,
            message=self.message, pause=self._pause_for_calibration, resume=self._start_monitor,
            on_saved=self._channels_saved)
        column.addWidget(self.calibration_panel)
        column.addWidget(self._build_run_controls())
        column.addStretch(1)
        scroll = QtWidgets.QScrollArea()
        scroll.setWidget(left)
        scroll.setWidgetResizable(True)
        scroll.setMinimumWidth(400)
        scroll.setMaximumWidth(460)

        self.tabs = QtWidgets.QTabWidget()
        self.tabs.addTab(self._build_setup_tab(), "Set-up")
        self.tabs.addTab(self._build_run_tab(), "Run")
        self.tabs.addTab(self._build_results_tab(), "Results")
        self.review_tab = ReviewTab(self._pool, self.options.out_root, self.message)
        self.tabs.addTab(self.review_tab, "Review")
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
        splitter.addWidget(scroll)
        splitter.addWidget(right)
        splitter.setStretchFactor(1, 1)
        self.setCentralWidget(splitter)

        bar = self.statusBar()
        self.status_state = QtWidgets.QLabel()
        self.status_time = QtWidgets.QLabel()
        self.status_samples = QtWidgets.QLabel()
        self.status_lost = QtWidgets.QLabel("lost samples: 0")
        for w in (self.status_state, self.status_time, self.status_samples, self.status_lost):
            w.setMinimumWidth(150)
            bar.addPermanentWidget(w)
        bar.addPermanentWidget(QtWidgets.QLabel(f"log: {self.options.log_path}"))

    def _build_protocol(self) -> QtWidgets.QWidget:
        box, layout = _group("1. Protocol")
        row = QtWidgets.QHBoxLayout()
        self.protocol_combo = QtWidgets.QComboBox()
        self.protocol_combo.setObjectName("protocol_combo")
        self.protocol_combo.currentIndexChanged.connect(self._select_protocol)
        row.addWidget(self.protocol_combo, 1)
        self.protocol_open = _button("Open…", "open_protocol", self._ask_protocol)
        row.addWidget(self.protocol_open)
        layout.addLayout(row)
        self.protocol_info = _label(name="protocol_info")
        layout.addWidget(self.protocol_info)
        self.parameters_label = _label(name="parameters")
        self.parameters_label.setStyleSheet("color: #444;")
        layout.addWidget(self.parameters_label)
        self.adjust_form = QtWidgets.QFormLayout()
        layout.addLayout(self.adjust_form)
        self.adjust_error = _label(name="adjust_error")
        self.adjust_error.setStyleSheet("color: #b00000;")
        layout.addWidget(self.adjust_error)
        self.adjust_edits: dict[str, QtWidgets.QLineEdit] = {}
        return box

    def _build_operator(self) -> QtWidgets.QWidget:
        box = QtWidgets.QGroupBox("Operator")
        form = QtWidgets.QFormLayout(box)
        self.operator_edit = QtWidgets.QLineEdit()
        self.operator_edit.setObjectName("operator")
        self.operator_edit.setMaxLength(MAX_OPERATOR_CHARS)
        self.operator_edit.setPlaceholderText("your name (saved in every recording)")
        self.note_edit = QtWidgets.QLineEdit()
        self.note_edit.setObjectName("note")
        self.note_edit.setMaxLength(MAX_NOTE_CHARS)
        self.note_edit.setPlaceholderText("a note on this run (saved likewise)")
        form.addRow("name", self.operator_edit)
        form.addRow("note", self.note_edit)
        return box

    def _build_bench(self) -> QtWidgets.QWidget:
        box, layout = _group("2. Bench")
        c = self.options.choice
        if c is None:
            what = ("none, review only (start with --simulated-hardware or --backend ni to "
                    "run tests)")
        elif c.simulated:
            speed = "max" if c.speed == float("inf") else f"x{c.speed:g}"
            what = f"simulated bench (decay at speed {speed}; seed {c.seed})"
        else:
            what = "NI-DAQmx" + (f" via gRPC {c.ni_grpc}" if c.ni_grpc else " (local driver)")
        layout.addWidget(_label(f"backend: {what}; channel map "
                                f"{shown_path(self.options.channels.source)}"))
        row = QtWidgets.QHBoxLayout()
        self.connect_button = _button("Connect", "connect", self.connect_bench)
        self.disconnect_button = _button("Disconnect", "disconnect", self.disconnect_bench)
        self.zero_button = _button("Zero lasers", "zero", self.zero_lasers)
        for b in (self.connect_button, self.disconnect_button, self.zero_button):
            row.addWidget(b)
        layout.addLayout(row)
        self.devices_label = _label("not connected", name="devices")
        layout.addWidget(self.devices_label)
        return box

    def _build_run_controls(self) -> QtWidgets.QWidget:
        box, layout = _group("3. Run")
        self.manual_release = QtWidgets.QCheckBox("release with the Release button")
        self.manual_release.setObjectName("manual_release")
        self.manual_release.setToolTip(
            "simulated bench: the operator holds until you press Release (the hold runs in "
            "real time); unchecked, the simulated operator lets go after the protocol's hold")
        self.manual_release.setVisible(self._simulated)
        layout.addWidget(self.manual_release)
        row = QtWidgets.QHBoxLayout()
        self.start_button = _button("Start", "start", self.start_run)
        self.start_button.setToolTip("zero, then wait for the displacement and the release, "
                                     "for each repetition of the protocol")
        self.release_button = _button("Release", "release", self.release)
        self.abort_button = _button("Abort", "abort", self.abort_run)
        self.abort_button.setShortcut(QtGui.QKeySequence("Ctrl+."))
        for b in (self.start_button, self.release_button, self.abort_button):
            row.addWidget(b)
        layout.addLayout(row)
        self.out_label = _label(f"recordings go to a new folder in {self.options.out_root}",
                                name="out_label")
        layout.addWidget(self.out_label)
        return box

    def _build_setup_tab(self) -> QtWidgets.QWidget:
        page = QtWidgets.QWidget()
        layout = QtWidgets.QHBoxLayout(page)
        values_box, values_layout = _group(
            "Live values (lasers from their last zero; load cells as read)")
        self.live_values = LiveValues()
        values_layout.addWidget(self.live_values)
        layout.addWidget(values_box, 1)
        pre_box, pre_layout = _group("Pretension: adjust the tensioners until all four are green")
        self.pretension = PretensionView()
        pre_layout.addWidget(self.pretension)
        pre_layout.addStretch(1)
        layout.addWidget(pre_box, 1)
        return page

    def _build_run_tab(self) -> QtWidgets.QWidget:
        page = QtWidgets.QWidget()
        layout = QtWidgets.QVBoxLayout(page)
        self.guidance = _label("Choose a protocol, connect, then Start.", name="guidance")
        font = self.guidance.font()
        font.setPointSize(font.pointSize() + 4)
        font.setBold(True)
        self.guidance.setFont(font)
        layout.addWidget(self.guidance)
        self.gauge = Z1Gauge()
        self.gauge.setObjectName("gauge")
        layout.addWidget(self.gauge)
        info = QtWidgets.QHBoxLayout()
        self.run_labels: dict[str, QtWidgets.QLabel] = {}
        for key in ("repetition", "elapsed", "since_release", "amplitude", "expected"):
            label = _label("", wrap=False, name=f"run_{key}")
            self.run_labels[key] = label
            info.addWidget(label)
        info.addStretch(1)
        layout.addLayout(info)
        self.duration_bar = QtWidgets.QProgressBar()
        self.duration_bar.setObjectName("duration_bar")
        self.duration_bar.setRange(0, 1000)
        self.duration_bar.setFormat("decay recorded: 0 s of at most —")
        layout.addWidget(self.duration_bar)
        self.decay_view = DecayView(DETAIL_S)
        layout.addWidget(self.decay_view, 1)
        return page

    def _build_results_tab(self) -> QtWidgets.QWidget:
        page = QtWidgets.QWidget()
        layout = QtWidgets.QGridLayout(page)
        self.table2 = QtWidgets.QTableWidget(0, 1)
        self.table2.setObjectName("table2")
        self.table2.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table2.setMaximumWidth(260)
        t2_box, t2_layout = _group("Settling times (s), like Table 2")
        t2_box.setMaximumWidth(300)
        t2_layout.addWidget(self.table2)
        layout.addWidget(t2_box, 0, 0)
        self.rep_table = QtWidgets.QTableWidget(0, 7)
        self.rep_table.setObjectName("repetitions")
        self.rep_table.setHorizontalHeaderLabels(
            ["test", "settling (s)", "simulated (s)", "RMS residual (mm)", "verdict", "why",
             "recording"])
        self.rep_table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.rep_table.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        # "why" takes the room left (elided, whole in its tooltip): the recording stays in view
        self.rep_table.horizontalHeader().setSectionResizeMode(
            5, QtWidgets.QHeaderView.ResizeMode.Stretch)
        self.rep_table.itemSelectionChanged.connect(self._show_selected_repetition)
        rep_box, rep_layout = _group("Repetitions (select one to see its decay)")
        rep_layout.addWidget(self.rep_table)
        report_row = QtWidgets.QHBoxLayout()
        self.report_label = _label("report: none yet", name="report_label")
        self.open_report_button = _button("Open report", "open_report", self.open_report)
        self.open_report_button.setEnabled(False)
        report_row.addWidget(self.report_label, 1)
        report_row.addWidget(self.open_report_button)
        rep_layout.addLayout(report_row)
        layout.addWidget(rep_box, 0, 1)
        self.result_plot = OverlayPlot("measured decay over the simulation from its release")
        layout.addWidget(self.result_plot, 1, 0, 1, 2)
        layout.setRowStretch(1, 2)
        layout.setColumnStretch(1, 1)
        return page

    @property
    def _simulated(self) -> bool:
        return self.options.choice is not None and self.options.choice.simulated

    # -- messages -----------------------------------------------------------------------------

    def message(self, text: str, *, error: bool = False) -> None:
        """One line in the window's message list, the status bar and the log file."""
        stamp = dt.datetime.now().strftime("%H:%M:%S")
        line = f"{stamp}  {'ERROR: ' if error else ''}{text}"
        self.messages.appendPlainText(line)
        if error:  # the status bar keeps the last error in view a while; the list keeps all
            self.statusBar().showMessage(f"error: {text}", 30000)
        (self.log.error if error else self.log.info)(text)

    # -- state --------------------------------------------------------------------------------

    def _set_state(self, state: RunState) -> None:
        if state is not self.state:
            self.log.info("state %s -> %s", self.state.value, state.value)
        self.state = state
        self._refresh_controls()

    def _holding(self) -> bool:
        acq = self._acq
        return acq is not None and acq.phase is Phase.ARMED

    def _refresh_controls(self) -> None:
        c = controls(self.state, manual_release=self.manual_release.isChecked(),
                     holding=self._holding(), protocol_ok=self.protocol is not None)
        free = not self.calibration_panel.busy  # a calibration measurement has the hardware
        for widget in (self.protocol_combo, self.protocol_open, self.operator_edit,
                       self.note_edit, self.manual_release, *self.adjust_edits.values()):
            widget.setEnabled(c.choose_work and free)
        self.open_protocol_action.setEnabled(c.choose_work and free)
        self.connect_button.setEnabled(c.connect and self.protocol is not None
                                       and self.options.choice is not None)
        self.disconnect_button.setEnabled(c.disconnect and free)
        self.zero_button.setEnabled(c.zero and free)
        self.calibration_panel.set_allowed(c.calibrate)
        self.start_button.setEnabled(c.start and free)
        self.release_button.setEnabled(c.release)
        self.abort_button.setEnabled(c.abort and not self._aborting)
        self.review_tab.open_button.setEnabled(c.open_recording)
        self.open_recording_action.setEnabled(c.open_recording)
        self.status_state.setText(f"state: {self.state.value}")

    # -- protocols ----------------------------------------------------------------------------

    def _load_protocols(self, chosen: Path | None) -> None:
        folder = self.options.protocols_dir
        paths = sorted(folder.glob("*.toml")) if folder.is_dir() else []
        if not paths:
            self.message(f"no protocol files in {folder}", error=True)
        for path in paths:
            self._add_entry(path)
        if chosen is not None and self.load_protocol_file(chosen):
            return
        if self.entries:  # the default; a refused --protocol stays named in red above the form
            refused = self.protocol_info.text() if chosen is not None else ""
            names = [e.path.stem for e in self.entries]
            index = names.index("tmd") if "tmd" in names else 0
            if index == self.protocol_combo.currentIndex():
                self._select_protocol(index)
            self.protocol_combo.setCurrentIndex(index)
            self.adjust_error.setText(refused)

    def _add_entry(self, path: Path) -> int:
        try:
            entry = ProtocolEntry(path, load_protocol(path))
        except ProtocolError as err:
            entry = ProtocolEntry(path, None, str(err))
        self.entries.append(entry)
        label = path.stem if entry.protocol else f"{path.stem} (invalid)"
        self.protocol_combo.blockSignals(True)
        self.protocol_combo.addItem(label, str(path))
        self.protocol_combo.blockSignals(False)
        return len(self.entries) - 1

    def load_protocol_file(self, path: Path) -> bool:
        """Add and select a protocol file; a bad one is refused with its reason."""
        try:
            load_protocol(path)
        except ProtocolError as err:
            self.message(f"protocol refused: {err}", error=True)
            self.protocol_info.setText(f"<b>refused</b>: {err}")
            return False
        known = [e.path.resolve() for e in self.entries]
        index = known.index(path.resolve()) if path.resolve() in known else self._add_entry(path)
        if index == self.protocol_combo.currentIndex():
            self._select_protocol(index)
        self.protocol_combo.setCurrentIndex(index)
        return True

    @QtCore.Slot()
    def _ask_protocol(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "Open a protocol", str(self.options.protocols_dir), "Protocols (*.toml)")
        if path:
            self.load_protocol_file(Path(path))

    @QtCore.Slot(int)
    def _select_protocol(self, index: int) -> None:
        if not 0 <= index < len(self.entries):
            return
        entry = self.entries[index]
        for edit in self.adjust_edits.values():
            edit.deleteLater()
        while self.adjust_form.rowCount():
            self.adjust_form.removeRow(0)
        self.adjust_edits = {}
        self.adjust_error.setText("")
        self.protocol = entry.protocol
        if entry.protocol is None:
            self.protocol_info.setText(f"<b>invalid protocol</b>: {entry.error}")
            self.parameters_label.setText("")
            self.message(f"protocol {entry.path.name} is invalid: {entry.error}", error=True)
        else:
            p = entry.protocol
            self._describe(p)
            for adj in p.adjustable:
                edit = QtWidgets.QLineEdit(f"{getattr(p.parameters, adj.name):g}")
                edit.setObjectName(f"adjust_{adj.name}")
                edit.setToolTip(f"{Parameters.description(adj.name)}; allowed "
                                f"[{adj.minimum:g}, {adj.maximum:g}] {Parameters.unit(adj.name)}")
                edit.editingFinished.connect(self._apply_adjustments)
                self.adjust_edits[adj.name] = edit
                self.adjust_form.addRow(
                    f"{adj.name} ({Parameters.unit(adj.name)}), "
                    f"[{adj.minimum:g}, {adj.maximum:g}]", edit)
            self._update_targets()
            self._reset_results()
            if self.monitor is not None and not self.state.running:
                self._stop_monitor()
                self.connect_bench()
        self._refresh_controls()

    def _describe(self, p: Protocol) -> None:
        r = p.release
        self.protocol_info.setText(
            f"<b>{p.title}</b><br>{p.description}<br>model <b>{p.model.value}</b>; "
            f"{p.repetitions} repetitions; release from {r.displacement_m * MM:+.1f} mm, "
            f"band {r.band:.0%}, at most {r.max_duration_s:g} s, stop {r.settle_margin_s:g} s "
            f"after settling<br>acceptance: {p.acceptance.describe()}<br>"
            f"<span style='color:#666'>{shown_path(p.path)}</span>")
        adjustable = {a.name for a in p.adjustable}
        values = ", ".join(f"{name} = {value:g} {Parameters.unit(name)}"
                           for name, value in p.parameters.as_dict().items()
                           if name not in adjustable)
        self.parameters_label.setText(f"fixed parameters: {values}")

    def _reload_protocol(self) -> None:
        """Read the chosen protocol's file again (it changed on disk) and show it."""
        index = self.protocol_combo.currentIndex()
        path = self.entries[index].path
        try:
            self.entries[index] = ProtocolEntry(path, load_protocol(path))
        except ProtocolError as err:
            self.entries[index] = ProtocolEntry(path, None, str(err))
        self._select_protocol(index)

    def _base_protocol(self) -> Protocol | None:
        entry = self.entries[self.protocol_combo.currentIndex()] if self.entries else None
        return entry.protocol if entry else None

    @QtCore.Slot()
    def _apply_adjustments(self) -> bool:
        """Check the adjustable fields at once; a bad entry is refused (reverted) with the
        reason. True when every field was accepted."""
        base = self._base_protocol()
        if base is None or self.protocol is None:
            return False
        accepted = True
        for name, edit in self.adjust_edits.items():
            current = getattr(self.protocol.parameters, name)
            text = edit.text().strip()
            try:
                if float(text) == current:
                    continue
            except ValueError:
                pass
            others = [f"{n}={getattr(self.protocol.parameters, n)!r}"
                      for n in self.adjust_edits if n != name]
            try:
                adjusted = base.with_adjustments([*others, f"{name}={text}"])
            except ProtocolError as err:
                reason = str(err).removeprefix(f"{base.path}: ")
                self.adjust_error.setText(f"{name} = {text!r} refused: {reason}")
                self.message(f"{name} = {text!r} refused: {reason}", error=True)
                edit.setText(f"{current:g}")
                accepted = False
                continue
            self.protocol = adjusted
            self.adjust_error.setText("")
            self.message(f"{name} set to {getattr(adjusted.parameters, name):g} "
                         f"{Parameters.unit(name)}")
            self._update_targets()
        return accepted

    def _update_targets(self) -> None:
        assert self.protocol is not None
        p = self.protocol.parameters
        targets = cables.corner_tensions(0.0, 0.0, p.k_c, p.b_c, p.T_w, p.l_o, p.f_pt)
        self.pretension.set_targets(
            targets, f"targets at rest from the protocol's parameters: upper corners "
            f"2 (f_pt + T_w) = {targets[0]:.2f} N, lower 2 f_pt = {targets[2]:.2f} N (each "
            "load cell carries two of the eight cable segments)")
        displacement = self.protocol.release.displacement_m
        self.gauge.set_target(displacement, HOLD_TOLERANCE * displacement)

    def _run_channels(self, protocol: Protocol) -> ChannelMap:
        channels = self.options.channels
        return channels.without(*[c for c in channels.names if c not in protocol.required_sensors])

    # -- the bench ----------------------------------------------------------------------------

    @QtCore.Slot()
    def connect_bench(self) -> None:
        if self._start_monitor():
            self._set_state(RunState.CONNECTED)

    def _start_monitor(self) -> bool:
        if self.protocol is None or self.monitor is not None or self.options.choice is None:
            return False
        try:
            channels = self._run_channels(self.protocol)
            backend = monitor_backend(self.options.choice, self.protocol)
            self.monitor = Monitor(backend, channels)
        except (DaqError, ValueError) as err:
            self.message(f"cannot connect: {err}", error=True)
            return False
        self.live_values.set_channels(channels)
        self.monitor.start()
        self.devices_label.setText("connecting…")
        self.message("connecting to the bench")
        return True

    @QtCore.Slot()
    def disconnect_bench(self) -> None:
        self._stop_monitor()
        self.devices_label.setText("not connected")
        self.live_values.show_values(None)
        self.pretension.show_tensions(None)
        self.message("disconnected")
        self._set_state(RunState.IDLE)

    def _stop_monitor(self) -> None:
        if self.monitor is not None:
            self.monitor.stop()
            self.monitor = None

    @QtCore.Slot()
    def zero_lasers(self) -> None:
        if self.monitor is None:
            return
        try:
            offsets = self.monitor.zero()
        except ValueError as err:
            self.message(f"zero refused: {err}", error=True)
            return
        lasers = ", ".join(f"{name} {value * MM:+.3f} mm" for name, value in offsets.items()
                           if name in ("z1", "z2"))
        self.message(f"lasers zeroed (offsets {lasers}); each repetition zeroes again at rest")

    def _show_monitor(self) -> None:
        m = self.monitor
        if m is None:
            return
        if m.device is not None and self.devices_label.text() == "connecting…":
            devices = ", ".join(f"{k}: {v}" for k, v in m.device.devices.items())
            self.devices_label.setText(f"{m.device.backend}: {devices}\n"
                                       f"{m.device.synchronisation}")
            self.message(f"connected: {devices}")
        if not m.running:
            why = m.error or "the monitor stopped"
            self.message(f"bench: {why}. Check the bench and its connection, then press "
                         "Connect again.", error=True)
            self.monitor = None
            self.devices_label.setText(f"not connected: {why}")
            self._set_state(RunState.IDLE)
            return
        n = max(1, int(0.1 * m.channels.rate_hz))
        first, data = m.latest(n)
        values = data.mean(axis=1) if data.shape[1] else None
        self.live_values.show_values(values)
        self.status_samples.setText(f"monitor: {first + data.shape[1]} samples")
        tensions = None
        if values is not None and all(f"tension_{k}" in m.channels for k in range(1, 5)):
            tensions = np.array([values[m.channels.index(f"tension_{k}")] for k in range(1, 5)])
        self.pretension.show_tensions(tensions)
        if values is not None:
            self.gauge.show_z1(float(values[m.channels.index("z1")]))

    def _pause_for_calibration(self) -> None:
        self._stop_monitor()
        QtCore.QTimer.singleShot(0, self._refresh_controls)  # once the measurement is under way

    def _channels_saved(self, channels: ChannelMap) -> None:
        """A calibration was written: the bench file's channel map from now on."""
        self.options = replace(self.options, channels=channels)

    # -- the run ------------------------------------------------------------------------------

    def _assignments(self, protocol: Protocol) -> list[str]:
        """The operator's changes to the chosen protocol, as ``run --set`` takes them."""
        base = self._base_protocol()
        assert base is not None
        return [f"{a.name}={getattr(protocol.parameters, a.name)!r}" for a in protocol.adjustable
                if getattr(protocol.parameters, a.name) != getattr(base.parameters, a.name)]

    def _run_request(self, protocol: Protocol) -> RunRequest:
        """What ``cdpr-bench run`` would be given for the chosen protocol and the fields."""
        assert self.options.choice is not None
        choice = replace(self.options.choice,
                         manual_release=self._simulated and self.manual_release.isChecked())
        return RunRequest(protocols=(Path(protocol.path),), choice=choice,
                          assignments=self._assignments(protocol),
                          bench=self.options.bench_path,
                          bench_variability=self.options.bench_variability,
                          shunt_check=self.options.shunt_check,
                          operator=self.operator_edit.text().strip(),
                          note=self.note_edit.text().strip())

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

    @QtCore.Slot()
    def start_run(self) -> None:
        """Set the run up as ``cdpr-bench run`` does (``app.run_setup.prepare_run``), then start
        it in the worker thread."""
        if self.protocol is None or self.state.running or not self.state.connected:
            return
        if not self._apply_adjustments():
            self.message("not started: correct the refused value first", error=True)
            return
        protocol = self.protocol
        self._stop_monitor()  # the probe and the run need the hardware
        try:
            prepared = prepare_run(self._run_request(protocol))
        except (RunSetupError, BenchUnavailableError) as err:
            self.message(f"not started: {err}", error=True)
            self._start_monitor()
            return
        if prepared.protocols[0].sha256 != protocol.sha256:
            self._reload_protocol()
            self.message(f"not started: {shown_path(protocol.path)} changed since it was "
                         "chosen and is read again: check it, then Start", error=True)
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
        self.worker = RunWorker(prepared, out)
        self._reset_results()
        self.status_lost.setText("lost samples: 0")
        self.status_lost.setStyleSheet("")
        self.out_label.setText(f"recordings: {out}")
        self._acq = None
        self._aborting = False
        self.devices_label.setText("in use by the run (read again when it ends)")
        self.worker.start()
        self.message(f"run started: {protocol.name}, {protocol.repetitions} repetitions -> {out}")
        self.tabs.setCurrentIndex(1)
        self._set_state(RunState.ARMED)

    @QtCore.Slot()
    def release(self) -> None:
        acq = self._acq
        if acq is not None and isinstance(acq.backend, SimulatedBench):
            acq.backend.release()
            self.message("released")

    @QtCore.Slot()
    def abort_run(self) -> None:
        if self.worker is None or not self.state.running:
            return
        self._aborting = True
        self.worker.request_stop()
        self.message("abort requested: the current recording is closed as aborted")
        self._refresh_controls()

    def _show_run(self) -> None:
        worker = self.worker
        assert worker is not None
        snap = worker.poll()
        for rep in snap.finished:
            self._add_result(rep)
            protocol = worker.runner.protocols[0]
            self._fill_table2(protocol, worker.runner.nominal_settling_time_s.get(protocol.name),
                              self.results, final=False)
        acq = snap.acquisition
        protocol = worker.runner.protocols[0]
        if acq is not None and acq is not self._acq:
            self._acq = acq
            self._cursor = 0
            self._release_shown = None
            r = protocol.release
            max_samples = int((r.release_timeout_s + r.max_duration_s + 10) * acq.channels.rate_hz)
            self.decay_view.reset(acq.channels, max_samples, r.band * r.displacement_m)
            self.message(f"repetition {snap.repetition}/{snap.repetitions}: zeroing")
        if acq is not None:
            self._draw_acquisition(acq, protocol, snap.repetition, snap.repetitions)
        if self._acq is not None:
            self._show_lost(self._acq)
        if snap.stage is RunnerStage.ANALYSING:
            self.guidance.setText(f"Analysing repetition {snap.repetition}…")
            self._set_state(RunState.ANALYSING)
        elif acq is not None and acq.phase is not Phase.DONE:
            self._set_state(RunState.RECORDING if acq.phase is Phase.DECAY else RunState.ARMED)
        else:
            self._refresh_controls()
        if snap.done:
            self._finish_run(worker)

    def _draw_acquisition(self, acq: Acquisition, protocol: Protocol, k: int, n: int) -> None:
        rate = acq.channels.rate_hz
        offsets = acq.zero_offsets
        zero = np.array([offsets.get(name, 0.0) for name in acq.channels.names])[:, None]
        first, data = acq.live.since(self._cursor)
        if data.shape[1]:
            self.decay_view.add(first, data - zero)
            self._cursor = first + data.shape[1]
        release = acq.release_index
        if release is not None and self._release_shown != release:
            self._release_shown = release
            self.message(f"repetition {k}/{n}: release detected at {release / rate:.2f} s "
                         "(the decay is recorded)")
        self.decay_view.set_release(release)
        if self._ticks % OVERVIEW_TICKS == 0:
            self.decay_view.draw_overview()
        first, recent = acq.live.latest(int(DETAIL_S * rate))
        recent = recent - zero
        self.decay_view.draw_detail(recent, tensions=self._ticks % 2 == 0)
        z1_row = acq.channels.index("z1")
        written = first + recent.shape[1]
        z1_now = float(recent[z1_row, -int(0.05 * rate):].mean()) if recent.shape[1] else None
        amplitude = (float(np.max(np.abs(recent[z1_row, -int(rate):])))
                     if recent.shape[1] else 0.0)
        r = protocol.release
        phase = acq.phase
        hold = f"{r.displacement_m * MM:+.0f} mm"
        manual = self.manual_release.isChecked() and self._simulated
        guidance = {
            Phase.STARTING: "Starting the acquisition…",
            Phase.ZEROING: "Zeroing: keep the end effector at rest.",
            Phase.WAITING: f"Displace the end effector (and the damper mass) to {hold} and hold.",
            Phase.ARMED: (f"Holding at {hold}: press Release to let go."
                          if manual else f"Holding at {hold}: release when steady."),
            Phase.DECAY: "Released: recording the free decay. Hands off the bench.",
            Phase.DONE: "Repetition recorded.",
        }[phase]
        self.guidance.setText(f"Repetition {k}/{n}: {guidance}")
        self.gauge.show_z1(z1_now, holding=phase in (Phase.WAITING, Phase.ARMED))
        since = None if release is None else (written - release) / rate
        nominal = self.worker.runner.nominal_settling_time_s.get(protocol.name) if (
            self.worker) else None
        labels = self.run_labels
        labels["repetition"].setText(f"repetition {k}/{n}")
        labels["elapsed"].setText(f"elapsed {written / rate:.1f} s")
        labels["since_release"].setText("since release —" if since is None
                                        else f"since release {since:.1f} s")
        labels["amplitude"].setText(f"amplitude {amplitude * MM:.3f} mm (last 1 s)")
        if nominal is None:
            labels["expected"].setText("expected settling: —")
        else:
            left = "" if since is None else f", about {max(0.0, nominal - since):.0f} s to go"
            labels["expected"].setText(f"expected settling (model) {nominal:.0f} s{left}")
        decayed = since or 0.0
        self.duration_bar.setValue(int(min(1.0, decayed / r.max_duration_s) * 1000))
        self.duration_bar.setFormat(f"decay recorded: {decayed:.0f} s of at most "
                                    f"{r.max_duration_s:g} s")
        remaining = r.max_duration_s - decayed
        self.status_time.setText(f"elapsed {written / rate:.0f} s, remaining ≤ {remaining:.0f} s")
        self.status_samples.setText(f"recorded: {written} samples")

    def _show_lost(self, acq: Acquisition) -> None:
        """Lost samples: none unless the acquisition ended on a gap or an overflow (it stops
        there: the samples after the fault are not recorded)."""
        result = acq.result
        error = result.error if result is not None else None
        if error is not None and error.kind in ("gap", "overflow"):
            self.status_lost.setText(f"lost samples: from sample {error.sample_index} "
                                     f"({error.kind})")
            self.status_lost.setStyleSheet("color: #b00000;")

    def _finish_run(self, worker: RunWorker) -> None:
        self.worker = None
        self._acq = None
        self._aborting = False
        summary = worker.summary
        if worker.error is not None or summary is None:
            self.message(f"the run failed: {type(worker.error).__name__}: {worker.error}",
                         error=True)
            state = RunState.FAILED
        else:
            self.report_path = worker.report
            self.report_label.setText(f"report: {worker.report}")
            self.open_report_button.setEnabled(True)
            verdicts = [r.verdict for p in summary.protocols for r in p.repetitions]
            if summary.aborted:
                state = RunState.ABORTED
            elif Verdict.ERROR in verdicts:
                state = RunState.FAILED
            else:
                state = RunState.DONE
            passed = "all passed" if summary.all_passed else "not all passed"
            errors = [r for p in summary.protocols for r in p.repetitions
                      if r.verdict is Verdict.ERROR]
            if summary.aborted:
                passed = "stopped by the operator; the recordings so far are kept"
            elif errors:  # what went wrong and what to do next, not only "not all passed"
                passed = (f"{len(errors)} of {len(verdicts)} repetitions ended in an error "
                          f"(first: {'; '.join(errors[0].reasons)}); check the bench, then "
                          "Start again")
            self.message(f"run {state.value}: {passed}; report {worker.report}",
                         error=state is RunState.FAILED)
            for p in summary.protocols:  # one protocol per run in the window
                self._fill_table2(p.protocol, p.simulated_settling_time_s, list(p.repetitions),
                                  final=True)
        self.guidance.setText(f"Run {state.value}. See Results; Start runs the protocol again.")
        self.tabs.setCurrentIndex(2)
        self.status_time.setText("")
        self.run_labels["expected"].setText("")  # no "about N s to go" once the run is over
        self._stop_monitor()
        self._start_monitor()
        self._set_state(state)

    # -- results ------------------------------------------------------------------------------

    def _reset_results(self) -> None:
        self.results = []
        self.rep_table.setRowCount(0)
        self.table2.setRowCount(0)
        self.result_plot.clear_decay()

    def _add_result(self, rep: RepetitionResult) -> None:
        self.results.append(rep)
        row = self.rep_table.rowCount()
        self.rep_table.insertRow(row)
        rms = None if rep.rms_residual_m is None else rep.rms_residual_m * MM
        cells = [str(rep.index), fmt(rep.settling_time_s), fmt(rep.simulated_settling_time_s),
                 fmt(rms, 3), rep.verdict.value, "; ".join(rep.reasons), Path(rep.path).name]
        for col, text in enumerate(cells):
            item = QtWidgets.QTableWidgetItem(text)
            item.setToolTip(rep.path if col == 6 else text)
            if col == 4 and rep.verdict is not Verdict.PASS:
                item.setBackground(QtGui.QColor("#ffb3b3" if rep.verdict is Verdict.ERROR
                                                else "#ffe4a8"))
            self.rep_table.setItem(row, col, item)
        for col in (0, 1, 2, 3, 4, 6):
            self.rep_table.resizeColumnToContents(col)
        self.message(f"repetition {rep.index}: {rep.verdict.value}: {'; '.join(rep.reasons)} "
                     f"-> {rep.path}", error=rep.verdict is Verdict.ERROR)
        self.rep_table.selectRow(row)

    def _fill_table2(self, protocol: Protocol, simulated_s: float | None,
                     repetitions: list[RepetitionResult], *, final: bool) -> None:
        """The Table 2-like column of the protocol: simulated, then each test (filled as the
        repetitions finish; ``final``: the ones not run say so)."""
        self.table2.setColumnCount(1)
        self.table2.setHorizontalHeaderLabels([protocol.name])
        n = protocol.repetitions
        self.table2.setRowCount(n + 1)
        self.table2.setVerticalHeaderLabels(["Simulated", *[f"Test {k}" for k in range(1, n + 1)]])
        self.table2.setItem(0, 0, QtWidgets.QTableWidgetItem(fmt(simulated_s)))
        for k in range(1, n + 1):
            rep = next((r for r in repetitions if r.index == k), None)
            text = ("not run" if final else "") if rep is None else (
                rep.verdict.value if rep.settling_time_s is None else fmt(rep.settling_time_s))
            self.table2.setItem(k, 0, QtWidgets.QTableWidgetItem(text))

    @QtCore.Slot()
    def _show_selected_repetition(self) -> None:
        rows = {i.row() for i in self.rep_table.selectedItems()}
        if len(rows) != 1 or min(rows) >= len(self.results):
            return
        rep = self.results[min(rows)]
        if rep.decay is None:
            self.result_plot.clear_decay()
            self.result_plot.set_title(f"test {rep.index}: {rep.verdict.value}, no decay "
                                       "recorded")
            return
        d = rep.decay
        band = None if rep.release_displacement_m is None else (
            self._band_of(rep) * abs(rep.release_displacement_m))
        self.result_plot.show_decay(d.t, d.z1 - d.z_eq, None if d.z2 is None else d.z2 - d.z_eq,
                                    rep.simulated_z1, band, rep.settling_time_s)
        def seconds(value: float | None) -> str:
            return "none" if value is None else f"{fmt(value)} s"

        self.result_plot.set_title(f"test {rep.index}: {rep.verdict.value}, settling "
                                   f"{seconds(rep.settling_time_s)} (simulated "
                                   f"{seconds(rep.simulated_settling_time_s)})")

    def _band_of(self, rep: RepetitionResult) -> float:
        entry = next((e for e in self.entries if e.protocol and e.protocol.name == rep.protocol),
                     None)
        return entry.protocol.release.band if entry and entry.protocol else 0.05

    @QtCore.Slot()
    def open_report(self) -> None:
        if self.report_path is not None:
            QtGui.QDesktopServices.openUrl(QtCore.QUrl.fromLocalFile(str(self.report_path)))

    # -- review -------------------------------------------------------------------------------

    @QtCore.Slot()
    def _ask_recording(self) -> None:
        self.tabs.setCurrentIndex(3)
        self.review_tab.ask()

    def open_recording(self, path: Path) -> None:
        """Review ``path`` (read and analysed off the GUI thread) in the Review tab."""
        self.tabs.setCurrentIndex(3)
        self.review_tab.open(path)

    # -- the timer ----------------------------------------------------------------------------

    @QtCore.Slot()
    def _tick(self) -> None:
        self._ticks += 1
        try:
            if self.worker is not None:
                self._show_run()
            elif self.monitor is not None:
                self._show_monitor()
            self.review_tab.poll()
            if self.calibration_panel.poll():
                self._refresh_controls()
        except Exception as err:  # a display error is logged and shown, never fatal
            self.log.exception("display error")
            self.message(f"display error: {type(err).__name__}: {err}", error=True)

    # -- closing ------------------------------------------------------------------------------

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:  # noqa: N802 (Qt)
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
            self.shutdown()
        else:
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
        self._stop_monitor()
        self._pool.shutdown(wait=False, cancel_futures=True)
