"""The idle monitor reads a backend into a live buffer, zeroes, records nothing, reports faults."""

import time

import numpy as np
import pytest

from analysis import Model, Parameters, cables
from app.protocol import load_protocol
from app.run_setup import BenchChoice, monitor_backend
from daq.channels import load_channel_map
from daq.errors import DeviceLostError
from daq.monitor import Monitor
from daq.simulated import Fault, FaultKind, Operator, Sensors, SimulatedBench
from tests.test_runner import ROOT

CHANNELS = load_channel_map()


def wait_for(condition, timeout=10.0):
    end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def test_the_bench_at_rest_reads_its_zero_offsets_and_pretension(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    tmd = load_protocol(ROOT / "protocols/tmd.toml")
    monitor = Monitor(monitor_backend(BenchChoice(), tmd), CHANNELS, seconds=2.0)
    monitor.start()
    try:
        wait_for(lambda: monitor.live.samples_written >= 500)
        offsets = monitor.zero(0.5)
        _, data = monitor.latest(250)
    finally:
        monitor.stop()
    assert not monitor.running and monitor.error is None and monitor.device is not None
    # the simulated lasers' zero offsets, within 2 um quantisation / noise
    expected = Sensors().laser_zero_offsets_m
    assert offsets["z1"] == pytest.approx(expected[0], abs=2e-6)
    assert offsets["z2"] == pytest.approx(expected[1], abs=2e-6)
    assert offsets["tension_1"] == 0.0  # load cells are not zeroed by the run's zero step
    assert np.max(np.abs(data[:2])) < 2e-5
    p = Parameters()
    at_rest = cables.corner_tensions(0.0, 0.0, p.k_c, p.b_c, p.T_w, p.l_o, p.f_pt)
    assert np.allclose(data[2:].mean(axis=1), at_rest, atol=0.01)
    assert list(tmp_path.iterdir()) == []  # nothing recorded


def test_zero_needs_enough_samples():
    monitor = Monitor(SimulatedBench(Model.TMD, operator=Operator(displacement_m=0.0)), CHANNELS)
    with pytest.raises(ValueError, match="samples read so far"):
        monitor.zero()


def test_a_lost_device_ends_the_monitor_with_its_error():
    bench = SimulatedBench(Model.TMD, speed=20.0, faults=[Fault(FaultKind.DEVICE_LOST, 0.5)])
    monitor = Monitor(bench, CHANNELS)
    monitor.start()
    wait_for(lambda: not monitor.running)
    assert isinstance(monitor.error, DeviceLostError)
    assert monitor.live.samples_written == 250


def test_bounded_seconds():
    with pytest.raises(ValueError, match="monitor seconds"):
        Monitor(SimulatedBench(Model.TMD), CHANNELS, seconds=1e6)
