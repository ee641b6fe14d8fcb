"""Recording speed: a 1200 s simulated TMD release test at "as fast as possible".

Prints how many times faster than real time the whole chain runs (simulated bench -> engine ->
live buffer -> SWMR HDF5 file; target >= 200x) and the recording's size per second of bench time.
Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_recording.py``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from analysis import Model, Parameters
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.recording import RecordingWriter, RunMetadata
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench

DECAY_S = 1200.0


def one_run(folder: Path, name: str) -> tuple[float, float, int]:
    channels = load_channel_map()
    path = folder / name

    def writer(device):
        meta = RunMetadata(software_version="bench", device=device, model=Model.TMD,
                           parameters=Parameters())
        return RecordingWriter.create(path, channels, meta)

    bench = SimulatedBench(Model.TMD, speed=AS_FAST_AS_POSSIBLE, seed=1, block_size=1000)
    acquisition = Acquisition(bench, channels, writer, AcquisitionSettings(max_duration_s=DECAY_S))
    start = time.perf_counter()
    result = acquisition.run()
    wall = time.perf_counter() - start
    bench_seconds = result.samples / channels.rate_hz
    return wall, bench_seconds, path.stat().st_size


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        one_run(Path(folder), "warm.h5")  # numba and h5py warm-up
        runs = [one_run(Path(folder), f"run{i}.h5") for i in range(3)]
    wall, seconds, size = sorted(runs)[1]
    print(f"1200 s TMD release test, 6 channels at 500 Hz ({seconds:.0f} s of bench time):")
    print(f"  wall time            {wall:.2f} s (median of 3)")
    print(f"  faster than realtime {seconds / wall:.0f}x (target >= 200x)")
    per_second = size / seconds
    print(f"  recording size       {size / 1e6:.1f} MB, {per_second / 1e3:.1f} kB per bench "
          f"second ({per_second / (6 * 500):.1f} bytes per sample and channel)")


if __name__ == "__main__":
    main()
