"""Start the window: the Qt application, the log file, and the screenshots of its states."""

from __future__ import annotations

import logging
import logging.handlers
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from PySide6 import QtCore, QtWidgets

from app.gui.window import (
    HISTORY_TAB,
    RESULTS_TAB,
    REVIEW_TAB,
    SETUP_TAB,
    GuiOptions,
    MainWindow,
)

LOG_BYTES = 1_000_000
LOG_FILES = 3
SCREENSHOT_AFTER_RELEASE_S = 40.0
SCREENSHOT_TIMEOUT_S = 300.0
SCREENSHOT_SIZE = QtCore.QSize(1600, 1000)


def gui_logger(path: Path) -> logging.Logger:
    """The window's log: every message and error, rotated at 1 MB, three files kept."""
    path.parent.mkdir(parents=True, exist_ok=True)
    log = logging.getLogger("app.gui")
    log.setLevel(logging.INFO)
    for handler in list(log.handlers):
        if isinstance(handler, logging.handlers.RotatingFileHandler):
            log.removeHandler(handler)
            handler.close()
    handler = logging.handlers.RotatingFileHandler(path, maxBytes=LOG_BYTES,
                                                   backupCount=LOG_FILES, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    return log


def application() -> QtWidgets.QApplication:
    app = QtWidgets.QApplication.instance()
    if app is None:
        app = QtWidgets.QApplication(sys.argv[:1])
        app.setApplicationName("cdpr-bench")
    assert isinstance(app, QtWidgets.QApplication)
    return app


def run_window(options: GuiOptions) -> int:
    """Show the window until it is closed; returns the exit code."""
    app = application()
    window = MainWindow(options, gui_logger(options.log_path))
    window.show()
    return int(app.exec())


def _wait(app: QtWidgets.QApplication, condition: Callable[[], bool], what: str,
          timeout: float) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise TimeoutError(f"screenshot: {what} did not happen within {timeout:g} s")
        app.processEvents()
        time.sleep(0.01)


def _connect(app: QtWidgets.QApplication, window: MainWindow) -> None:
    """Connect, read a while, zero the lasers, wait for the pre-run checklist to be green."""
    window.connect_bench()
    bench = window.bench
    _wait(app, lambda: bench.monitor is not None and bench.monitor.device is not None,
          "connecting", 30.0)
    _wait(app, lambda: bench.monitor.live.samples_written > 300, "reading", 30.0)
    bench.zero()
    shown = window.checklist_panel
    _wait(app, lambda: shown.checklist is not None and shown.checklist.ok,
          "the pre-run checklist", 30.0)


def _idle(app: QtWidgets.QApplication, window: MainWindow) -> None:
    window.tabs.setCurrentIndex(SETUP_TAB)


def _setup(app: QtWidgets.QApplication, window: MainWindow) -> None:
    window.tabs.setCurrentIndex(SETUP_TAB)
    _connect(app, window)
    values = window.setup_tab.live_values
    _wait(app, lambda: values.value_text("z1") not in ("—", "") and abs(
        float(values.value_text("z1"))) < 0.01, "the zeroed live values", 30.0)


def _run(app: QtWidgets.QApplication, window: MainWindow) -> None:
    _connect(app, window)
    window.start_run()

    def decaying() -> bool:
        if window.run_tab.question.asked is not None:  # a device error: picture the question
            return True
        acq = window.acquisition
        if acq is None or acq.release_index is None:
            return window.worker is None
        since = (acq.live.samples_written - acq.release_index) / acq.channels.rate_hz
        return since >= SCREENSHOT_AFTER_RELEASE_S

    _wait(app, decaying, "the decay", SCREENSHOT_TIMEOUT_S)
    if window.worker is None:
        raise RuntimeError("screenshot: the run ended before the decay (see the log)")
    window.run_tab.decay_view.draw_overview()


def _results(app: QtWidgets.QApplication, window: MainWindow) -> None:
    _connect(app, window)
    window.start_run()
    if window.worker is None:
        raise RuntimeError("screenshot: the run did not start (see the log)")
    _wait(app, lambda: window.worker is None, "the protocol's end", SCREENSHOT_TIMEOUT_S)
    window.tabs.setCurrentIndex(RESULTS_TAB)
    if window.results_tab.rep_table.rowCount():
        window.results_tab.rep_table.selectRow(0)


def _review(app: QtWidgets.QApplication, window: MainWindow) -> None:
    """``--open``'s file, reviewed (or refused: an error in the status bar)."""
    window.tabs.setCurrentIndex(REVIEW_TAB)
    _wait(app, lambda: window.review_tab.review is not None
          or bool(window.status_message.full_text), "the review", SCREENSHOT_TIMEOUT_S)


def _history(app: QtWidgets.QApplication, window: MainWindow) -> None:
    """The catalogue's recordings (``--catalog``), the two newest selected."""
    window.tabs.setCurrentIndex(HISTORY_TAB)
    window.history_tab.refresh()
    table = window.history_tab.table
    mode = QtCore.QItemSelectionModel.SelectionFlag
    for row in range(min(2, table.rowCount())):
        table.selectionModel().select(table.model().index(row, 0),
                                      mode.Select | mode.Rows)


PICTURES = {"idle": _idle, "setup": _setup, "run": _run, "results": _results,
            "review": _review, "history": _history}
"""What ``screenshot`` can picture, and how it gets there: the window just opened; connected
with the live values; a run ``SCREENSHOT_AFTER_RELEASE_S`` into its decay; the results of a
whole protocol; the review of ``--open``'s file."""


def screenshot(options: GuiOptions, path: Path, state: str) -> None:
    """Bring a window to ``state`` (a key of ``PICTURES``, with the simulated operator),
    save a picture of it, then abort what runs and close. Nothing is remembered: the picture is
    the same for every user."""
    app = application()
    options = replace(options, settings_file=None)
    window = MainWindow(options, gui_logger(options.log_path))
    window.resize(SCREENSHOT_SIZE)
    window.show()
    try:
        if options.choice is not None:  # who and why, as an operator would say it
            window.operator_panel.operator_edit.setText("A. Operator")
            note = window.operator_panel.note_edit
            note.setText(f"screenshot of the {state} state (cdpr-bench gui --screenshot)")
            note.home(False)  # the note's start in view, not its end
        PICTURES[state](app, window)
        for _ in range(5):
            app.processEvents()
        if not window.grab().save(str(path)):
            raise OSError(f"cannot write {path}")
    finally:
        window.shutdown()
        window.close()
        window.deleteLater()  # now, not when the garbage collector meets it in a later window
        QtCore.QCoreApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
