"""Model identification as a script: recordings in, fitted parameters and a check out.

Run: ``.venv/bin/python examples/identify_from_recordings.py [RECORDING.h5 ...]``. Without
arguments it first records four simulated release tests (free, TMD, ETMD at 5 and 100 ohm) from a
bench whose parameters differ from Table 1, then identifies them starting from Table 1.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from analysis import DecayRecord, Model, Parameters, identify, simulated_settling_time
from app.decay import recorded_decay
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.reader import open_recording
from daq.recording import RecordingWriter, RunMetadata
from daq.simulated import AS_FAST_AS_POSSIBLE, Sensors, SimulatedBench

BENCH_TRUTH = Parameters(k_c=23_500.0, b_c=95.0, mu=0.08, b_a=0.45, C_em=2.4)


def record_examples(folder: Path) -> list[Path]:
    """Four release tests on the simulated bench (0.01 mm laser noise)."""
    channels = load_channel_map()
    paths = []
    for name, model, r_l in (("free", Model.FREE, 20.0), ("tmd", Model.TMD, 20.0),
                             ("etmd_5", Model.ETMD, 5.0), ("etmd_100", Model.ETMD, 100.0)):
        chans = channels if model.has_damper else channels.without("z2")
        truth = BENCH_TRUTH.replace(R_l=r_l)
        path = folder / f"{name}.h5"

        def writer(device, path=path, chans=chans, model=model, truth=truth):
            return RecordingWriter.create(path, chans, RunMetadata(
                software_version="example", device=device, model=model, parameters=truth))

        bench = SimulatedBench(model, truth, sensors=Sensors(laser_noise_m=1e-5),
                               speed=AS_FAST_AS_POSSIBLE, seed=len(paths), block_size=1000)
        Acquisition(bench, chans, writer, AcquisitionSettings(max_duration_s=600.0)).run()
        paths.append(path)
    return paths


def main(paths: list[Path]) -> None:
    fitted = ("k_c", "b_c", "mu", "b_a", "C_em")
    records = []
    for path in paths:
        with open_recording(path) as rec:
            decay = recorded_decay(rec)
            # known settings from the file; the fitted ones start from Table 1
            start = rec.parameters.replace(**{n: getattr(Parameters(), n) for n in fitted})
            records.append(DecayRecord(rec.model, start, decay.t, decay.z1, decay.z2, path.stem))
    result = identify(records, fitted)
    print(f"converged: {result.success} ({result.evaluations} model evaluations)")
    for name in fitted:
        print(f"  {name:5s} = {result.values[name]:.6g} ± {result.stderr[name]:.2g} "
              f"{Parameters.unit(name)}   (bench truth of the example: "
              f"{getattr(BENCH_TRUTH, name):g})")
    for warning in result.warnings:
        print("  warning:", warning)
    tmd = simulated_settling_time(Model.TMD, result.parameters)
    print(f"identified model: TMD settling time {tmd.time_s:.2f} s")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main([Path(a) for a in sys.argv[1:]])
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(record_examples(Path(tmp)))
