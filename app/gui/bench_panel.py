""""2. Bench": which backend, Connect / Disconnect / Zero lasers, the devices line, and the idle
monitor that reads the bench between runs (``daq.monitor``, in its own thread)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtWidgets

from app.gui import presenter as say
from app.gui.builders import button, label
from app.protocol import Protocol
from app.run_setup import BenchChoice, monitor_backend
from daq.channels import ChannelMap
from daq.errors import DaqError
from daq.monitor import Monitor

READING_S = 0.1
"""A live value is the mean of the newest samples over this long."""


@dataclass(frozen=True)
class Reading:
    """The monitor's newest values: one per channel (SI), None before the first samples."""

    values: np.ndarray | None
    samples: int
    channels: ChannelMap


class BenchPanel(QtWidgets.QGroupBox):
    """``connect`` and ``disconnect`` are the window's (they change the run state); Zero lasers
    is the panel's own. The window's timer calls ``poll`` while ``monitor`` is set."""

    def __init__(self, choice: BenchChoice | None, channel_map: str | Path, *,
                 message: Callable[..., None], connect: Callable[[], None],
                 disconnect: Callable[[], None], parent: QtWidgets.QWidget | None = None):
        super().__init__("2. Bench", parent)
        self._choice = choice
        self._message = message
        self.monitor: Monitor | None = None
        self.zero_offsets: dict[str, float] | None = None
        """The lasers' zero taken with Zero lasers on the monitor's connection (None: none)."""
        self._connecting = False
        layout = QtWidgets.QVBoxLayout(self)
        layout.addWidget(label(say.bench_line(choice, channel_map)))
        row = QtWidgets.QHBoxLayout()
        self.connect_button = button("Connect", "connect", connect)
        self.disconnect_button = button("Disconnect", "disconnect", disconnect)
        self.zero_button = button("Zero lasers", "zero", self.zero)
        for b in (self.connect_button, self.disconnect_button, self.zero_button):
            row.addWidget(b)
        layout.addLayout(row)
        self.devices_label = label(say.NOT_CONNECTED, name="devices")
        layout.addWidget(self.devices_label)

    def show_devices(self, text: str) -> None:
        self.devices_label.setText(text)

    def start(self, protocol: Protocol, channels: ChannelMap) -> bool:
        """Read the bench for ``protocol``'s ``channels``; False (said why) when it cannot, or
        when the monitor already reads."""
        if self.monitor is not None or self._choice is None:
            return False
        try:
            self.monitor = Monitor(monitor_backend(self._choice, protocol), channels)
        except (DaqError, ValueError) as err:
            self._message(f"cannot connect: {err}", error=True)
            return False
        self.monitor.start()
        self.zero_offsets = None
        self._connecting = True
        self.show_devices(say.CONNECTING)
        self._message("connecting to the bench")
        return True

    def stop(self) -> None:
        """Stop reading and release the hardware."""
        if self.monitor is not None:
            self.monitor.stop()
            self.monitor = None
        self.zero_offsets = None

    @QtCore.Slot()
    def zero(self) -> None:
        if self.monitor is None:
            return
        try:
            offsets = self.monitor.zero()
        except ValueError as err:
            self._message(f"zero refused: {err}", error=True)
            return
        self.zero_offsets = offsets
        self._message(say.zeroed_message(offsets), success=True)

    def poll(self) -> Reading | None:
        """The newest values; None when the monitor stopped (the bench is lost: said so, with
        what to do next)."""
        m = self.monitor
        assert m is not None
        if m.device is not None and self._connecting:
            self._connecting = False
            self.show_devices(say.devices_line(m.device))
            self._message(say.connected_message(m.device))
        if not m.running:
            said, devices = say.monitor_lost(m.error)
            self._message(said, error=True)
            self.monitor = None
            self.show_devices(devices)
            return None
        first, data = m.latest(max(1, int(READING_S * m.channels.rate_hz)))
        return Reading(data.mean(axis=1) if data.shape[1] else None, first + data.shape[1],
                       m.channels)
