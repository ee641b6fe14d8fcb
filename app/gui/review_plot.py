"""Several recorded decays on one plot: z1 of each from its release, labelled, the whole records
beside their first seconds."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtWidgets

from app.gui.formats import MM
from app.gui.views import OverlayPlot, make_plot

COLOURS = ("#1f5fbf", "#d07a00", "#2a9d3a", "#b03060", "#7b2d8b", "#2f7f7f", "#5a6b1f",
           "#8c564b")
"""One colour per recording, in the order opened."""
MAX_OVERLAID = len(COLOURS)
"""Recordings on one plot at most."""


class DecayOverlay(QtWidgets.QWidget):
    """``show_decays(title, curves)``: one (label, t from the release, z1 about its
    equilibrium, SI) each, at most ``MAX_OVERLAID``. The curves are made once and refilled:
    no plot item is created or dropped per file."""

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        layout = QtWidgets.QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.whole = make_plot("", "z1 - z_eq (mm)", "time since the release (s)")
        self.start = make_plot(f"first {OverlayPlot.START_S:g} s", "z1 - z_eq (mm)",
                               "time since the release (s)")
        layout.addWidget(self.whole, 3)
        layout.addWidget(self.start, 2)
        self.legend = self.whole.addLegend(offset=(-10, 10), brush=pg.mkBrush(255, 255, 255, 210))
        self.curves: list[tuple[pg.PlotDataItem, pg.PlotDataItem]] = []
        """(whole, first seconds) per colour."""
        for plot in (self.whole, self.start):
            item = plot.getPlotItem()
            item.setDownsampling(auto=True, mode="peak")
            item.setClipToView(True)
        for colour in COLOURS:
            pen = pg.mkPen(colour, width=1)
            self.curves.append((self.whole.plot([], [], pen=pen),  # named in the legend
                                self.start.plot([], [], pen=pen)))  # when shown

    def show_decays(self, title: str, curves: list[tuple[str, np.ndarray, np.ndarray]]) -> None:
        if len(curves) > MAX_OVERLAID:
            raise ValueError(f"{len(curves)} decays: at most {MAX_OVERLAID} on one plot")
        self.whole.setTitle(title)
        self.legend.clear()
        end = 0.0
        for k, (whole, start) in enumerate(self.curves):
            if k >= len(curves):
                whole.setData([], [])
                start.setData([], [])
                continue
            label, t, z1 = curves[k]
            n = int(np.searchsorted(t, OverlayPlot.START_S)) + 1
            whole.setData(t, z1 * MM)
            start.setData(t[:n], z1[:n] * MM)
            self.legend.addItem(whole, label)
            end = max(end, float(t[-1]))
        self.whole.setXRange(0, end or 1.0, padding=0.01)
        self.start.setXRange(0, OverlayPlot.START_S, padding=0.01)
        for plot in (self.whole, self.start):
            plot.enableAutoRange(pg.ViewBox.YAxis)

    def labels(self) -> list[str]:
        """The legend's labels, in order."""
        return [label.text for _, label in self.legend.items]
