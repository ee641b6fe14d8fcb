"""The one reader of recordings, and the validator.

Files are opened by ``daq.hdf5_file.open_for_reading``: in SWMR mode (with bounded metadata
retries) when a SWMR writer has the file open or died with it open, plainly when it was closed
cleanly. That reads complete files, files still being written (call ``refresh``) and files whose
writer died, and answers in bounded time for damaged ones.
"""

from __future__ import annotations

import enum
import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from analysis import Model, ParameterError, Parameters
from daq.adjustment import Adjustment
from daq.checklist import Checklist, ChecklistItem, ItemState
from daq.hdf5_file import HDF5FileError, first_line, open_for_reading
from daq.recording import (
    ADJUSTMENT_DTYPE,
    CHECKLIST_DTYPE,
    FORMAT_NAME,
    FORMAT_VERSION,
    Event,
    RunStatus,
)
from daq.variability import BOUNDS, BenchTruth, BenchVariability, VariabilityError


class VerdictKind(enum.Enum):
    """The class of a file's verdict; only ``COMPLETE`` is a run to analyse."""

    COMPLETE = "complete"
    INTERRUPTED = "interrupted"
    ABORTED = "aborted"
    FAILED = "failed"
    INVALID = "invalid metadata"
    TRUNCATED = "truncated"
    CORRUPT = "corrupt"
    NEWER_FORMAT = "newer format"
    NOT_A_RECORDING = "not a recording"
    MISSING = "missing"


class RecordingFormatError(ValueError):
    """A file that is not a readable cdpr-bench recording; the message says why."""

    def __init__(self, message: str, kind: VerdictKind = VerdictKind.CORRUPT):
        super().__init__(message)
        self.kind = kind


# Errors h5py raises for damaged metadata or data (a checksum, an address, a decoding that fails).
READ_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError,
               OverflowError)
_FILE_KINDS = {"not_hdf5": VerdictKind.NOT_A_RECORDING, "truncated": VerdictKind.TRUNCATED,
               "corrupt": VerdictKind.CORRUPT}
# Every recording has these from its creation on (the layout is complete before it gets its name).
REQUIRED = ("entry/status", "entry/status_message", "entry/start_time", "entry/end_time",
            "entry/events", "entry/data/time", "entry/acquisition/sample_rate",
            "entry/acquisition/samples_written", "entry/acquisition/release_index",
            "entry/acquisition/zero_offset", "entry/sample/model", "entry/sample/parameters")
SAMPLE_BYTES = 8  # f8, uncompressed: a dataset of n samples needs at least 8 n bytes of file
RANGE_MARGIN = 0.01
"""How far (a fraction of max - min) a sample may lie beyond its channel's stated range: the
engine never writes one outside it, so more is a file whose data are not what it describes."""


def _text(value: object) -> str:
    if isinstance(value, bytes | np.bytes_):
        return bytes(value).decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        return _text(value[()])
    return str(value)


