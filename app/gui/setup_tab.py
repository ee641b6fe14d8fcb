"""The Set-up tab: every channel's live value, and the pretension of the four corners against
their targets."""

from __future__ import annotations

import numpy as np
from PySide6 import QtWidgets

from app.gui.builders import group
from app.gui.views import LiveValues, PretensionView
from daq.channels import ChannelMap

CORNERS = tuple(f"tension_{k}" for k in range(1, 5))


class SetupTab(QtWidgets.QWidget):
    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        layout = QtWidgets.QHBoxLayout(self)
        values_box, values_layout = group(
            "Live values (lasers from their last zero; load cells as read)")
        self.live_values = LiveValues()
        values_layout.addWidget(self.live_values)
        layout.addWidget(values_box, 1)
        pre_box, pre_layout = group("Pretension: adjust the tensioners until all four are green")
        self.pretension = PretensionView()
        pre_layout.addWidget(self.pretension)
        pre_layout.addStretch(1)
        layout.addWidget(pre_box, 1)

    def show_values(self, values: np.ndarray | None, channels: ChannelMap) -> None:
        """``values``: one per channel of ``channels`` (SI), None when nothing is read; the
        corner tiles need all four load cells."""
        self.live_values.show_values(values)
        tensions = None
        if values is not None and all(name in channels for name in CORNERS):
            tensions = np.array([values[channels.index(name)] for name in CORNERS])
        self.pretension.show_tensions(tensions)

    def clear(self) -> None:
        self.live_values.show_values(None)
        self.pretension.show_tensions(None)
