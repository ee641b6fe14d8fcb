"""The window's displays: live values, pretension, the z1 gauge, the decay live, overlays of
a recording and of a run's tests.

Each takes little data per redraw (gui-notes.md): the last seconds as row views, the whole run
as a min/max envelope. Lengths are shown in mm, forces in N; SI inside.
"""

from __future__ import annotations

from collections.abc import Sequence
from html import escape

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from app.gui import presenter as say
from app.gui.envelope import MinMaxEnvelope
from app.gui.formats import MM, signed
from app.gui.presenter import DecayCurves
from daq.channels import ChannelKind, ChannelMap

COLOURS = {"z1": "#1f5fbf", "z2": "#d07a00", "sim": "#9a9a9a", "band": "#2a9d3a",
           "release": "#888888"}
PENS = {"z1": pg.mkPen(COLOURS["z1"], width=1), "z2": pg.mkPen(COLOURS["z2"], width=1),
        # the model thin and light, drawn under the measured curves: never a dark band over them
        "sim": pg.mkPen(COLOURS["sim"], width=1),
        "band": pg.mkPen(COLOURS["band"], width=1, style=QtCore.Qt.PenStyle.DotLine),
        "release": pg.mkPen(COLOURS["release"], width=1, style=QtCore.Qt.PenStyle.DashLine)}
TENSION_COLOURS = ("#7b2d8b", "#b03060", "#2f7f7f", "#5a6b1f")
TEST_COLOURS = ("#1f5fbf", "#c0392b", "#7b2d8b", "#2f7f9f", "#8a6d00", "#b03060")
"""One colour per test in the Results overlays (cycled beyond six)."""
GOOD, WARN, BAD = "#c8f0c8", "#ffe4a8", "#ffb3b3"

pg.setConfigOptions(antialias=False, background="w", foreground="k")


def display_unit(kind: ChannelKind) -> tuple[str, float]:
    """(unit shown, factor from SI): mm for lasers, N for load cells."""
    return ("mm", MM) if kind is ChannelKind.LASER else ("N", 1.0)


def legend_html(entries: Sequence[tuple[str, str]]) -> str:
    """A legend as a line of text (a coloured dash before each name) for a title or a label,
    outside the plot: a legend inside a live plot covers its newest data."""
    return "&nbsp;&nbsp;".join(
        f"<span style='color:{colour}'>━━</span>&nbsp;{escape(name, quote=False)}"
        for name, colour in entries)


def titled(title: str, entries: Sequence[tuple[str, str]]) -> str:
    """A plot title followed by its legend."""
    return f"{escape(title, quote=False)}&nbsp;&nbsp;&nbsp;{legend_html(entries)}"


def make_plot(title: str, left: str, bottom: str = "time (s)") -> pg.PlotWidget:
    plot = pg.PlotWidget(title=title)
    plot.setLabel("left", left)
    plot.setLabel("bottom", bottom)
    for axis in ("left", "bottom"):  # the unit is in the label: never a "(x0.001)" beside it
        plot.getAxis(axis).enableAutoSIPrefix(False)
    plot.showGrid(x=True, y=True, alpha=0.2)
    plot.setMenuEnabled(False)
    return plot


class LiveValues(QtWidgets.QTableWidget):
    """Every channel's current value (mean of the newest 0.1 s) with its unit."""

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(0, 4, parent)
        self.setHorizontalHeaderLabels(["channel", "value", "unit", "physical channel"])
        self.verticalHeader().setVisible(False)
        self.horizontalHeader().setStretchLastSection(True)
        self.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        font = self.font()
        font.setPointSize(font.pointSize() + 3)
        self.setFont(font)
        self._channels: ChannelMap | None = None

    def set_channels(self, channels: ChannelMap) -> None:
        self._channels = channels
        self.setRowCount(len(channels.channels))
        for row, spec in enumerate(channels.channels):
            unit, _ = display_unit(spec.kind)
            for col, text in enumerate((spec.name, "—", unit, spec.physical_channel)):
                item = QtWidgets.QTableWidgetItem(text)
                if col == 1:
                    item.setTextAlignment(QtCore.Qt.AlignmentFlag.AlignRight
                                          | QtCore.Qt.AlignmentFlag.AlignVCenter)
                self.setItem(row, col, item)
        self.resizeColumnsToContents()
        self.setColumnWidth(0, max(self.columnWidth(0), 120))
        self.setColumnWidth(1, 150)

    def show_values(self, values: np.ndarray | None) -> None:
        """``values``: one per channel (SI), or None when nothing is read."""
        if self._channels is None:
            return
        for row, spec in enumerate(self._channels.channels):
            _, factor = display_unit(spec.kind)
            text = "—" if values is None or not np.isfinite(values[row]) else (
                signed(values[row] * factor, 3))
            self.item(row, 1).setText(text)

    def value_text(self, name: str) -> str:
        assert self._channels is not None
        return self.item(self._channels.index(name), 1).text()