class Recording:
    """A recording opened for reading. Use as a context manager."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if self.path.is_dir():
            raise RecordingFormatError(f"{self.path}: is a folder, not a recording",
                                       VerdictKind.NOT_A_RECORDING)
        if self.path.exists() and not self.path.is_file():
            raise RecordingFormatError(f"{self.path}: not a regular file (a named pipe or a "
                                       "device), not a recording", VerdictKind.NOT_A_RECORDING)
        if not self.path.is_file():
            raise RecordingFormatError(f"{self.path}: no such file", VerdictKind.MISSING)
        try:
            self._file = open_for_reading(self.path)
        except HDF5FileError as err:
            raise RecordingFormatError(f"{self.path}: {err}", _FILE_KINDS[err.kind]) from err
        try:
            self._read_layout()
        except RecordingFormatError:
            self._file.close()
            raise
        except READ_ERRORS as err:
            self._file.close()
            raise RecordingFormatError(f"{self.path}: corrupt: {first_line(err)}") from err

    def _read_layout(self) -> None:
        if self._file.attrs.get("cdpr_bench_format") != FORMAT_NAME:
            raise RecordingFormatError(f"{self.path}: not a cdpr-bench recording",
                                       VerdictKind.NOT_A_RECORDING)
        self.format_version = int(self._file.attrs["cdpr_bench_format_version"])
        if self.format_version > FORMAT_VERSION:
            raise RecordingFormatError(
                f"{self.path}: format version {self.format_version} is newer than this "
                f"program reads ({FORMAT_VERSION}); update cdpr-bench",
                VerdictKind.NEWER_FORMAT)
        missing = [name for name in REQUIRED if name not in self._file]
        if missing:
            raise RecordingFormatError(f"{self.path}: corrupt: /{missing[0]} is missing")
        self._entry = self._file["entry"]
        self._data = self._entry["data"]
        self._acq = self._entry["acquisition"]
        self.channel_names: tuple[str, ...] = tuple(
            _text(n) for n in self._acq["zero_offset"].attrs["channels"]
        )
        if self._acq["zero_offset"].shape != (len(self.channel_names),):
            raise RecordingFormatError(f"{self.path}: corrupt: zero offsets do not match the "
                                       f"{len(self.channel_names)} channels")
        size = self.path.stat().st_size
        for name in ("time", *self.channel_names):
            if name not in self._data:
                raise RecordingFormatError(f"{self.path}: corrupt: /entry/data/{name} is missing")
            dataset = self._data[name]
            if dataset.ndim != 1 or dataset.shape[0] * SAMPLE_BYTES > size:
                raise RecordingFormatError(
                    f"{self.path}: corrupt: /entry/data/{name} claims shape {dataset.shape}, "
                    f"more than the file's {size} bytes can hold")

    # -- lifecycle ----------------------------------------------------------------------------

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def refresh(self) -> None:
        """See what a writer in another process has flushed since opening."""
        for name in ("time", *self.channel_names):
            self._data[name].refresh()
        for name in ("samples_written", "release_index", "zero_offset"):
            self._acq[name].refresh()
        for name in ("events", "status", "status_message", "end_time"):
            self._entry[name].refresh()

    def _string(self, dataset: h5py.Dataset) -> str:
        """A string dataset's value; its stored length is checked first (variable-length
        strings live in HDF5's global heap, unprotected by checksums: a damaged length would
        make HDF5 allocate and fill gigabytes)."""
        if dataset.dtype.kind == "O" and dataset.shape == ():
            offset = dataset.id.get_offset()  # None for compact storage (in the checksummed header)
            if offset is not None:
                with self.path.open("rb") as stream:
                    stream.seek(offset)
                    length = int.from_bytes(stream.read(4), "little")
                if length > self.path.stat().st_size:
                    raise RecordingFormatError(
                        f"{self.path}: corrupt: {dataset.name} claims a {length}-byte string, "
                        "longer than the file")
        return _text(dataset[()])

    def __repr__(self) -> str:
        return f"<Recording {self.path} ({self.status.value}, {self.n_samples} samples)>"

    # -- state --------------------------------------------------------------------------------

    @property
    def status(self) -> RunStatus:
        return RunStatus(self._string(self._entry["status"]))

    @property
    def status_message(self) -> str:
        return self._string(self._entry["status_message"])

    @property
    def start_time(self) -> str:
        return self._string(self._entry["start_time"])

    @property
    def end_time(self) -> str:
        return self._string(self._entry["end_time"])

    @property
    def n_samples(self) -> int:
        """Samples present in every channel and the time axis (a writer that died in the middle
        of a flush may leave some datasets longer than others; the extra samples are unusable)."""
        return min(int(self._data[name].shape[0]) for name in ("time", *self.channel_names))

    @property
    def samples_written(self) -> int:
        """The writer's own counter at its last flush."""
        return int(self._acq["samples_written"][()])

    @property
    def rate_hz(self) -> float:
        return float(self._acq["sample_rate"][()])

    @property
    def release_index(self) -> int | None:
        value = int(self._acq["release_index"][()])
        return None if value < 0 else value

    @property
    def zero_offsets(self) -> dict[str, float]:
        values = self._acq["zero_offset"][()]
        return {n: float(v) for n, v in zip(self.channel_names, values, strict=True)}

    @property
    def events(self) -> list[Event]:
        return [
            Event(int(row["sample_index"]), _text(row["kind"]), _text(row["message"]))
            for row in self._entry["events"][()]
        ]

    # -- metadata -----------------------------------------------------------------------------

    @property
    def title(self) -> str:
        """``/entry/title``: for a run from a protocol, its heading (the parameters used, each
        change marked) and the repetition."""
        return self._string(self._entry["title"]) if "title" in self._entry else ""

    @property
    def model(self) -> Model | None:
        """The configuration recorded; RecordingFormatError for a name this program lacks."""
        name = self._string(self._entry["sample/model"])
        if not name:
            return None
        try:
            return Model(name)
        except ValueError:
            known = ", ".join(m.value for m in Model)
            raise RecordingFormatError(f"{self.path}: unknown model {name!r} (known: {known})",
                                       VerdictKind.INVALID) from None

    @property
    def parameters(self) -> Parameters:
        """The model's parameters; RecordingFormatError when they are not a valid set."""
        group = self._entry["sample/parameters"]
        try:
            values = {k: float(group[k][()]) for k in group}
            return Parameters.from_mapping(values)
        except (ParameterError, TypeError, ValueError) as err:
            raise RecordingFormatError(f"{self.path}: {err}", VerdictKind.INVALID) from err

    @property
    def adjustments(self) -> tuple[Adjustment, ...]:
        """The operator's changes from the protocol file's values (``/entry/sample/adjustments``;
        ``parameters`` are the values used); none for a file without the list (written before
        it existed, or not from a protocol). RecordingFormatError when the list is malformed."""
        if "sample/adjustments" not in self._entry:
            return ()
        dataset = self._entry["sample/adjustments"]
        if dataset.ndim != 1 or dataset.dtype.names != ADJUSTMENT_DTYPE.names:
            raise RecordingFormatError(
                f"{self.path}: /entry/sample/adjustments is not a list of (name, "
                "protocol_value, value, unit)", VerdictKind.INVALID)
        adjustments = tuple(Adjustment(_text(row["name"]), float(row["protocol_value"]),
                                       float(row["value"]), _text(row["unit"]))
                            for row in dataset[()])
        for a in adjustments:
            problem = _adjustment_problem(a)
            if problem:
                raise RecordingFormatError(f"{self.path}: adjustment of {a.name!r}: {problem}",
                                           VerdictKind.INVALID)
        names = [a.name for a in adjustments]
        if len(set(names)) < len(names):
            raise RecordingFormatError(f"{self.path}: a parameter is adjusted twice "
                                       f"({', '.join(names)})", VerdictKind.INVALID)
        return adjustments

    @property
    def checklist(self) -> Checklist | None:
        """The pre-run checklist as it stood at Start (``/entry/checklist``); None for a file
        without one (written before it existed, or by ``record``). RecordingFormatError when it
        is malformed."""
        if "checklist" not in self._entry:
            return None
        dataset = self._entry["checklist"]
        states = {s.value: s for s in ItemState}
        if dataset.ndim != 1 or dataset.dtype.names != CHECKLIST_DTYPE.names:
            raise RecordingFormatError(f"{self.path}: /entry/checklist is not a list of (name, "
                                       "state, value)", VerdictKind.INVALID)
        items = []
        for row in dataset[()]:
            state = states.get(_text(row["state"]))
            if state is None:
                raise RecordingFormatError(
                    f"{self.path}: /entry/checklist: state {_text(row['state'])!r} is none of "
                    f"{', '.join(states)}", VerdictKind.INVALID)
            items.append(ChecklistItem(_text(row["name"]), state, _text(row["value"])))
        return Checklist(tuple(items),
                         started_anyway=bool(dataset.attrs.get("started_anyway", 0)))

    @property
    def software_version(self) -> str:
        return _text(self._entry["program_name"].attrs["version"])

    @property
    def synchronisation(self) -> str:
        return self._string(self._acq["synchronisation"])

    @property
    def backend(self) -> str:
        return self._string(self._acq["backend"])

    @property
    def devices(self) -> dict[str, str]:
        return json.loads(self._string(self._acq["devices"]))

    @property
    def settings(self) -> dict[str, object]:
        return json.loads(self._string(self._acq["settings"]))

    @property
    def operator(self) -> str:
        """Who ran the test; empty when not given (or a file older than the field)."""
        return _text(self._entry["user/name"][()]) if "user/name" in self._entry else ""

    @property
    def note(self) -> str:
        return _text(self._entry["user/note"][()]) if "user/note" in self._entry else ""

    @property
    def ranges(self) -> dict[str, tuple[float, float, str]]:
        """Channel -> its stated measuring range (minimum, maximum, units) from
        ``/entry/instrument/<channel>``; channels whose group states none are left out."""
        group = self._entry.get("instrument")
        if not isinstance(group, h5py.Group):
            return {}
        ranges = {}
        for name in self.channel_names:
            sensor = group.get(name)
            if isinstance(sensor, h5py.Group) and {"minimum", "maximum"} <= set(sensor.attrs):
                ranges[name] = (float(sensor.attrs["minimum"]), float(sensor.attrs["maximum"]),
                                _text(sensor.attrs.get("units", "")))
        return ranges

    @property
    def calibration(self) -> dict[str, dict[str, object]]:
        """Channel -> the calibration it was scaled with (method, date, age_days at the run,
        values); empty for files written before the calibration group existed."""
        group = self._entry.get("calibration")
        if group is None:
            return {}
        return {name: {k: (_text(v) if isinstance(v, bytes | np.bytes_ | str) else v)
                       for k, v in group[name].attrs.items()}
                for name in group if isinstance(group[name], h5py.Group)}

    @property
    def protocol_name(self) -> str:
        """The name of the protocol the run followed; empty when the file holds no protocol."""
        if "protocol" not in self._entry:
            return ""
        return _text(self._entry["protocol"].attrs.get("name", ""))

    @property
    def protocol_text(self) -> str:
        return self._string(self._entry["protocol"]) if "protocol" in self._entry else ""

    @property
    def bench_truth(self) -> BenchTruth | None:
        """What the simulated bench did (``/entry/bench_truth``), None when the file has none;
        RecordingFormatError when the block is damaged."""
        if "bench_truth" not in self._entry:
            return None
        group = self._entry["bench_truth"]
        try:
            spec = json.loads(_text(group.attrs["variability"]))
            variability = BenchVariability(**{k: float(spec[k]) for k in BOUNDS},
                                           name=_text(group.attrs["variability_name"]))
            return BenchTruth.from_values({k: group[k][()] for k in group}, variability)
        except (KeyError, TypeError, ValueError, VariabilityError) as err:
            raise RecordingFormatError(f"{self.path}: damaged bench_truth block: {err}") from err

    # -- data ---------------------------------------------------------------------------------

    @property
    def time(self) -> np.ndarray:
        """Seconds since the start of acquisition."""
        return self._data["time"][: self.n_samples]

    def signal(self, name: str, *, zeroed: bool = True) -> np.ndarray:
        """One channel in SI units; by default minus the zero offset taken before the release."""
        if name not in self.channel_names:
            known = ", ".join(self.channel_names)
            raise KeyError(f"{self.path}: no channel {name!r} (has {known})")
        n = self.n_samples
        values = self._data[name][:n]
        offset = self.zero_offsets[name]
        if zeroed and np.isfinite(offset):
            values = values - offset
        return values


