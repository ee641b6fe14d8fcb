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
"""One colour per recording, in the order opened (then again)."""


class DecayOverlay(QtWidgets.QWidget):
    """``show(curves)``: one (label, t from the release, z1 about its equilibrium, SI) each."""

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
        for plot in (self.whole, self.start):
            item = plot.getPlotItem()
            item.setDownsampling(auto=True, mode="peak")
            item.setClipToView(True)
        self.curves: list[pg.PlotDataItem] = []

    def show_decays(self, title: str, curves: list[tuple[str, np.ndarray, np.ndarray]]) -> None:
        self.whole.setTitle(title)
        for item in self.curves:
            item.getViewBox().removeItem(item)
        self.legend.clear()
        self.curves = []
        end = 0.0
        for k, (label, t, z1) in enumerate(curves):
            pen = pg.mkPen(COLOURS[k % len(COLOURS)], width=1)
            n = int(np.searchsorted(t, OverlayPlot.START_S)) + 1
            self.curves.append(self.whole.plot(t, z1 * MM, pen=pen, name=label))
            self.curves.append(self.start.plot(t[:n], z1[:n] * MM, pen=pen))
            end = max(end, float(t[-1]))
        self.whole.setXRange(0, end or 1.0, padding=0.01)
        self.start.setXRange(0, OverlayPlot.START_S, padding=0.01)
        for plot in (self.whole, self.start):
            plot.enableAutoRange(pg.ViewBox.YAxis)

    def labels(self) -> list[str]:
        """The legend's labels, in order."""
        return [label.text for _, label in self.legend.items]
