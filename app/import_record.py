"""A decay recorded by other software (CSV, TDMS) as a normal recording, marked as imported.

The source is read (``app.import_sources``: its channels and a uniform time base), converted to
SI, checked for what the bench can produce (``app.plausibility``), and written as a complete
recording (:func:`write_imported`) whose release is the first sample of the largest |z1| unless
a time is given.
Refusals are UsageErrors naming the file and the likely cause.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis import Model, Parameters
from app import __version__
from app.catalogue.hook import CatalogueWriter
from app.errors import UsageError
from app.import_sources import CHANNEL_ORDER, read_csv, read_tdms, time_base
from app.plausibility import check_record
from daq.backend import Block, DeviceInfo
from daq.channels import ChannelKind, ChannelMap, ChannelSpec
from daq.errors import RecordingError
from daq.recording import Event, RecordingWriter, RunMetadata, RunStatus

MIN_SAMPLES = 10


@dataclass(frozen=True)
class ImportedRecord:
    """What was written: the recording, its size, rate, release and channels."""

    path: Path
    samples: int
    rate_hz: float
    release_index: int
    channels: list[str]
    model: Model


def import_record(source: Path, out: Path, model: Model, parameters: Parameters,
                  bench: ChannelMap, *, mapping: Sequence[str] = (), length_scale: float = 1.0,
                  time_scale: float = 1.0, release_time: float | None = None,
                  rate_hz: float | None = None,
                  catalogue: CatalogueWriter | None = None) -> ImportedRecord:
    """Write the decay in ``source`` (``.tdms`` with ``mapping``, else CSV) into the new
    recording ``out``, made with ``model`` and ``parameters``.

    ``length_scale`` and ``time_scale`` turn the source's z and time values into m and s;
    ``rate_hz`` (Hz) overrides the source's time base (``app.import_sources.time_base``);
    ``release_time`` (source time units) is the release, default the first sample of the
    largest |z1|. The record must fit ``bench``'s channel ranges (``app.plausibility``).
    ``catalogue`` indexes the written recording."""
    if not source.is_file():
        what = ("a folder, not a CSV or TDMS file" if source.is_dir() else
                "not a regular file (a named pipe or a device): name a CSV or TDMS file"
                if source.exists() else "no such file")
        raise UsageError(f"{source}: {what}")
    if source.suffix.lower() == ".tdms":
        record = read_tdms(source, mapping, need_interval=rate_hz is None)
    else:
        record = read_csv(source, need_time=rate_hz is None)
    n = record.samples
    if n < MIN_SAMPLES:
        raise UsageError(f"{source}: {n} sample{'' if n == 1 else 's'}, "
                         f"at least {MIN_SAMPLES} needed")
    first, dt = time_base(source, record, time_scale, rate_hz)
    time = first + dt * np.arange(n)
    channels = {name: v * (length_scale if name.startswith("z") else 1.0)
                for name, v in record.channels.items()}
    if "z2" in channels and not model.has_damper:
        raise UsageError("a z2 column needs a damper: --model tmd or etmd")
    if release_time is None:
        release = int(np.argmax(np.abs(channels["z1"])))  # first sample of the largest |z1|
    else:
        position = (release_time * time_scale - first) / dt
        if not -0.5 <= position < n - 1.5:
            digits = max(0, 1 - math.floor(math.log10(dt)))  # one more than the interval's
            ends = (f"{round(t / time_scale, digits) + 0.0:g}" for t in (time[0], time[-1]))
            raise UsageError(f"--release-time {release_time:g}: outside the record "
                             f"({' to '.join(ends)} s)")
        release = round(position)
    check_record(str(source), time, channels, release, model, parameters, bench)
    names = [c for c in CHANNEL_ORDER if c in channels]
    write_imported(out, source, model, parameters, 1.0 / dt, first, channels, names, release)
    if catalogue is not None:
        catalogue.add_recording(out)
    return ImportedRecord(out, n, 1.0 / dt, release, names, model)


def write_imported(out: Path, source: Path, model: Model, parameters: Parameters,
                   rate_hz: float, first_time_s: float, channels: dict[str, np.ndarray],
                   names: list[str], release: int) -> None:
    """Create the recording ``out`` of a checked record (SI ``channels`` in the order of
    ``names``, ``release`` its index), complete and marked as imported from ``source``."""
    specs = []
    for name in names:
        laser = name.startswith("z")
        span = float(np.max(np.abs(channels[name]))) or 1.0
        specs.append(ChannelSpec(
            name=name, kind=ChannelKind.LASER if laser else ChannelKind.LOAD_CELL,
            physical_channel=f"imported/{name}", units="m" if laser else "N",
            minimum=-2 * span, maximum=2 * span, resolution=1e-9, zero=False,
            description=f"imported from {source.name}",
        ))
    channel_map = ChannelMap(tuple(specs), rate_hz, "imported", str(source))
    meta = RunMetadata(
        software_version=__version__,
        device=DeviceInfo(backend="imported", synchronisation="as recorded by the source"),
        model=model, parameters=parameters, title=f"imported {model.value} decay",
        imported_from=str(source.resolve()),
        settings={"source": str(source), "source_time_of_first_sample_s": first_time_s},
    )
    try:
        with RecordingWriter.create(out, channel_map, meta) as writer:
            writer.append(Block(0, np.vstack([channels[n] for n in names])))
            writer.set_zero_offsets(dict.fromkeys(names, 0.0))
            writer.add_event(Event(0, "imported", f"from {source.name}"))
            writer.set_release(release)
            writer.close(RunStatus.COMPLETE, "imported")
    except RecordingError as err:
        raise UsageError(str(err)) from err