def open_recording(path: Path | str) -> Recording:
    return Recording(Path(path))


@dataclass(frozen=True)
class Validation:
    """The validator's verdict on one file: ``ok`` only for a complete, consistent run."""

    path: Path
    kind: VerdictKind
    verdict: str
    """One line starting with what the file is: ``complete: ...``, ``interrupted at ...``,
    ``truncated: ...``, ``corrupt: ...``, ``invalid metadata: ...``, ``not an HDF5 file``..."""
    n_samples: int = 0

    @property
    def ok(self) -> bool:
        return self.kind is VerdictKind.COMPLETE


def validate_recording(path: Path | str) -> Validation:
    """Check one file's structure, consistency, metadata and status; never raises for a bad
    file, and answers in bounded time whatever the damage."""
    path = Path(path)
    try:
        with open_recording(path) as rec:
            return _judge(rec)
    except RecordingFormatError as err:
        return Validation(path, err.kind, first_line(err).removeprefix(f"{path}: "))
    except READ_ERRORS as err:  # damage found while reading past the layout
        return Validation(path, VerdictKind.CORRUPT,
                          f"corrupt: {type(err).__name__}: {first_line(err)}")


def _judge(rec: Recording) -> Validation:
    path = rec.path
    problems = _consistency_problems(rec)
    n = rec.n_samples
    if problems:
        return Validation(path, VerdictKind.CORRUPT, "corrupt: " + "; ".join(problems), n)
    invalid = metadata_problems(rec)
    if invalid:
        return Validation(path, VerdictKind.INVALID, "invalid metadata: " + "; ".join(invalid), n)
    status = rec.status
    seconds = n / rec.rate_hz
    if status is RunStatus.RUNNING:
        return Validation(
            path, VerdictKind.INTERRUPTED,
            f"interrupted at sample {n} ({seconds:.1f} s): the writer stopped without closing "
            "the file, or is still writing it; the data up to there are readable", n,
        )
    if status is RunStatus.ABORTED:
        why = f": {rec.status_message}" if rec.status_message else ""
        return Validation(path, VerdictKind.ABORTED,
                          f"aborted at sample {n} ({seconds:.1f} s){why}", n)
    if status is RunStatus.FAILED:
        return Validation(path, VerdictKind.FAILED,
                          f"failed at sample {n} ({seconds:.1f} s): {rec.status_message}", n)
    release = rec.release_index
    released = f", release at sample {release}" if release is not None else ", no release"
    return Validation(path, VerdictKind.COMPLETE,
                      f"complete: {n} samples ({seconds:.1f} s){released}", n)


