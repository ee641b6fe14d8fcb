"""What the catalogue holds of one recording or one run folder, read from the files (the truth):
the validator's verdict (``daq.reader.validate_recording``) and the reader's metadata."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from app.catalogue.rows import RecordingRow, RunRow
from app.decay import measured_settling, recorded_decay
from app.recording_checks import READABLE
from daq.reader import (
    READ_ERRORS,
    Recording,
    RecordingFormatError,
    open_recording,
    validate_recording,
)

SUMMARY = "summary.json"
REPORT = "report.md"
DEFAULT_BAND = 0.05
"""The settling band of a recording whose settings name none."""


@dataclass(frozen=True)
class Unindexed:
    """A file the catalogue cannot hold: validate's verdict on it."""

    path: Path
    verdict: str


class SummaryError(ValueError):
    """A run's summary.json that does not read as one: the reason, one line."""


def read_summary(folder: Path) -> dict:
    """The run's summary.json as a JSON object; SummaryError saying why it is not one (cannot
    be read, not UTF-8, a byte-order mark, not JSON, nested too deep, not an object)."""
    path = folder / SUMMARY
    try:
        data = path.read_bytes()
    except OSError as err:
        raise SummaryError(f"cannot be read ({err.strerror or type(err).__name__})") from None
    if data.startswith(b"\xef\xbb\xbf"):
        raise SummaryError("begins with a byte-order mark; save it as UTF-8 without one")
    try:
        summary = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise SummaryError(f"is not UTF-8 (byte {err.start}); save it as UTF-8") from None
    except RecursionError:
        raise SummaryError("is nested too deep to read") from None
    except ValueError as err:
        raise SummaryError(f"is not JSON ({str(err).splitlines()[0]})") from None
    if not isinstance(summary, dict):
        raise SummaryError("is not a JSON object")
    return summary


def _objects(value: object) -> list[dict]:
    """The JSON objects in ``value`` when it is a list (none otherwise)."""
    return [v for v in value if isinstance(v, dict)] if isinstance(value, list) else []


def _run_summary(folder: Path) -> dict:
    """The run's summary.json when it reads as a run's (a status, whether all passed, a list
    of protocols); SummaryError saying why not."""
    summary = read_summary(folder)
    for key in ("status", "all_passed", "protocols"):
        if key not in summary:
            raise SummaryError(f"has no '{key}'")
    if not isinstance(summary["protocols"], list) or not all(
            isinstance(p, dict) for p in summary["protocols"]):
        raise SummaryError("'protocols' is not a list of objects")
    if not isinstance(summary["all_passed"], bool):
        raise SummaryError("'all_passed' is not true or false")
    return summary


def run_verdicts(folder: Path) -> dict[str, str]:
    """File name -> the repetition's verdict, from the run's summary.json (empty without, or
    when it does not read as a run's; an entry that is not an object is passed over)."""
    try:
        summary = _run_summary(folder)
    except SummaryError:
        return {}
    verdicts = {}
    for protocol in summary["protocols"]:
        for repetition in _objects(protocol.get("repetitions")):
            for attempt in _objects(repetition.get("attempts", [repetition])):
                path, verdict = attempt.get("path"), attempt.get("verdict")
                if isinstance(path, str) and path and isinstance(verdict, str):
                    verdicts[Path(path).name] = verdict
    return verdicts


def recording_row(path: Path, verdict: str | None = None) -> RecordingRow | Unindexed:
    """The row of the recording at ``path``, with the run's ``verdict`` (None: read from the
    summary.json beside it, if any); Unindexed for a file whose layout does not read (damaged,
    not a recording, newer format). Never raises for a bad file."""
    path = Path(path).absolute()
    validation = validate_recording(path)
    if validation.kind not in READABLE:
        return Unindexed(path, validation.verdict)
    in_run = bool(verdict) or (path.parent / SUMMARY).is_file()  # a run's verdict: in a run
    if verdict is None:
        verdict = run_verdicts(path.parent).get(path.name, "")
    try:
        stat = path.stat()
        with open_recording(path) as rec:
            fields = _metadata(rec)
    except (RecordingFormatError, *READ_ERRORS) as err:
        return Unindexed(path, f"cannot be read: {str(err).splitlines()[0]}")
    return RecordingRow(path=str(path), size=stat.st_size, mtime=stat.st_mtime,
                        kind=validation.kind.value, validation=validation.verdict,
                        verdict=verdict, run_folder=str(path.parent) if in_run else "",
                        **fields)


