"""Identification and batch analysis speed.

1. The joint fit of four 1200 s runs (free, TMD, ETMD at 5 and 100 ohm; 0.01 mm noise, 0.002 mm
   quantisation, 0.02 mm zero offset) from Table 1: wall time (target under a minute) and the
   errors against the truth.
2. ``analyze`` throughput: recordings per second on a folder of simulated release tests.
Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_identification.py``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from analysis import Model, Parameters, identify, simulate
from analysis.identification import DecayRecord
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.recording import RecordingWriter, RunMetadata
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench

TRUTH = Parameters(k_c=22_000.0, b_c=80.0, mu=0.12, b_a=0.35, C_em=3.0)


def joint_fit() -> None:
    rng = np.random.default_rng(1)
    records = []
    for name, model, r_l in (("free", Model.FREE, 20.0), ("tmd", Model.TMD, 20.0),
                             ("etmd_5", Model.ETMD, 5.0), ("etmd_100", Model.ETMD, 100.0)):
        run = simulate(model, TRUTH.replace(R_l=r_l), duration=1200.0)

        def measure(z, offset):
            return np.round((z + offset + rng.normal(0, 1e-5, z.size)) / 2e-6) * 2e-6

        z2 = measure(run.z2, -2e-5) if run.z2 is not None else None
        records.append(DecayRecord(model, Parameters(R_l=r_l), run.t, measure(run.z1, 2e-5),
                                   z2, name))
    start = time.perf_counter()
    result = identify(records)
    wall = time.perf_counter() - start
    print(f"joint fit of 4 x 1200 s runs: {wall:.1f} s (target < 60 s), "
          f"{result.evaluations} model evaluations, converged: {result.success}")
    for name in result.names:
        truth = getattr(TRUTH, name)
        error = (result.values[name] - truth) / truth
        print(f"  {name:5s} {result.values[name]:.6g} (truth {truth:g}, error {error:+.3%}, "
              f"stderr {result.stderr[name]:.2g})")


def analyze_throughput(n: int = 8) -> None:
    channels = load_channel_map()
    with tempfile.TemporaryDirectory() as folder:
        for k in range(n):
            path = Path(folder) / f"run{k}.h5"

            def writer(device, path=path):
                return RecordingWriter.create(path, channels, RunMetadata(
                    software_version="bench", device=device, model=Model.TMD,
                    parameters=Parameters()))

            bench = SimulatedBench(Model.TMD, speed=AS_FAST_AS_POSSIBLE, seed=k, block_size=1000)
            Acquisition(bench, channels, writer, AcquisitionSettings(
                stop_when_settled=True, settle_margin_s=30.0)).run()
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "app.cli", "analyze", folder], check=False,
                       capture_output=True)
        wall = time.perf_counter() - start
    print(f"analyze: {n} recordings of about 390 s in {wall:.1f} s = {n / wall:.1f} recordings/s "
          "(including the start of the process)")


if __name__ == "__main__":
    joint_fit()
    analyze_throughput()