def metadata_problems(rec: Recording) -> list[str]:
    """What makes a recording's description unusable for analysis (an unknown model, a
    parameter set the models refuse, a malformed list of adjustments or one that disagrees with
    the parameters, no z1): the one judgement validate and analyze share."""
    problems = []
    try:
        if rec.model is None:
            problems.append("the recording names no model")
    except RecordingFormatError as err:
        problems.append(_invalid(err, rec.path))
    try:
        parameters = rec.parameters
    except RecordingFormatError as err:
        problems.append(_invalid(err, rec.path))
        parameters = None
    try:
        adjustments = rec.adjustments
    except RecordingFormatError as err:
        problems.append(_invalid(err, rec.path))
        adjustments = ()
    if parameters is not None:
        problems += [f"adjustment of {a.name!r} says {a.value:g} was used, the parameters "
                     f"{getattr(parameters, a.name):g}" for a in adjustments
                     if getattr(parameters, a.name) != a.value]
    if "z1" not in rec.channel_names:
        problems.append("no z1 channel")
    return problems


def _adjustment_problem(a: Adjustment) -> str:
    """Why one recorded adjustment is not a change of a known parameter ("" when it is)."""
    if a.name not in Parameters.names():
        return "not a parameter"
    if a.unit != Parameters.unit(a.name):
        return f"unit {a.unit!r}, expected {Parameters.unit(a.name)!r}"
    if a.value == a.protocol_value:
        return f"the value used {a.value!r} is the protocol's: not a change"
    for value in (a.protocol_value, a.value):
        try:
            Parameters().replace(**{a.name: value})
        except ParameterError as err:
            return str(err)
    return ""


