"""Review of one recording without a backend: what the window shows of a file (no Qt).

Whatever the file, ``load_review`` answers with a ``Review`` led by the validator's verdict (its
kind and line). A file whose data read (complete, still being written or left by a killed run,
aborted, failed, or with a description the models refuse) also gives the run's description and
its decay; only a record that ended cleanly or is still being written, with a decay long enough
to estimate its equilibrium, gets a settling time and the comparison with the model, from the
same functions as ``analyze`` and ``run`` use. Called in a worker thread: it only reads.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol, TypeVar

from analysis import Model, Parameters, Settling
from app.decay import Decay, ModelComparison, compare_with_model, measured_settling, recorded_decay
from daq.checklist import Checklist
from daq.hdf5_file import first_line
from daq.reader import (
    READ_ERRORS,
    Recording,
    RecordingFormatError,
    VerdictKind,
    open_recording,
    validate_recording,
)
from daq.recording import Event

T = TypeVar("T")


class ParameterChange(Protocol):
    """One change of a parameter from the protocol, as ``Recording.adjustments`` lists it."""

    name: str

    def describe(self) -> str:
        """``k_a = 20 N/m (protocol: 12 N/m)``."""
        ...

DEFAULT_BAND = 0.05
READABLE = frozenset({VerdictKind.COMPLETE, VerdictKind.INTERRUPTED, VerdictKind.ABORTED,
                      VerdictKind.FAILED, VerdictKind.INVALID})
"""The kinds whose data read: the others are only their verdict."""
ANALYSED = frozenset({VerdictKind.COMPLETE, VerdictKind.INTERRUPTED})
"""The kinds whose decay is analysed: a failed or aborted run's decay is cut short by its end."""
MIN_COMPARED_DECAY_S = 10.0
"""The shortest decay compared with the model: its equilibrium is estimated from its last tenth,
which must span a few of the bench's oscillations (about 0.4 s each)."""


@dataclass(frozen=True)
class RunDescription:
    """What the recording says about its run; the model or parameters are None where the file
    names none or a set the models refuse (the verdict says which)."""

    protocol_name: str
    title: str
    model: Model | None
    parameters: Parameters | None
    adjustments: tuple[ParameterChange, ...] | None
    """The operator's changes from the protocol; None where the reader does not list them."""
    operator: str
    note: str
    start_time: str
    status_message: str
    checklist: Checklist | None = None
    """The pre-run checklist the run started with; None where the file holds none (``record``,
    an older file) or a malformed one (the verdict says so)."""


@dataclass(frozen=True)
class Review:
    """One recording as the window shows it; arrays zeroed, SI. ``run`` and the data are None
    and empty for a file that does not read (its kind says why)."""

    path: Path
    kind: VerdictKind
    verdict: str
    """The validator's line (``complete: ...``, ``truncated: ...``)."""
    run: RunDescription | None = None
    n_samples: int = 0
    rate_hz: float = 0.0
    events: tuple[Event, ...] = ()
    band: float = DEFAULT_BAND
    decay: Decay | None = None
    """From the release on; about the equilibrium when analysed, else about the zero taken at
    rest before the release (a short record's tail is no equilibrium)."""
    measured: Settling | None = None
    comparison: ModelComparison | None = None
    analysis_note: str = ""
    """Why the decay is not (fully) analysed; empty when it is."""

    @property
    def readable(self) -> bool:
        return self.run is not None


def load_review(path: Path | str) -> Review:
    """Judge and read ``path``; never raises for a bad file (the Review's kind says what it
    is)."""
    path = Path(path)
    validation = validate_recording(path)
    review = Review(path=path, kind=validation.kind, verdict=validation.verdict)
    if validation.kind not in READABLE:
        return review
    try:
        with open_recording(path) as rec:
            return _read(rec, review)
    except (RecordingFormatError, *READ_ERRORS) as err:  # damage the validator did not reach
        return replace(review, kind=VerdictKind.CORRUPT, verdict=f"corrupt: {first_line(err)}")


def _read(rec: Recording, review: Review) -> Review:
    band = float(rec.settings.get("settle_band", DEFAULT_BAND))
    run = RunDescription(
        protocol_name=rec.protocol_name, title=rec.title,
        model=_or_none(lambda: rec.model), parameters=_or_none(lambda: rec.parameters),
        adjustments=_adjustments(rec), operator=rec.operator, note=rec.note,
        start_time=rec.start_time, status_message=rec.status_message,
        checklist=_or_none(lambda: rec.checklist))
    review = replace(review, run=run, n_samples=rec.n_samples, rate_hz=rec.rate_hz,
                     events=tuple(rec.events), band=band)
    if "z1" not in rec.channel_names:
        return replace(review, analysis_note="no z1 channel: nothing to plot or analyse")
    decay = recorded_decay(rec)
    if decay is None:
        return replace(review, analysis_note="no release in the recording: nothing to plot or "
                                             "analyse")
    review = replace(review, decay=decay)
    if review.kind in ANALYSED:
        return _analyse(review, decay, run)
    return _not_analysed(review, decay)


def _analyse(review: Review, decay: Decay, run: RunDescription) -> Review:
    assert run.model is not None and run.parameters is not None  # else the kind is INVALID
    length = float(decay.t[-1])
    if length < MIN_COMPARED_DECAY_S:
        return replace(review, decay=_about_rest(decay), analysis_note=(
            f"only {length:.1f} s of decay: too short to analyse (at least "
            f"{MIN_COMPARED_DECAY_S:g} s to estimate the equilibrium); not compared with the "
            "model"))
    measured = measured_settling(decay, review.band)
    comparison = compare_with_model(decay, run.model, run.parameters, review.band)
    return replace(review, measured=measured, comparison=comparison)


def _not_analysed(review: Review, decay: Decay) -> Review:
    """A failed, aborted or invalid record: its decay is shown, neither timed nor compared."""
    length = f"{decay.t[-1]:.1f} s"
    note = {
        VerdictKind.FAILED: f"the run failed {length} after the release: its decay is cut "
                            "short, so it has no settling time and is not compared with the "
                            "model",
        VerdictKind.ABORTED: f"the run was aborted {length} after the release: its decay is "
                             "cut short, so it has no settling time and is not compared with "
                             "the model",
        VerdictKind.INVALID: "the run's description is not valid (see the verdict): its decay "
                             "is shown, neither timed nor compared with the model",
    }[review.kind]
    return replace(review, decay=_about_rest(decay), analysis_note=note)


def _about_rest(decay: Decay) -> Decay:
    """The decay about the zero taken at rest before the release: a record that is not
    analysed has no estimate of its equilibrium."""
    return replace(decay, z_eq=0.0)


def _or_none(read: Callable[[], T]) -> T | None:
    """What ``read()`` gives, or None where the recording's description is refused (the
    validator has said why)."""
    try:
        return read()
    except RecordingFormatError:
        return None


def _adjustments(rec: Recording) -> tuple[ParameterChange, ...] | None:
    """The operator's changes from the protocol, where the reader lists them (through
    ``getattr``: a reader without ``Recording.adjustments`` gives None, one with it the
    list)."""
    adjustments: Sequence[ParameterChange] | None = getattr(rec, "adjustments", None)
    return None if adjustments is None else tuple(adjustments)
