"""The Run tab: what to do now, z1 against the hold target, the repetition's figures, the decay
recorded against the longest allowed, and the decay live."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PySide6 import QtWidgets

from app.gui import presenter as say
from app.gui.builders import label
from app.gui.views import DecayView, Z1Gauge
from app.protocol import Release
from daq.acquisition import Acquisition
from daq.channels import ChannelMap

DETAIL_S = 10.0
"""The detail plots show the last seconds."""
OVERVIEW_FRAMES = 12
"""The whole-run overview is redrawn every this many frames."""
LABELS = ("repetition", "elapsed", "since_release", "amplitude", "expected")


@dataclass(frozen=True)
class LiveFigures:
    """What the texts need from the newest samples."""

    written: int
    """Samples acquired so far."""
    z1_m: float | None
    """z1 now (zeroed; the mean of the newest 0.05 s), None before any sample."""
    amplitude_m: float
    """The largest |z1| over the last second."""


class RunTab(QtWidgets.QWidget):
    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        layout = QtWidgets.QVBoxLayout(self)
        self.guidance = label(say.IDLE_GUIDANCE, name="guidance")
        font = self.guidance.font()
        font.setPointSize(font.pointSize() + 4)
        font.setBold(True)
        self.guidance.setFont(font)
        layout.addWidget(self.guidance)
        self.gauge = Z1Gauge()
        self.gauge.setObjectName("gauge")
        layout.addWidget(self.gauge)
        info = QtWidgets.QHBoxLayout()
        self.labels: dict[str, QtWidgets.QLabel] = {}
        for key in LABELS:
            self.labels[key] = label("", wrap=False, name=f"run_{key}")
            info.addWidget(self.labels[key])
        info.addStretch(1)
        layout.addLayout(info)
        self.duration_bar = QtWidgets.QProgressBar()
        self.duration_bar.setObjectName("duration_bar")
        self.duration_bar.setRange(0, 1000)
        self.duration_bar.setFormat(say.NO_DECAY_YET)
        layout.addWidget(self.duration_bar)
        self.decay_view = DecayView(DETAIL_S)
        layout.addWidget(self.decay_view, 1)
        self._cursor = 0

    def set_target(self, release: Release) -> None:
        self.gauge.set_target(*say.gauge_target(release))

    def begin(self, channels: ChannelMap, release: Release) -> None:
        """A new repetition's acquisition: empty plots, room for its longest record."""
        self._cursor = 0
        max_samples = int((release.release_timeout_s + release.max_duration_s + 10)
                          * channels.rate_hz)
        self.decay_view.reset(channels, max_samples, release.band * release.displacement_m)

    def draw(self, acq: Acquisition, release_index: int | None, frame: int) -> LiveFigures:
        """Feed the new samples (zeroed) to the decay view and redraw it; the tensions every
        other ``frame``, the whole run every ``OVERVIEW_FRAMES``."""
        rate = acq.channels.rate_hz
        offsets = acq.zero_offsets
        zero = np.array([offsets.get(name, 0.0) for name in acq.channels.names])[:, None]
        first, data = acq.live.since(self._cursor)
        if data.shape[1]:
            self.decay_view.add(first, data - zero)
            self._cursor = first + data.shape[1]
        self.decay_view.set_release(release_index)
        if frame % OVERVIEW_FRAMES == 0:
            self.decay_view.draw_overview()
        first, recent = acq.live.latest(int(DETAIL_S * rate))
        recent = recent - zero
        self.decay_view.draw_detail(recent, tensions=frame % 2 == 0)
        if not recent.shape[1]:
            return LiveFigures(first, None, 0.0)
        z1 = recent[acq.channels.index("z1")]
        return LiveFigures(first + recent.shape[1], float(z1[-int(0.05 * rate):].mean()),
                           float(np.max(np.abs(z1[-int(rate):]))))

    def show(self, display: say.RunDisplay, z1_m: float | None) -> None:
        self.guidance.setText(display.guidance)
        self.gauge.show_z1(z1_m, holding=display.holding)
        for key, text in display.labels.items():
            self.labels[key].setText(text)
        self.duration_bar.setValue(display.decay_permille)
        self.duration_bar.setFormat(display.decay_text)

    def finish(self, guidance: str) -> None:
        """The run is over: what next, and no "about N s to go" left to wait for."""
        self.guidance.setText(guidance)
        self.labels["expected"].setText("")