class PretensionView(QtWidgets.QWidget):
    """The four corner tensions against their targets: green within the protocol's tolerance
    (a fraction of each target), amber within twice, red beyond."""

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        layout = QtWidgets.QGridLayout(self)
        self.tolerance = 0.0
        self.tolerance_label = QtWidgets.QLabel("")
        self.tolerance_label.setObjectName("pretension_tolerance")
        self.tolerance_label.setWordWrap(True)
        layout.addWidget(self.tolerance_label, 0, 0, 1, 2)
        self.tiles: list[QtWidgets.QLabel] = []
        names = ("corner 1 (upper)", "corner 2 (upper)", "corner 3 (lower)", "corner 4 (lower)")
        for k, name in enumerate(names):
            tile = QtWidgets.QLabel(f"{name}\n—")
            tile.setAlignment(QtCore.Qt.AlignmentFlag.AlignCenter)
            tile.setMinimumHeight(56)
            tile.setFrameShape(QtWidgets.QFrame.Shape.Box)
            tile.setProperty("corner", name)
            layout.addWidget(tile, 1 + k // 2, k % 2)
            self.tiles.append(tile)
        self.targets = np.full(4, np.nan)
        self.note = QtWidgets.QLabel("")
        self.note.setWordWrap(True)
        layout.addWidget(self.note, 3, 0, 1, 2)

    def set_targets(self, targets: np.ndarray, explanation: str, tolerance: float,
                    tolerance_text: str) -> None:
        """``tolerance``: the largest |tension - target| / target that is green."""
        self.targets = np.asarray(targets, dtype=float)
        self.note.setText(explanation)
        self.tolerance = tolerance
        self.tolerance_label.setText(tolerance_text)

    def show_tensions(self, tensions: np.ndarray | None) -> None:
        for k, tile in enumerate(self.tiles):
            name = tile.property("corner")
            if tensions is None or not np.isfinite(tensions[k]):
                tile.setText(f"{name}\n— (target {self.targets[k]:.2f} N)")
                tile.setProperty("colour", "")
                tile.setStyleSheet("")
                continue
            error = tensions[k] - self.targets[k]
            tol = self.tolerance * abs(self.targets[k])
            colour = GOOD if abs(error) <= tol else WARN if abs(error) <= 2 * tol else BAD
            tile.setText(f"{name}\n{tensions[k]:.2f} N (target {self.targets[k]:.2f} N, "
                         f"{signed(error, 2)} N)")
            if tile.property("colour") != colour:
                tile.setProperty("colour", colour)
                tile.setStyleSheet(f"background: {colour};")


class Z1Gauge(QtWidgets.QProgressBar):
    """z1 against the hold target and its tolerance (mm)."""

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setTextVisible(True)
        self.target_m = 0.03
        self.tolerance_m = 0.003
        self._colour = ""
        self.setRange(0, 1000)
        self.show_z1(None)

    def set_target(self, target_m: float, tolerance_m: float) -> None:
        self.target_m, self.tolerance_m = target_m, tolerance_m

    def show_z1(self, z1_m: float | None, *, holding: bool = False) -> None:
        """``holding``: the operator should be at the target (the bar is coloured then)."""
        full = 1.5 * self.target_m
        head = (f"   (hold target {self.target_m * MM:+.1f} ± {self.tolerance_m * MM:.1f} mm)"
                if holding else "")
        if z1_m is None or not np.isfinite(z1_m):
            self.setValue(0)
            self.setFormat(f"z1 —{head}")
            self._set_colour("")
            return
        self.setValue(int(np.clip(z1_m / full, 0.0, 1.0) * 1000))
        self.setFormat(f"z1 = {signed(z1_m * MM, 2)} mm{head}")
        inside = abs(z1_m - self.target_m) <= self.tolerance_m
        self._set_colour(("#5cb85c" if inside else "#f0ad4e") if holding else "")

    def _set_colour(self, colour: str) -> None:
        if colour != self._colour:  # a style sheet change re-polishes the widget: only on change
            self._colour = colour
            self.setStyleSheet(f"QProgressBar::chunk {{ background: {colour}; }}"
                               if colour else "")


def steady_y_range(plot: pg.PlotWidget, low: float, high: float) -> None:
    """Follow the data's y extent with hysteresis: a new range only when the data leave the
    current one or fill less than a quarter of it (a changing axis is redrawn, a steady one is
    not)."""
    if not (np.isfinite(low) and np.isfinite(high)):
        return
    span = max(high - low, 1e-6)
    (y0, y1) = plot.getPlotItem().vb.viewRange()[1]
    if low < y0 or high > y1 or span < 0.25 * (y1 - y0):
        plot.setYRange(low - 0.15 * span, high + 0.15 * span, padding=0)


SINCE_START, SINCE_RELEASE = "time since the start (s)", "time since the release (s)"
Z_ENTRIES = (("z1", COLOURS["z1"]), ("z2", COLOURS["z2"]))


class DecayView(QtWidgets.QWidget):
    """The run live: z1 and z2 over the whole run (min/max envelope; in time since the release
    once released), the last seconds in detail, the four tensions; the settling band and the
    release drawn. The legends are in the titles, outside the newest data."""

    def __init__(self, detail_s: float = 10.0, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.detail_s = detail_s
        layout = QtWidgets.QGridLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.overview = make_plot(titled("whole run (min/max envelope)", Z_ENTRIES), "z (mm)",
                                  SINCE_START)
        # the last seconds against a fixed axis (time before now), so that no axis is redrawn
        # at every frame
        self.detail = make_plot(titled(f"last {detail_s:g} s", Z_ENTRIES), "z (mm)",
                                "time before now (s)")
        self.tension = make_plot(
            titled(f"corner tensions, last {detail_s:g} s",
                   [(f"T{k + 1}", c) for k, c in enumerate(TENSION_COLOURS)]),
            "tension (N)", "time before now (s)")
        for plot in (self.detail, self.tension):  # the overview is an envelope already
            plot.getPlotItem().setClipToView(True)
            plot.getPlotItem().setDownsampling(auto=True, mode="peak")
        layout.addWidget(self.overview, 0, 0, 1, 2)
        layout.addWidget(self.detail, 1, 0)
        layout.addWidget(self.tension, 1, 1)
        layout.setRowStretch(0, 3)
        layout.setRowStretch(1, 2)
        # through each bin's extremes in time order: the signal at the start, a solid band at
        # 20 minutes; as fast as a plain line (a filled polygon is 20 times slower to draw)
        self.curves = {name: self.overview.plot([], [], pen=PENS[name])
                       for name in ("z2", "z1")}
        self.detail_curves = {name: self.detail.plot([], [], pen=PENS[name])
                              for name in ("z2", "z1")}  # z1 on top
        self.tension_curves = [self.tension.plot([], [], pen=pg.mkPen(c, width=1))
                               for c in TENSION_COLOURS]
        self.bands = []
        for plot in (self.overview, self.detail):
            for _sign in (1, -1):
                line = pg.InfiniteLine(angle=0, pen=PENS["band"])
                line.setVisible(False)
                plot.addItem(line)
                self.bands.append(line)
        self.release_line = pg.InfiniteLine(angle=90, pen=PENS["release"], label="release",
                                            labelOpts={"position": 0.95, "color": "#555"})
        self.release_line.setVisible(False)
        self.overview.addItem(self.release_line)
        for plot in (self.overview, self.detail, self.tension):
            plot.getPlotItem().disableAutoRange(pg.ViewBox.XAxis)
        for plot in (self.detail, self.tension):
            plot.setXRange(-detail_s, 0.0, padding=0.01)
            plot.getPlotItem().disableAutoRange(pg.ViewBox.YAxis)
        self.envelope: MinMaxEnvelope | None = None
        self._rows: dict[str, int] = {}
        self._tension_rows: list[int] = []
        self.release_s: float | None = None
        """The release's time from the start (None: not yet): the overview's zero once known."""

    def reset(self, channels: ChannelMap, max_samples: int, band_m: float) -> None:
        """A new repetition: empty curves, the band at ±``band_m`` about zero."""
        self._rows = {n: channels.index(n) for n in ("z1", "z2") if n in channels}
        self._tension_rows = [channels.index(n) for n in channels.names if n.startswith("tension")]
        self.envelope = MinMaxEnvelope(len(channels.names), max_samples, channels.rate_hz)
        self.rate_hz = channels.rate_hz
        for name, curve in (*self.curves.items(), *self.detail_curves.items()):
            curve.setData([], [])
            curve.setVisible(name in self._rows)
        for curve in self.tension_curves:
            curve.setData([], [])
        self.set_band(band_m)
        for line in self.bands:
            line.setVisible(True)
        self.release_line.setVisible(False)
        self.release_s = None
        self.overview.setLabel("bottom", SINCE_START)
        self.overview.setXRange(0, 10.0, padding=0)

    def set_band(self, band_m: float) -> None:
        """The band's lines at ±``band_m``."""
        for k, line in enumerate(self.bands):
            line.setValue((1 if k % 2 == 0 else -1) * band_m * MM)

    def add(self, first: int, data: np.ndarray) -> None:
        """New zeroed samples (SI), in order (a gap is left empty)."""
        if self.envelope is not None:
            self.envelope.add(first, data)

    def set_release(self, index: int | None) -> None:
        """The release sample once known: the overview's time counts from it."""
        if index is not None and self.release_s is None:
            self.release_s = index / self.rate_hz
            self.release_line.setValue(0.0)
            self.release_line.setVisible(True)
            self.overview.setLabel("bottom", SINCE_RELEASE)

    def draw_overview(self) -> None:
        """Redraw the whole run from the envelope (1-2 Hz is enough)."""
        if self.envelope is None:
            return
        zero = self.release_s or 0.0
        end = self.envelope.samples_covered / self.rate_hz
        self.overview.setXRange(-zero, max(end, 10.0) - zero, padding=0.01)
        for name, row in self._rows.items():
            x, y = self.envelope.curve(row)
            self.curves[name].setData(x - zero, y * MM)

    def draw_detail(self, data: np.ndarray, *, tensions: bool = True) -> None:
        """The newest seconds (zeroed, SI), shape (channels, n), the last sample now;
        ``tensions``: redraw the tension plot too (the window does every other frame)."""
        if data.shape[1] == 0:
            return
        t = (np.arange(data.shape[1]) - (data.shape[1] - 1)) / self.rate_hz
        rows = list(self._rows.values())
        for name, row in self._rows.items():
            self.detail_curves[name].setData(t, data[row] * MM)
        steady_y_range(self.detail, float(data[rows].min()) * MM, float(data[rows].max()) * MM)
        if not tensions:
            return
        step = max(1, data.shape[1] // 1000)
        for curve, row in zip(self.tension_curves, self._tension_rows, strict=False):
            curve.setData(t[::step], data[row, ::step])
        if self._tension_rows:
            tensions = data[self._tension_rows]
            steady_y_range(self.tension, float(tensions.min()), float(tensions.max()))


class OverlayPlot(QtWidgets.QWidget):
    """A recorded decay (about its equilibrium) over the simulation from its release: the whole
    record beside its first seconds (like the paper's Figures 12 and 14)."""

    START_S = 5.0

    def __init__(self, title: str = "measured and simulated decay",
                 parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        layout = QtWidgets.QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.whole = make_plot(title, "z - z_eq (mm)", "time since the release (s)")
        self.start = make_plot(f"first {self.START_S:g} s", "z - z_eq (mm)",
                               "time since the release (s)")
        layout.addWidget(self.whole, 3)
        layout.addWidget(self.start, 2)
        self._curves: list[tuple[pg.PlotDataItem, pg.PlotDataItem, pg.PlotDataItem]] = []
        self._lines: list[pg.InfiniteLine] = []
        for plot in (self.whole, self.start):
            plot.addLegend(offset=(-10, 10))
            item = plot.getPlotItem()
            item.setDownsampling(auto=True, mode="peak")
            item.setClipToView(True)
            sim = plot.plot([], [], pen=PENS["sim"], name="simulated z1")  # under the data
            z2 = plot.plot([], [], pen=PENS["z2"], name="measured z2")  # under z1
            z1 = plot.plot([], [], pen=PENS["z1"], name="measured z1")
            self._curves.append((z1, z2, sim))
            for _ in range(2):
                band = pg.InfiniteLine(angle=0, pen=PENS["band"])
                plot.addItem(band)
                self._lines.append(band)
        self.simulated = self._curves[0][2]
        self.settling = pg.InfiniteLine(angle=90, pen=PENS["release"], label="settled",
                                        labelOpts={"position": 0.08, "color": "#555"})
        self.whole.addItem(self.settling)
        self.clear_decay()

    def set_title(self, title: str) -> None:
        self.whole.setTitle(title)

    def show_decay(self, t: np.ndarray, z1: np.ndarray, z2: np.ndarray | None,
                   simulated: np.ndarray | None, band_m: float | None,
                   settling_s: float | None) -> None:
        """Arrays in SI about the equilibrium; t from the release."""
        for k, (c1, c2, csim) in enumerate(self._curves):
            n = t.size if k == 0 else int(np.searchsorted(t, self.START_S)) + 1
            c1.setData(t[:n], z1[:n] * MM)
            if z2 is None:
                c2.setData([], [])
            else:
                c2.setData(t[:n], z2[:n] * MM)
            if simulated is None:
                csim.setData([], [])
            else:
                m = min(n, simulated.size)
                csim.setData(t[:m], simulated[:m] * MM)
        for k, line in enumerate(self._lines):
            line.setVisible(band_m is not None)
            if band_m is not None:
                line.setValue((1 if k % 2 == 0 else -1) * band_m * MM)
        self.settling.setVisible(settling_s is not None)
        if settling_s is not None:
            self.settling.setValue(settling_s)
        self.whole.setXRange(0, float(t[-1]) if t.size else 1.0, padding=0.01)
        self.start.setXRange(0, self.START_S, padding=0.01)
        for plot in (self.whole, self.start):
            plot.enableAutoRange(pg.ViewBox.YAxis)

    def clear_decay(self) -> None:
        for curves in self._curves:
            for curve in curves:
                curve.setData([], [])
        for line in (*self._lines, self.settling):
            line.setVisible(False)


LOG_TICKS_MM = tuple(m * 10.0 ** e for e in range(-3, 3) for m in (1, 2, 5))


class TestsOverlay(QtWidgets.QWidget):
    """Every test of a run over the model: the whole decays, their first seconds (with z2 of the
    selected test) and their amplitude envelopes on a log axis, where each test's crossing of
    the settling band shows. The selected test is drawn on top, and its model (the simulation
    from its release) thin and light, under the data. One legend above the three plots."""

    START_S = 5.0

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.title = QtWidgets.QLabel("")  # the selected test (a plot title would widen it)
        self.title.setObjectName("overlay_title")
        font = self.title.font()
        font.setBold(True)
        self.title.setFont(font)
        self.legend = QtWidgets.QLabel("")
        self.legend.setObjectName("overlay_legend")
        self.legend.setTextFormat(QtCore.Qt.TextFormat.RichText)
        for widget in (self.title, self.legend):
            widget.setWordWrap(True)
            layout.addWidget(widget)
        row = QtWidgets.QHBoxLayout()
        layout.addLayout(row, 1)
        self.whole = make_plot("z1, the whole decay", "z1 - z_eq (mm)", SINCE_RELEASE)
        self.start = make_plot(f"first {self.START_S:g} s", "z - z_eq (mm)", SINCE_RELEASE)
        self.envelope = make_plot("amplitude envelope (log)", "z1 peaks, |z1 - z_eq| (mm)",
                                  SINCE_RELEASE)
        self.envelope.setLogMode(y=True)
        # plain numbers in mm at 1-2-5 steps (the log axis otherwise labels "3·10¹")
        self.envelope.getAxis("left").setTicks([[(float(np.log10(v)), f"{v:g}")
                                                 for v in LOG_TICKS_MM]])
        for plot in (self.whole, self.start):
            item = plot.getPlotItem()
            item.setDownsampling(auto=True, mode="peak")
            item.setClipToView(True)
        row.addWidget(self.whole, 3)
        row.addWidget(self.envelope, 3)
        row.addWidget(self.start, 2)
        self.test_curves: list[pg.PlotDataItem] = []
        """The whole decays drawn, one per test, in drawing order (the selected one last)."""
        self.model_curve: pg.PlotDataItem | None = None
        self.clear()

    def set_title(self, title: str) -> None:
        self.title.setText(title)

    def clear(self) -> None:
        for plot in (self.whole, self.start, self.envelope):
            plot.getPlotItem().clear()
        self.test_curves = []
        self.model_curve = None
        self.title.setText("")
        self.legend.setText("")

    def show_tests(self, tests: Sequence[DecayCurves], selected: DecayCurves | None) -> None:
        """``tests``: every test with a decay; ``selected``: the one on top with its model and
        z2 (None: no selection, no model)."""
        self.clear()
        order = [c for c in tests if c is not selected]
        if selected is not None:
            order.append(selected)
        entries = [(f"test {c.index}", TEST_COLOURS[(c.index - 1) % len(TEST_COLOURS)])
                   for c in sorted(order, key=lambda c: c.index)]
        model = None if selected is None else selected.simulated
        if selected is not None and model is not None:
            t = selected.t[:model.size]
            n = int(np.searchsorted(t, self.START_S)) + 1
            self.model_curve = self.whole.plot(t, model * MM, pen=PENS["sim"])
            self.start.plot(t[:n], model[:n] * MM, pen=PENS["sim"])
            peaks = selected.simulated_peaks
            if peaks is not None and peaks.t.size:
                self.envelope.plot(peaks.t, peaks.amplitude * MM, pen=PENS["sim"])
            entries.append((say.model_name(selected.index), COLOURS["sim"]))
        if selected is not None and selected.z2 is not None:
            n = int(np.searchsorted(selected.t, self.START_S)) + 1
            self.start.plot(selected.t[:n], selected.z2[:n] * MM, pen=PENS["z2"])
            entries.append((f"z2 of test {selected.index}", COLOURS["z2"]))
        end = max((float(c.t[-1]) for c in order if c.t.size), default=1.0)
        for c in order:
            colour = TEST_COLOURS[(c.index - 1) % len(TEST_COLOURS)]
            pen = pg.mkPen(colour, width=1)
            n = int(np.searchsorted(c.t, self.START_S)) + 1
            self.test_curves.append(self.whole.plot(c.t, c.z1 * MM, pen=pen))
            self.start.plot(c.t[:n], c.z1[:n] * MM, pen=pen)
            if c.peaks.t.size:
                self.envelope.plot(c.peaks.t, c.peaks.amplitude * MM, pen=pen)
            if c.settling_s is not None and c.band_m is not None:  # where it entered the band
                self.envelope.plot([c.settling_s], [c.band_m * MM], pen=None, symbol="o",
                                   symbolSize=9, symbolBrush=colour, symbolPen="w")
        band = None if selected is None else selected.band_m
        if band is None and order:
            band = order[-1].band_m
        if band is not None:
            for plot in (self.whole, self.start):
                for sign in (1, -1):
                    plot.addItem(pg.InfiniteLine(sign * band * MM, angle=0, pen=PENS["band"]))
            self.envelope.plot([0.0, end], [band * MM] * 2, pen=PENS["band"])
            entries.append((say.band_name(band), COLOURS["band"]))
        if selected is not None and selected.settling_s is not None:
            for plot in (self.whole, self.envelope):
                plot.addItem(pg.InfiniteLine(
                    selected.settling_s, angle=90, pen=PENS["release"],
                    label=f"test {selected.index} settled",
                    labelOpts={"position": 0.92, "color": "#555", "anchors": [(1, 0), (1, 0)]}))
        self.legend.setText(legend_html(entries) + (
            "&nbsp;&nbsp;● where a test entered the band for good" if order else ""))
        self.whole.setXRange(0, end, padding=0.01)
        self.envelope.setXRange(0, end, padding=0.01)
        self.start.setXRange(0, self.START_S, padding=0.01)
        for plot in (self.whole, self.start, self.envelope):
            plot.enableAutoRange(pg.ViewBox.YAxis)