def _invalid(err: RecordingFormatError, path: Path) -> str:
    if err.kind is not VerdictKind.INVALID:  # damage, not a description this program refuses
        raise err
    return first_line(err).removeprefix(f"{path}: ")


def _consistency_problems(rec: Recording) -> list[str]:
    problems = []
    n = rec.n_samples
    finished = rec.status is not RunStatus.RUNNING  # a dead writer may leave uneven lengths
    for name in ("time", *rec.channel_names):
        length = rec._data[name].shape[0]
        if length != n and finished:
            problems.append(f"{name} has {length} samples, the shortest dataset {n}")
    if finished and rec.samples_written != n:
        problems.append(f"counter says {rec.samples_written} samples written, file holds {n}")
    if rec.status is RunStatus.COMPLETE:
        problems += _complete_run_problems(rec)
    if n and rec.rate_hz > 0:
        t = rec.time  # reads every chunk of the time axis
        if not np.allclose(t, np.arange(n) / rec.rate_hz, rtol=0.0, atol=1e-6):
            problems.append("time axis does not match the sample rate")
        ranges = rec.ranges
        for name in rec.channel_names:
            values = rec.signal(name, zeroed=False)  # every chunk must read and pass its checksum
            bad = int(np.count_nonzero(~np.isfinite(values)))
            if bad:
                problems.append(f"channel {name} has {bad} non-finite samples")
            elif name in ranges:
                problems += _range_problems(name, values, *ranges[name])
    release = rec.release_index
    if release is not None and not 0 <= release < max(n, 1):
        problems.append(f"release index {release} outside the data")
    if not rec.rate_hz > 0:
        problems.append(f"sample rate {rec.rate_hz} is not positive")
    for event in rec.events:
        if event.sample_index < 0 or event.sample_index > n:
            problems.append(f"event {event.kind} at sample {event.sample_index} outside the data")
    return problems


