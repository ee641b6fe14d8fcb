"""Start the window: the Qt application, the log file, and the screenshot mode."""

from __future__ import annotations

import logging
import logging.handlers
import sys
import time
from pathlib import Path

from PySide6 import QtWidgets

from app.gui.window import GuiOptions, MainWindow

LOG_BYTES = 1_000_000
LOG_FILES = 3
SCREENSHOT_AFTER_RELEASE_S = 40.0
SCREENSHOT_TIMEOUT_S = 300.0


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


def _wait(app: QtWidgets.QApplication, condition, what: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise TimeoutError(f"screenshot: {what} did not happen within {timeout:g} s")
        app.processEvents()
        time.sleep(0.01)


def screenshot(options: GuiOptions, path: Path,
               after_release_s: float = SCREENSHOT_AFTER_RELEASE_S) -> None:
    """Run the chosen protocol's first repetition with the simulated operator and save a picture
    of the window ``after_release_s`` into the decay; then abort and close."""
    app = application()
    window = MainWindow(options, gui_logger(options.log_path))
    window.resize(1600, 1000)
    window.show()
    try:
        note = window.operator_panel.note_edit
        note.setText("screenshot run (cdpr-bench gui --screenshot), aborted")
        note.home(False)  # the note's start in view, not its end
        window.connect_bench()
        bench = window.bench
        _wait(app, lambda: bench.monitor is not None and bench.monitor.device is not None,
              "connecting", 30.0)
        _wait(app, lambda: bench.monitor.live.samples_written > 300, "reading", 30.0)
        bench.zero()
        window.start_run()

        def decaying() -> bool:
            acq = window.acquisition
            if acq is None or acq.release_index is None:
                return window.worker is None
            since = (acq.live.samples_written - acq.release_index) / acq.channels.rate_hz
            return since >= after_release_s

        _wait(app, decaying, "the decay", SCREENSHOT_TIMEOUT_S)
        if window.worker is None:
            raise RuntimeError("screenshot: the run ended before the decay (see the log)")
        window.run_tab.decay_view.draw_overview()
        for _ in range(5):
            app.processEvents()
        if not window.grab().save(str(path)):
            raise OSError(f"cannot write {path}")
    finally:
        window.shutdown()
        window.close()
