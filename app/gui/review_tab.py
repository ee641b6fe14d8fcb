"""The Review tab: any recording without a backend (complete, aborted, failed, still being
written or left by a killed run): its verdict, settling, the model from its release, events."""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable
from html import escape
from pathlib import Path

from PySide6 import QtCore, QtWidgets

from app.gui.formats import MM, fmt
from app.gui.review import Review, load_review
from app.gui.views import OverlayPlot
from daq.reader import RecordingFormatError


class ReviewTab(QtWidgets.QWidget):
    """``open(path)`` reads the file in ``pool``; the window's timer calls ``poll``;
    ``message(text, error=...)`` reports to the window's message list and log."""

    def __init__(self, pool: concurrent.futures.Executor, start_dir: Path,
                 message: Callable[..., None], parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self._pool = pool
        self._start_dir = start_dir
        self._message = message
        self._job: concurrent.futures.Future | None = None
        self._path: Path | None = None
        self.review: Review | None = None
        layout = QtWidgets.QGridLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.open_button = QtWidgets.QPushButton("Open recording…")
        self.open_button.setObjectName("open_recording")
        self.open_button.clicked.connect(self.ask)
        self.reload_button = QtWidgets.QPushButton("Reload")
        self.reload_button.setObjectName("reload_recording")
        self.reload_button.setToolTip("read the file again (one still being written has grown)")
        self.reload_button.clicked.connect(self.reload)
        self.reload_button.setEnabled(False)
        row.addWidget(self.open_button)
        row.addWidget(self.reload_button)
        row.addStretch(1)
        layout.addLayout(row, 0, 0, 1, 2)
        self.info = QtWidgets.QLabel("No recording open. File > Open recording (Ctrl+O).")
        self.info.setObjectName("review_info")
        self.info.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.info.setWordWrap(True)
        self.info.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.info.setMinimumWidth(520)
        self.info.setAlignment(QtCore.Qt.AlignmentFlag.AlignTop)
        layout.addWidget(self.info, 1, 0)
        self.events = QtWidgets.QTableWidget(0, 3)
        self.events.setObjectName("events")
        self.events.setHorizontalHeaderLabels(["time (s)", "event", "message"])
        self.events.horizontalHeader().setStretchLastSection(True)
        self.events.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        layout.addWidget(self.events, 1, 1)
        self.plot = OverlayPlot("recorded decay and the model from its release")
        layout.addWidget(self.plot, 2, 0, 1, 2)
        layout.setRowStretch(2, 3)
        layout.setColumnStretch(1, 1)

    @QtCore.Slot()
    def ask(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "Open a recording", str(self._start_dir), "Recordings (*.h5 *.hdf5)")
        if path:
            self.open(Path(path))

    def open(self, path: Path) -> None:
        if self._job is not None:
            self._message("a recording is still loading", error=True)
            return
        self.info.setText(escape(f"loading {path}…"))
        self._path = path
        self._job = self._pool.submit(load_review, path)

    @QtCore.Slot()
    def reload(self) -> None:
        if self.review is not None:
            self.open(self.review.path)

    def poll(self) -> None:
        """Show the file once it is read (or why it cannot be)."""
        job = self._job
        if job is None or not job.done():
            return
        self._job = None
        try:
            review = job.result()
        except RecordingFormatError as err:
            self._clear()
            self.info.setText(f"<b>cannot open</b>: {escape(str(err))}")
            self._message(f"cannot open the recording: {err}", error=True)
            return
        except Exception as err:  # a damaged file must not take the window down
            self._clear()
            self.info.setText(f"<b>cannot analyse</b>: {escape(f'{type(err).__name__}: {err}')}")
            self._message(f"cannot analyse {self._path}: {type(err).__name__}: {err}",
                          error=True)
            return
        self.review = review
        self.reload_button.setEnabled(True)
        self.show_review(review)
        self._message(f"opened {review.path}: {review.verdict}", success=True)

    def _clear(self) -> None:
        """Nothing of the previous recording stays in view beside a file that failed."""
        self.review = None
        self.reload_button.setEnabled(False)
        self.events.setRowCount(0)
        self.plot.clear_decay()

    def show_review(self, r: Review) -> None:
        m, c = r.measured, r.comparison
        lines = [f"<b>{escape(r.path.name)}</b>: {escape(r.verdict)}",
                 escape(f"model {r.model.value if r.model else 'not named'}; "
                        f"{r.t.size} samples at {r.rate_hz:g} Hz ({r.t.size / r.rate_hz:.1f} s); "
                        f"operator {r.operator or 'not given'}; note {r.note or 'none'}")]
        if m is not None:
            lines.append(f"settling ({r.band:.0%} band): "
                         + (f"{m.time_s:.2f} s" if m.settled else "not settled in the record"))
        if c is not None:
            sim = c.simulated
            lines.append(f"model from the measured release ({c.release_displacement_m * MM:+.2f}"
                         f" mm): settling {fmt(sim.time_s if sim.settled else None)} s; RMS "
                         f"residual {c.rms_residual_m * MM:.3f} mm")
        if r.analysis_note:
            lines.append(escape(r.analysis_note))
        self.info.setText("<br>".join(lines))
        self.events.setRowCount(len(r.events))
        for row, e in enumerate(r.events):
            for col, text in enumerate((f"{e.sample_index / r.rate_hz:.3f}", e.kind, e.message)):
                self.events.setItem(row, col, QtWidgets.QTableWidgetItem(text))
        self.events.resizeColumnsToContents()
        d = r.decay
        if d is None or d.t.size < 2:
            self.plot.clear_decay()
            return
        band = None if m is None else m.threshold_m
        self.plot.show_decay(d.t, d.z1 - d.z_eq, None if d.z2 is None else d.z2 - d.z_eq,
                             None if c is None else c.simulated_z1, band,
                             m.time_s if m is not None and m.settled else None)