def _range_problems(name: str, values: np.ndarray, low: float, high: float,
                    units: str) -> list[str]:
    """A channel's samples beyond its stated range (by more than RANGE_MARGIN of it): the
    worst one, with its index."""
    if not (np.isfinite(low) and np.isfinite(high) and low < high):
        return [f"channel {name} states the range [{low:g}, {high:g}] {units}, not a range"]
    margin = RANGE_MARGIN * (high - low)
    beyond = np.maximum(low - values, values - high)
    worst = int(np.argmax(beyond)) if values.size else 0
    if not values.size or beyond[worst] <= margin:
        return []
    return [f"channel {name} reads {values[worst]:g} {units} at sample {worst}, outside its "
            f"range [{low:g}, {high:g}] {units} (by more than {RANGE_MARGIN:.0%} of it)"]


def _truth_problems(rec: Recording) -> list[str]:
    """A simulated bench's truth block, when present, must be whole and plausible."""
    try:
        truth = rec.bench_truth
    except RecordingFormatError as err:
        return [str(err).removeprefix(f"{rec.path}: ")]
    if truth is None:
        return []
    problems = []
    if truth.repetition < 1 or not (truth.mu >= 0 and truth.f_pt > 0 and truth.hold_s >= 0):
        problems.append("bench_truth: repetition, mu, f_pt or hold_s out of range")
    if truth.release_index >= 0 and truth.release_index >= max(rec.n_samples, 1):
        problems.append(f"bench_truth: release index {truth.release_index} outside the data")
    drifts = (*truth.laser_drift_m_per_s, *truth.load_cell_drift_n_per_s)
    if len(drifts) != 6 or not all(np.isfinite(drifts)):
        problems.append("bench_truth: the drift rates are not 2 lasers and 4 load cells")
    return problems


def _complete_run_problems(rec: Recording) -> list[str]:
    """What a run that ended cleanly must also have."""
    problems = []
    if not rec.end_time:
        problems.append("complete run without an end time")
    events = rec.events
    if not events or events[-1].kind != "stop":
        problems.append("complete run whose last event is not the stop")
    indices = [e.sample_index for e in events]
    if indices != sorted(indices):
        problems.append("events out of order")
    releases = [e.sample_index for e in events if e.kind == "release"]
    if len(releases) > 1 or (releases and releases[0] != rec.release_index) or (
            not releases and rec.release_index is not None):
        problems.append("release index and release event disagree")
    for group in ("sample/parameters", "instrument"):
        if group not in rec._entry:
            problems.append(f"/entry/{group} is missing")
    unknown = sorted(set(rec.calibration) - set(rec.channel_names))
    if unknown:
        problems.append(f"/entry/calibration names channels not recorded: {', '.join(unknown)}")
    problems += _truth_problems(rec)
    if rec.format_version < 1:
        problems.append(f"format version {rec.format_version} is not valid")
    return problems
