"""The Review tab: recordings read without a backend, also during a run (complete, aborted,
failed, still being written, left by a killed run, damaged): each one's verdict in the
validator's words with what to do next, the run's protocol, parameters, operator and note, its
settling and the model from its release, its events; several files overlaid."""

from __future__ import annotations

import concurrent.futures
import logging
from collections.abc import Callable
from html import escape
from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from app.gui import presenter as say
from app.gui.review import Review, load_review
from app.gui.review_plot import MAX_OVERLAID, DecayOverlay
from app.gui.views import OverlayPlot
from app.recording_files import unique_labels

log = logging.getLogger(__name__)
PLOT, OVERLAY, NOTHING = 0, 1, 2
"""The pages of the plot's place: one decay in detail, several overlaid, nothing to plot."""


class ReviewTab(QtWidgets.QWidget):
    """``open(paths)`` reads the files in ``pool`` (read-only, never on the GUI thread); the
    window's timer calls ``poll``; ``message(text, error=...)`` reports to the window's message
    list and log. ``reviews``: the files shown, ``review``: the one selected."""

    def __init__(self, pool: concurrent.futures.Executor, start_dir: Path,
                 message: Callable[..., None], parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self._pool = pool
        self._start_dir = start_dir
        self._message = message
        self._jobs: list[tuple[Path, concurrent.futures.Future]] = []
        self._adding = False
        self.reviews: list[Review] = []
        self.review: Review | None = None
        layout = QtWidgets.QGridLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.open_button = self._button("Open recording…", "open_recording", self.ask,
                                        "open one recording, or several to overlay them")
        self.add_button = self._button("Add to plot…", "add_recording", self.ask_more,
                                       "overlay more recordings on the ones shown")
        self.reload_button = self._button(
            "Reload", "reload_recording", self.reload,
            "read the files again (one still being written has grown)")
        for widget in (self.open_button, self.add_button, self.reload_button):
            row.addWidget(widget)
        row.addStretch(1)
        layout.addLayout(row, 0, 0, 1, 2)
        left = QtWidgets.QVBoxLayout()
        self.files = QtWidgets.QListWidget()
        self.files.setObjectName("review_files")
        self.files.setMaximumHeight(110)
        self.files.currentRowChanged.connect(self._select)
        self.files.hide()
        left.addWidget(self.files)
        self.info = QtWidgets.QLabel("No recording open. File > Open recording (Ctrl+O); "
                                     "select several files to overlay them.")
        self.info.setObjectName("review_info")
        self.info.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.info.setWordWrap(True)
        self.info.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.info.setMinimumWidth(520)
        self.info.setAlignment(QtCore.Qt.AlignmentFlag.AlignTop)
        left.addWidget(self.info, 1)
        layout.addLayout(left, 1, 0)
        self.events = QtWidgets.QTableWidget(0, 3)
        self.events.setObjectName("events")
        self.events.setHorizontalHeaderLabels(["time (s)", "event", "message"])
        self.events.horizontalHeader().setStretchLastSection(True)
        self.events.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.events.hide()
        layout.addWidget(self.events, 1, 1)
        self.plot = OverlayPlot("recorded decay and the model from its release")
        self.overlay = DecayOverlay()
        self.nothing = QtWidgets.QLabel("")
        self.nothing.setObjectName("nothing_to_plot")
        self.nothing.setAlignment(QtCore.Qt.AlignmentFlag.AlignCenter)
        self.nothing.setWordWrap(True)
        self.nothing.setStyleSheet("color: #555; font-size: 14pt;")
        self.plots = QtWidgets.QStackedWidget()
        for page in (self.plot, self.overlay, self.nothing):
            self.plots.addWidget(page)
        self.plots.hide()
        layout.addWidget(self.plots, 2, 0, 1, 2)
        layout.setRowStretch(2, 3)
        layout.setColumnStretch(1, 1)
        self._enable()

    def _button(self, text: str, name: str, slot: Callable[[], None],
                tip: str) -> QtWidgets.QPushButton:
        widget = QtWidgets.QPushButton(text)
        widget.setObjectName(name)
        widget.setToolTip(tip)
        widget.clicked.connect(slot)
        return widget

    # -- opening ------------------------------------------------------------------------------

    def _ask_paths(self, title: str) -> list[Path]:
        paths, _ = QtWidgets.QFileDialog.getOpenFileNames(
            self, title, str(self._start_dir), "Recordings (*.h5 *.hdf5);;All files (*)")
        return [Path(p) for p in paths]

    @QtCore.Slot()
    def ask(self) -> None:
        paths = self._ask_paths("Open recordings (several are overlaid)")
        if paths:
            self.open(paths)

    @QtCore.Slot()
    def ask_more(self) -> None:
        paths = self._ask_paths("Add recordings to the plot")
        if paths:
            self.open(paths, add=True)

    def open(self, paths: list[Path], *, add: bool = False) -> None:
        """Read ``paths`` off the GUI thread; they replace the files shown (``add``: join
        them)."""
        if self._jobs:
            self._message("a recording is still loading", error=True)
            return
        count = len(paths) + (len(self.reviews) if add else 0)
        if count > MAX_OVERLAID:
            self._message(f"not opened: {count} recordings, at most {MAX_OVERLAID} at once",
                          error=True)
            return
        self._adding = add
        self._jobs = [(path, self._pool.submit(load_review, path)) for path in paths]
        names = ", ".join(path.name for path in paths)
        self.info.setText(escape(f"loading {names}…") if not add or not self.reviews else
                          self.info.text() + "<br>" + escape(f"loading {names}…"))
        self._enable()

    @QtCore.Slot()
    def reload(self) -> None:
        if self.reviews:
            self.open([r.path for r in self.reviews])

    def poll(self) -> None:
        """Show the files once all are read."""
        if not self._jobs or not all(job.done() for _, job in self._jobs):
            return
        jobs, self._jobs = self._jobs, []
        read = []
        for path, job in jobs:
            try:
                review = job.result()
            except Exception as err:  # a bug, not a damaged file: say it, keep the window
                log.exception("cannot analyse %s", path)
                self._message(f"cannot analyse {path}: {type(err).__name__}: {err}", error=True)
                continue
            if review.kind in say.WITHOUT_DETAIL:
                log.info("%s: %s", path, review.verdict)  # HDF5's words, for the log only
            text, error = say.review_message(review)
            self._message(text, error=error, success=not error)
            read.append(review)
        if self._adding:
            kept = [r for r in self.reviews if r.path not in {n.path for n in read}]
            self.reviews = kept + read
        else:
            self.reviews = read
        self._show_files(len(self.reviews) - len(read))

    # -- showing ------------------------------------------------------------------------------

    def _enable(self) -> None:
        idle = not self._jobs
        self.add_button.setEnabled(idle and bool(self.reviews))
        self.reload_button.setEnabled(idle and any(r.readable for r in self.reviews))

    def _show_files(self, selected: int) -> None:
        """List the files (when several) and select the ``selected``-th."""
        labels = self._labels()
        self.files.blockSignals(True)
        self.files.clear()
        for review in self.reviews:
            item = QtWidgets.QListWidgetItem(say.review_item(review, labels[review.path]))
            colour = say.verdict_kind_colour(review.kind)
            if colour:
                item.setBackground(QtGui.QColor(colour))
            self.files.addItem(item)
        self.files.blockSignals(False)
        self.files.setVisible(len(self.reviews) > 1)
        self._enable()
        if not self.reviews:
            self.review = None
            self.info.setText("No recording open.")
            self.events.setRowCount(0)
            self.events.hide()
            self.plots.hide()
            return
        self.files.setCurrentRow(min(selected, len(self.reviews) - 1))
        self._select(self.files.currentRow())

    def _labels(self) -> dict[Path, str]:
        return unique_labels([r.path for r in self.reviews])

    @QtCore.Slot(int)
    def _select(self, row: int) -> None:
        if not 0 <= row < len(self.reviews):
            return
        review = self.review = self.reviews[row]
        self.info.setText(say.review_html(review))
        self.events.setRowCount(len(review.events))
        for k, e in enumerate(review.events):
            cells = (f"{e.sample_index / review.rate_hz:.3f}", e.kind, e.message)
            for col, text in enumerate(cells):
                self.events.setItem(k, col, QtWidgets.QTableWidgetItem(text))
        self.events.resizeColumnsToContents()
        self.events.setVisible(bool(review.events))
        self._show_plot(review)

    def _show_plot(self, selected: Review) -> None:
        """Several decays overlaid; one in detail (with the model when compared); else why
        there is nothing to plot, never empty axes."""
        self.plots.show()
        decays = [r for r in self.reviews if r.decay is not None]
        if len(decays) > 1:
            labels = self._labels()
            self.overlay.show_decays(say.overlay_title(len(decays)), [
                (labels[r.path], r.decay.t, r.decay.z1 - r.decay.z_eq) for r in decays
                if r.decay is not None])
            self.plots.setCurrentIndex(OVERLAY)
            return
        if not decays:
            self.plot.clear_decay()
            self.nothing.setText(say.nothing_to_plot(selected))
            self.plots.setCurrentIndex(NOTHING)
            return
        r = decays[0]
        d, m, c = r.decay, r.measured, r.comparison
        assert d is not None
        self.plot.set_title(say.review_plot_title(r))
        self.plot.show_decay(d.t, d.z1 - d.z_eq, None if d.z2 is None else d.z2 - d.z_eq,
                             None if c is None else c.simulated_z1,
                             None if m is None else m.threshold_m,
                             m.time_s if m is not None and m.settled else None)
        self.plots.setCurrentIndex(PLOT)
