"""Review of one recording without a backend: what the window shows of a file (no Qt).

Complete, aborted, failed, still being written or left by a killed run: whatever the reader can
read is shown, with the validator's verdict; the settling time and the comparison with the model
come from the same functions as ``analyze`` and ``run`` use.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis import Model, Settling
from app.decay import Decay, ModelComparison, compare_with_model, measured_settling, recorded_decay
from daq.reader import RecordingFormatError, open_recording, validate_recording
from daq.recording import Event, RunStatus

DEFAULT_BAND = 0.05


@dataclass(frozen=True)
class Review:
    """One recording as the window shows it; arrays zeroed, SI."""

    path: Path
    verdict: str
    status: RunStatus
    status_message: str
    rate_hz: float
    t: np.ndarray
    signals: dict[str, np.ndarray]
    release_index: int | None
    events: tuple[Event, ...]
    model: Model | None
    title: str
    operator: str
    note: str
    band: float
    decay: Decay | None
    measured: Settling | None
    comparison: ModelComparison | None
    analysis_note: str


def load_review(path: Path | str) -> Review:
    """Read and analyse ``path``; RecordingFormatError (with the reason) for an unreadable
    file."""
    path = Path(path)
    verdict = validate_recording(path).verdict
    try:
        with open_recording(path) as rec:
            t = rec.time
            signals = {name: rec.signal(name) for name in rec.channel_names}
            settings = rec.settings
            band = float(settings.get("settle_band", DEFAULT_BAND))
            model, parameters = rec.model, rec.parameters
            decay = recorded_decay(rec)
            info = dict(status=rec.status, status_message=rec.status_message,
                        rate_hz=rec.rate_hz, release_index=rec.release_index,
                        events=tuple(rec.events), model=model,
                        title=rec.path.name,
                        operator=rec.operator, note=rec.note)
    except RecordingFormatError:
        raise
    except (OSError, KeyError, ValueError) as err:
        raise RecordingFormatError(f"{path}: cannot read: {type(err).__name__}: {err}") from err
    measured = comparison = None
    note = ""
    if decay is None:
        note = "no release in the recording: nothing to analyse"
    elif decay.t.size < 2:
        note = "too few samples after the release to analyse"
    else:
        measured = measured_settling(decay, band)
        if model is None:
            note = "the recording names no model: no comparison"
        else:
            comparison = compare_with_model(decay, model, parameters, band)
    return Review(path=path, verdict=verdict, t=t, signals=signals, band=band, decay=decay,
                  measured=measured, comparison=comparison, analysis_note=note, **info)
