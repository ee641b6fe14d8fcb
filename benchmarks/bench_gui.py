"""Responsiveness of the operator's window (offscreen Qt).

1. Event-loop latency: a 10 ms ``Qt.PreciseTimer`` heartbeat's lateness while the window shows a
   real-time simulated TMD repetition live (target p99 < 50 ms), against the same heartbeat in
   the idle window (the baseline of this run).
2. Redraw rate with a 20-minute record on screen: frames per second of the live decay view
   (whole run from the min/max envelope + the last 10 s + the tensions), target >= 20 fps,
   against passing the raw 20-minute arrays to the same plots (the naive way).
3. The process's memory after the 20-minute record is on screen.

Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_gui.py``.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import numpy as np
from PySide6 import QtCore, QtWidgets

from analysis import Model, Parameters, cables, simulate
from app.gui.main import application, gui_logger
from app.gui.presenter import RunState
from app.gui.window import GuiOptions, MainWindow
from app.run_setup import BenchChoice
from daq.channels import load_channel_map

ROOT = Path(__file__).parent.parent
HEARTBEAT_MS = 10
LIVE_S = 20.0
RECORD_S = 1200.0
FRAMES = 60


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def heartbeat(seconds: float) -> np.ndarray:
    """Lateness (ms) of each tick of a precise 10 ms timer over ``seconds``."""
    late: list[float] = []
    last = [time.perf_counter()]

    def beat() -> None:
        now = time.perf_counter()
        late.append((now - last[0]) * 1e3 - HEARTBEAT_MS)
        last[0] = now

    timer = QtCore.QTimer()
    timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
    timer.setInterval(HEARTBEAT_MS)
    timer.timeout.connect(beat)
    timer.start()
    loop = QtCore.QEventLoop()  # the window's own event loop, as when the operator uses it
    QtCore.QTimer.singleShot(int(seconds * 1e3), loop.quit)
    loop.exec()
    timer.stop()
    return np.maximum(np.array(late[1:]), 0.0)


def window(folder: Path, speed: float) -> MainWindow:
    options = GuiOptions(BenchChoice(speed=speed), load_channel_map(), ROOT / "protocols",
                         folder / "out", folder / "gui.log")
    w = MainWindow(options, gui_logger(options.log_path))
    w.resize(1600, 1000)
    w.show()
    return w


def wait(app, condition, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise TimeoutError("benchmark: the window did not get there")
        app.processEvents()
        time.sleep(0.005)


def latency(app: QtWidgets.QApplication, folder: Path) -> None:
    w = window(folder, speed=1.0)
    idle = heartbeat(5.0)
    w.connect_bench()
    wait(app, lambda: w.bench.monitor is not None and w.bench.monitor.live.samples_written > 300)
    w.bench.zero()
    wait(app, lambda: w.checklist().ok)  # the pre-run checklist green: Start starts
    w.start_run()
    wait(app, lambda: w.presenter.state is RunState.RECORDING)
    live = heartbeat(LIVE_S)
    samples = w.acquisition.live.samples_written if w.acquisition is not None else 0
    w.shutdown()
    w.close()
    print(f"1. event-loop latency, {HEARTBEAT_MS} ms precise heartbeat, lateness (ms):")
    print(f"   idle window          p50 {np.percentile(idle, 50):5.1f}  p99 "
          f"{np.percentile(idle, 99):5.1f}  max {idle.max():5.1f}  ({idle.size} ticks)")
    print(f"   live real-time run   p50 {np.percentile(live, 50):5.1f}  p99 "
          f"{np.percentile(live, 99):5.1f}  max {live.max():5.1f}  ({live.size} ticks, "
          f"{samples} samples acquired; target p99 < 50 ms)")
    ratio = np.percentile(live, 99) / max(np.percentile(idle, 99), 0.1)
    print(f"   p99 ratio live / idle {ratio:.1f}")


def twenty_minutes(channels) -> np.ndarray:
    """A 1200 s TMD decay from 30 mm on every channel (SI), shape (6, 600000)."""
    p = Parameters()
    run = simulate(Model.TMD, p, z1_0=0.03, duration=RECORD_S, rate=channels.rate_hz)
    tensions = cables.corner_tensions(run.z1, run.v1, p.k_c, p.b_c, p.T_w, p.l_o, p.f_pt)
    return np.vstack([run.z1, run.z2, tensions])


def redraw(app: QtWidgets.QApplication, folder: Path) -> None:
    w = window(folder, speed=1.0)
    channels = load_channel_map()
    data = twenty_minutes(channels)
    n = data.shape[1]
    before = rss_mb()
    view = w.run_tab.decay_view
    w.tabs.setCurrentIndex(1)
    view.reset(channels, n + 5000, 0.0015)
    for first in range(0, n, 50):  # block by block, as the live buffer hands them over
        view.add(first, data[:, first:first + 50])
    view.set_release(1000)
    detail = int(10 * channels.rate_hz)

    def frame(k: int) -> None:
        view.draw_overview()
        end = n - FRAMES + k
        view.draw_detail(data[:, end - detail:end])
        app.processEvents()
        view.repaint()

    frame(0)
    start = time.perf_counter()
    for k in range(FRAMES):
        frame(k)
    envelope_fps = FRAMES / (time.perf_counter() - start)
    after = rss_mb()

    t = np.arange(n) / channels.rate_hz
    raw_frames = 10
    start = time.perf_counter()
    for curve in view.curves.values():
        curve.setVisible(False)
    raw = [view.overview.plot([], []) for _ in range(2)]
    for _ in range(raw_frames):  # the naive way: the raw 20-minute arrays at each frame
        for row, curve in enumerate(raw):
            curve.setData(t, data[row] * 1e3)
        app.processEvents()
        view.repaint()
    raw_fps = raw_frames / (time.perf_counter() - start)
    w.shutdown()
    w.close()
    assert view.envelope is not None
    points = view.envelope.curve(0)[0].size
    print(f"2. redraw with a 20-minute record on screen ({n} samples x 6 channels):")
    print(f"   envelope ({points // 2} bins per channel, their extremes) + last 10 s + tensions: "
          f"{envelope_fps:5.1f} frames/s (target >= 20)")
    print(f"   raw arrays each frame, pyqtgraph peak downsampling (baseline): {raw_fps:5.1f} "
          "frames/s; "
          f"ratio {envelope_fps / raw_fps:.1f}x")
    print("3. memory (the whole process: Qt, numpy, numba, h5py and the window):")
    print(f"   RSS with the 20-minute record on screen {after:6.0f} MB; feeding and drawing it "
          f"added {after - before:+.0f} MB (the envelope's bins {view.envelope.nbytes / 2**20:.1f}"
          f" MB); the benchmark's own copy of the record, {data.nbytes / 2**20:.0f} MB, included")


def main() -> None:
    app = application()
    with tempfile.TemporaryDirectory() as folder:
        latency(app, Path(folder))
        redraw(app, Path(folder))


if __name__ == "__main__":
    main()
