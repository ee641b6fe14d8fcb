"""The status bar's permanent fields: the run state, elapsed and remaining time, the samples,
the lost samples (red when some were lost), and the log file."""

from __future__ import annotations

from pathlib import Path

from PySide6 import QtWidgets

from app.gui import presenter as say

ALARM = "color: #b00000;"


class StatusLine:
    def __init__(self, bar: QtWidgets.QStatusBar, log_path: Path):
        self.state = QtWidgets.QLabel()
        self.time = QtWidgets.QLabel()
        self.samples = QtWidgets.QLabel()
        self.lost = QtWidgets.QLabel(say.NO_LOST_SAMPLES)
        for w in (self.state, self.time, self.samples, self.lost):
            w.setMinimumWidth(150)
            bar.addPermanentWidget(w)
        bar.addPermanentWidget(QtWidgets.QLabel(f"log: {log_path}"))

    def reset_lost(self) -> None:
        """A new run: nothing lost yet."""
        self.lost.setText(say.NO_LOST_SAMPLES)
        self.lost.setStyleSheet("")

    def show_lost(self, text: str | None) -> None:
        """``text``: the presenter's alarm (None: nothing new is lost; what was, stays)."""
        if text is not None and text != self.lost.text():
            self.lost.setText(text)
            self.lost.setStyleSheet(ALARM)