def _metadata(rec: Recording) -> dict[str, object]:
    """Every indexed field the file holds; a field the file describes wrongly (an invalid
    model or parameter set, validate says which) is left empty."""
    model = _or_empty(lambda: rec.model.value if rec.model is not None else "", "")
    parameters = _or_empty(lambda: _used(rec), {})
    adjustments = _or_empty(lambda: [a.as_json() for a in rec.adjustments], [])
    protocol_text = rec.protocol_text
    decay = recorded_decay(rec) if "z1" in rec.channel_names else None
    settings = rec.settings
    band = float(settings.get("settle_band", DEFAULT_BAND) or DEFAULT_BAND)
    settling = measured_settling(decay, band) if decay is not None else None
    start = _utc(rec.start_time)
    identity = json.dumps([start, rec.title, model, parameters, protocol_text,
                           rec.n_samples], sort_keys=True)
    return dict(
        file_id=hashlib.sha256(identity.encode()).hexdigest(),
        model=model, protocol=rec.protocol_name,
        protocol_sha256=(hashlib.sha256(protocol_text.encode()).hexdigest()
                         if protocol_text else ""),
        parameters=parameters, adjustments=json.dumps(adjustments),
        operator=rec.operator, note=rec.note, start_time=start,
        duration_s=rec.n_samples / rec.rate_hz if rec.rate_hz > 0 else None,
        release_m=float(decay.z1[0] - decay.z_eq) if decay is not None else None,
        settling_time_s=settling.time_s if settling is not None and settling.settled else None,
        backend=rec.backend, hardware=json.dumps(rec.devices, sort_keys=True),
        software_version=rec.software_version, title=rec.title,
    )


def _or_empty(read, empty):
    try:
        return read()
    except RecordingFormatError:
        return empty


def _utc(text: str) -> str:
    """An ISO time as UTC with milliseconds (how queries compare them); as written if not."""
    try:
        moment = dt.datetime.fromisoformat(text)
    except ValueError:
        return text
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=dt.UTC)
    try:
        return moment.astimezone(dt.UTC).isoformat(timespec="milliseconds")
    except OverflowError:  # within a day of year 1 or 9999: beyond UTC's calendar
        return text


def run_row(folder: Path) -> RunRow:
    """The row of a run folder from its summary.json; SummaryError saying why it has none."""
    folder = Path(folder).absolute()
    summary = _run_summary(folder)
    try:
        return RunRow(folder=str(folder), summary=str(folder / SUMMARY),
                      report=str(folder / REPORT) if (folder / REPORT).is_file() else "",
                      status=str(summary["status"]), all_passed=summary["all_passed"],
                      protocols=", ".join(str(p.get("name", "")) for p in summary["protocols"]),
                      operator=str(summary.get("operator", "")),
                      note=str(summary.get("note", "")),
                      started=_utc(str(summary.get("started", ""))),
                      finished=_utc(str(summary.get("finished", ""))),
                      software_version=str(summary.get("software_version", "")))
    except ValueError as err:  # a number too long to write as text
        raise SummaryError(str(err).splitlines()[0]) from None


def _used(rec: Recording) -> dict[str, float]:
    """The parameters the recording's model uses (all of them when it names none): a free
    vibration's file also holds the damper's defaults, which had no effect."""
    values = rec.parameters.as_dict()
    model = rec.model
    return values if model is None else {n: values[n] for n in model.parameter_names}
