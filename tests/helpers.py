"""Small measurement helpers for tests, independent of the code under test."""

import contextlib
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tests.needs import environment_fact


def upward_zero_crossings(t: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Times (s) where z crosses zero going up, by linear interpolation."""
    k = np.flatnonzero((z[:-1] < 0.0) & (z[1:] >= 0.0))
    return t[k] - z[k] * (t[k + 1] - t[k]) / (z[k + 1] - z[k])


def mean_period(t: np.ndarray, z: np.ndarray) -> float:
    crossings = upward_zero_crossings(t, z)
    return float(np.mean(np.diff(crossings)))


def ready_to_start(qtbot, window, timeout: int = 15000) -> None:
    """Once the idle monitor reads, zero the lasers (Zero lasers) and wait until the window's
    pre-run checklist is green but for the calibration (the bench judged at rest), as an
    operator does before Start. A stale calibration (an NI bench file never calibrated) stays
    red: such a test ticks "start anyway" itself."""
    bench = window.bench
    qtbot.waitUntil(lambda: bench.monitor is not None and bench.monitor.device is not None
                    and bench.monitor.live.samples_written > 300, timeout=timeout)
    bench.zero_button.click()
    qtbot.waitUntil(lambda: all(i.name == "calibration" for i in window.checklist().failed),
                    timeout=timeout)


@contextlib.contextmanager
def small_tmpfs(folder: Path, size: str) -> Iterator[Path]:
    """A real tmpfs of ``size`` (mount(8) syntax, e.g. "8k") mounted on ``folder`` for the
    block: a disk that really fills. Not root or no mount(8): an environment fact (skipped)."""
    folder.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0:
        environment_fact("not root, or no mount(8): cannot make a small tmpfs")
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                          capture_output=True, text=True, check=False)
    if made.returncode != 0:
        environment_fact(f"cannot mount a tmpfs here: {made.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=False)


@contextlib.contextmanager
def ni_test_servers() -> Iterator[Callable[..., Any]]:
    """``start(bench_factory, channels=None, **options)`` -> a started NI gRPC test server
    (``SimulatedDaqmxServer``); every server started in the block is stopped at its end."""
    from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer

    servers = []

    def start(bench_factory, channels=None, **options):
        server = SimulatedDaqmxServer(bench_factory, channels, **options)
        server.start()
        servers.append(server)
        return server

    try:
        yield start
    finally:
        for server in servers:
            server.stop()


@dataclass(frozen=True)
class HeldRecord:
    """A ``record`` process holding the bench (see ``record_holding_the_bench``)."""

    server: Any
    """The NI gRPC test server it records from."""
    process: subprocess.Popen
    """The ``record`` process (text pipes on stdout and stderr)."""
    bench: Any
    """Its simulated bench; ``bench.release()`` lets the end effector go."""


@contextlib.contextmanager
def record_holding_the_bench(serve: Callable[..., Any], out: Path) -> Iterator[HeldRecord]:
    """A real ``cdpr-bench record --backend ni`` of 3 s into ``out``, from a server that
    ``serve(bench_factory)`` starts, whose operator holds the end effector until
    ``bench.release()``: yielded once the record holds the bench (its hardware opened); killed
    at the block's end if still running."""
    from analysis import Model
    from daq.simulated import AS_FAST_AS_POSSIBLE, Operator, SimulatedBench

    benches = []

    def held_until_released():
        bench = SimulatedBench(Model.TMD, seed=3, speed=AS_FAST_AS_POSSIBLE, block_size=50,
                               operator=Operator(release_after_hold=False, ramp_s=0.3,
                                                 hold_s=0.0))
        benches.append(bench)
        return bench

    server = serve(held_until_released)
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "record", "--backend", "ni", "--ni-grpc",
         server.address, "--out", str(out), "--duration", "3"],
        cwd=Path(__file__).resolve().parents[1], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(3000):  # the record holds the bench once its hardware is opened
            if benches or process.poll() is not None:
                break
            time.sleep(0.01)
        assert benches, process.communicate()
        yield HeldRecord(server, process, benches[0])
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
