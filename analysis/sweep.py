"""Settling-time grids over model parameters, mapped over any ``concurrent.futures`` executor.

One point is one simulated release (exact stick-slip, the energy early stop), its settling time,
its stick/slip switch count and the share of the dissipated energy that the damper took.
Points are evaluated in chunks (one task a chunk) so that a task is about a second of work.

>>> spec = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 8.0, 16.0, 3),))
>>> result = run_sweep(spec)
>>> result.settling_time_s.shape
(3,)
"""

from __future__ import annotations

import contextlib
import enum
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, Executor, Future, wait
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from analysis.dissipation import tallied_dissipation
from analysis.grid import MAX_AXES, MAX_GRID_POINTS, GridAxis, GridError, check_point_cost
from analysis.models import Model
from analysis.parameters import Parameters
from analysis.settling import DEFAULT_BAND
from analysis.simulation import SimulationError, simulate_tally
from analysis.simulation_defaults import DEFAULT_DURATION_S, DEFAULT_RATE_HZ

TASK_SECONDS = 1.0
"""Work aimed at per task (chunk of points)."""
GRACE_SECONDS = 30.0
"""How long an interrupted sweep waits for the chunks already running."""


class PointStatus(enum.IntEnum):
    """State of one grid point (stored as these integers)."""

    PENDING = 0
    SETTLED = 1
    NOT_SETTLED = 2
    """The energy bound did not prove settling within the duration."""
    FAILED = 3
    """The simulation refused the point (too stiff, chattering)."""


STATUS_CODES = [int(s) for s in PointStatus]


@dataclass(frozen=True)
class PointResult:
    """Outcome of one grid point (flat index into the grid)."""

    index: int
    settling_time_s: float
    status: PointStatus
    switches: int
    damper_share: float
    """Fraction of the energy dissipated until the run stopped that the damper dissipated."""
    stroke_m: float = math.nan
    """The damper's largest ``|z1 - z2|`` over the decay (m; ``Tally.stroke_m``)."""
    simulated_s: float = math.nan
    """How long a decay was simulated (s)."""
    gave_up: bool = False
    """Stopped outside the band later than ``give_up_s`` (``NOT_SETTLED``: the settling time
    exceeds it)."""


@dataclass(frozen=True)
class SweepSpec:
    """A grid study: ``model`` with ``base`` parameters, one or two axes, the release and band."""

    model: Model
    base: Parameters
    axes: tuple[GridAxis, ...]
    z1_0: float = 0.03
    band: float = DEFAULT_BAND
    duration: float = DEFAULT_DURATION_S
    rate: float = DEFAULT_RATE_HZ

    def __post_init__(self) -> None:
        if not 1 <= len(self.axes) <= MAX_AXES:
            raise GridError(f"a sweep has 1 to {MAX_AXES} grid axes, got {len(self.axes)}")
        names = [a.name for a in self.axes]
        if len(set(names)) != len(names):
            raise GridError(f"grid axis {names[0]!r} given twice")
        for axis in self.axes:
            axis.check(self.model)
        if self.size > MAX_GRID_POINTS:
            raise GridError(f"{self.size} grid points: at most {MAX_GRID_POINTS}")
        if not math.isfinite(self.z1_0) or self.z1_0 == 0.0:
            raise GridError(f"z1_0 = {self.z1_0!r}: must be a non-zero displacement in m")
        if not 0.0 < self.band < 1.0:
            raise GridError(f"band = {self.band!r}: must be a fraction in (0, 1)")
        for name in ("duration", "rate"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise GridError(f"{name} = {value!r}: must be finite and > 0")
        check_point_cost(self.model, self.base, {a.name: (a.start, a.stop) for a in self.axes},
                         z1_0=self.z1_0, duration=self.duration, rate=self.rate)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.n for a in self.axes)

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def parameters_at(self, index: int) -> Parameters:
        """The parameters of grid point ``index`` (flat, C order)."""
        position = np.unravel_index(index, self.shape)
        return self.base.replace(**{
            a.name: float(a.values[k]) for a, k in zip(self.axes, position, strict=True)
        })

    def as_dict(self) -> dict[str, object]:
        return {"model": self.model.value, "parameters": self.base.as_dict(),
                "axes": [a.as_dict() for a in self.axes], "z1_0": self.z1_0, "band": self.band,
                "duration": self.duration, "rate": self.rate}

    @classmethod
    def from_dict(cls, data: object) -> SweepSpec:
        """From ``as_dict``'s form, strictly (a hand-edited file): every key present, none
        unknown, each value of its type; GridError naming the key otherwise."""
        spec = _exact_keys(data, SPEC_KEYS, "spec")
        try:
            model = Model(spec["model"])
        except ValueError:
            raise GridError(f"spec model {spec['model']!r}: not one of "
                            f"{', '.join(m.value for m in Model)}") from None
        parameters = spec["parameters"]
        if not isinstance(parameters, dict):
            raise GridError("spec parameters: not an object of name: value")
        base = Parameters.from_mapping({
            name: _number(value, f"spec parameter {name}") for name, value in parameters.items()})
        if not isinstance(spec["axes"], list):
            raise GridError("spec axes: not a list")
        axes = []
        for item in spec["axes"]:
            axis = _exact_keys(item, AXIS_KEYS, "spec axis")
            if not isinstance(axis["name"], str) or not isinstance(axis["log"], bool):
                raise GridError(f"spec axis {axis['name']!r}: name must be text, log true or "
                                "false")
            n = axis["n"]
            if not isinstance(n, int) or isinstance(n, bool):
                raise GridError(f"spec axis {axis['name']} n = {n!r}: not an integer")
            axes.append(GridAxis(axis["name"], _number(axis["start"], "spec axis start"),
                                 _number(axis["stop"], "spec axis stop"), n, axis["log"]))
        return cls(model, base, tuple(axes),
                   *(_number(spec[key], f"spec {key}") for key in SPEC_KEYS[3:]))


SPEC_KEYS = ("model", "parameters", "axes", "z1_0", "band", "duration", "rate")
"""The keys of ``SweepSpec.as_dict``, in the order of the fields after the axes."""
AXIS_KEYS = ("name", "start", "stop", "n", "log")


def _exact_keys(data: object, keys: tuple[str, ...], what: str) -> dict:
    if not isinstance(data, dict):
        raise GridError(f"{what}: not an object of {', '.join(keys)}")
    unknown = sorted(set(data) - set(keys))
    if unknown:
        raise GridError(f"{what}: unknown key {unknown[0]!r}")
    missing = [k for k in keys if k not in data]
    if missing:
        raise GridError(f"{what}: no {missing[0]!r}")
    return data


def _number(value: object, what: str) -> float:
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise GridError(f"{what} = {value!r}: not a number")
    return float(value)


@dataclass(frozen=True)
class SweepResult:
    """Per-point arrays of a sweep, shape ``spec.shape``; pending points are NaN / PENDING."""

    spec: SweepSpec
    settling_time_s: np.ndarray
    status: np.ndarray
    switches: np.ndarray
    damper_share: np.ndarray
    elapsed_s: float = field(default=0.0, compare=False)
    """Wall time of the computation that produced the result (s), a resume's included."""

    def __post_init__(self) -> None:
        # a result owns writable arrays of its own: ``store`` fills them in place, whatever
        # handed them in (a file reader's read-only views, say)
        shape = self.spec.shape
        for name, dtype in (("settling_time_s", np.float64), ("status", np.int8),
                            ("switches", np.int64), ("damper_share", np.float64)):
            given = np.asarray(getattr(self, name))
            if given.shape != shape:
                raise ValueError(f"{name} has shape {given.shape}, the grid {shape}")
            if name == "status" and not np.all(np.isin(given, STATUS_CODES)):
                bad = sorted(set(given[~np.isin(given, STATUS_CODES)].tolist()))
                raise ValueError(f"status {bad[0]!r}: not one of "
                                 + ", ".join(f"{int(c)} {c.name.lower()}" for c in PointStatus))
            object.__setattr__(self, name, np.array(given, dtype=dtype))
        settled = self.status == PointStatus.SETTLED
        if not np.all(np.isfinite(self.settling_time_s[settled])):
            raise ValueError("a point marked settled has no finite settling time")

    @classmethod
    def empty(cls, spec: SweepSpec) -> SweepResult:
        return cls(spec, np.full(spec.shape, np.nan),
                   np.full(spec.shape, PointStatus.PENDING, dtype=np.int8),
                   np.full(spec.shape, -1, dtype=np.int64), np.full(spec.shape, np.nan))

    @property
    def pending(self) -> np.ndarray:
        """Flat indices of the points not yet computed."""
        return np.flatnonzero(self.status.ravel() == PointStatus.PENDING)

    @property
    def complete(self) -> bool:
        return self.pending.size == 0

    def store(self, point: PointResult) -> None:
        position = np.unravel_index(point.index, self.spec.shape)
        self.settling_time_s[position] = point.settling_time_s
        self.status[position] = point.status
        self.switches[position] = point.switches
        self.damper_share[position] = point.damper_share

    def with_elapsed(self, seconds: float) -> SweepResult:
        return SweepResult(self.spec, self.settling_time_s, self.status, self.switches,
                           self.damper_share, seconds)


def evaluate_point(model: Model, parameters: Parameters, *, z1_0: float = 0.03,
                   band: float = DEFAULT_BAND, duration: float = DEFAULT_DURATION_S,
                   rate: float = DEFAULT_RATE_HZ, index: int = 0,
                   give_up_s: float = math.inf) -> PointResult:
    """Settling time, switches and damper share of one release (the same simulation and verdict
    as ``simulated_settling_time``); given up outside the band after ``give_up_s``."""
    try:
        tally = simulate_tally(model, parameters, z1_0=z1_0, band=band, duration=duration,
                               rate=rate, give_up_s=give_up_s)
    except SimulationError:
        return PointResult(index, math.nan, PointStatus.FAILED, -1, math.nan)
    settling = tally.settling()
    status = PointStatus.SETTLED if settling.settled else PointStatus.NOT_SETTLED
    return PointResult(index, settling.time_s, status, tally.ends.switches,
                       tallied_dissipation(tally).damper_share, tally.stroke_m,
                       float(tally.ends.t[-1]), tally.gave_up)


def evaluate_chunk(spec: SweepSpec, indices: Sequence[int]) -> list[PointResult]:
    """Evaluate the grid points ``indices`` of ``spec`` (one executor task)."""
    return [
        evaluate_point(spec.model, spec.parameters_at(int(i)), z1_0=spec.z1_0, band=spec.band,
                       duration=spec.duration, rate=spec.rate, index=int(i))
        for i in indices
    ]


def chunk_size(n_points: int, workers: int, seconds_per_point: float) -> int:
    """Points per task: about TASK_SECONDS of work, but at least eight tasks per worker."""
    per_task = math.ceil(TASK_SECONDS / max(seconds_per_point, 1e-6))
    return max(1, min(per_task, math.ceil(n_points / (8 * max(workers, 1)))))


def _chunks(indices: np.ndarray, size: int) -> list[np.ndarray]:
    """Strided chunks: neighbouring points (similar cost) go to different tasks."""
    count = max(1, math.ceil(indices.size / size))
    return [indices[k::count] for k in range(count)]


Progress = Callable[[int, int, float], None]
"""``progress(points done, points in the grid, seconds elapsed)``."""
StopRequests = Callable[[], int]
"""How many times the user asked to stop so far (a signal handler's count): polled."""
POLL_SECONDS = 0.2
"""How often a sweep on an executor looks at its stop requests."""


def run_sweep(
    spec: SweepSpec,
    executor: Executor | None = None,
    *,
    result: SweepResult | None = None,
    workers: int = 1,
    points_per_task: int | None = None,
    progress: Progress | None = None,
    stops: StopRequests | None = None,
) -> SweepResult:
    """Compute every pending point of ``result`` (a new one by default) and return it.

    ``executor``: any ``concurrent.futures.Executor`` (a process pool, a Dask client's
    executor, ...); None evaluates in this process. ``workers`` is only used to size chunks.

    Stopping keeps every point computed in ``result`` (the others stay pending, and a later
    call completes them). ``stops``, a cooperative stop: at the first request no task starts
    any more and the running ones are awaited (up to GRACE_SECONDS) and stored; a second
    request stops that wait; the result is returned (not ``complete``). Without ``stops``, on
    KeyboardInterrupt the same happens and the interrupt propagates. When a task fails (its
    worker process died: ``BrokenExecutor``), the points of every task that finished are
    stored, the others cancelled, and its error propagates.
    """
    result = SweepResult.empty(spec) if result is None else result
    if result.spec != spec:
        raise GridError("the partial result belongs to another sweep")
    requests: StopRequests = stops if stops is not None else (lambda: 0)
    start = time.perf_counter()
    pending = result.pending
    done = spec.size - pending.size

    def report() -> None:
        if progress is not None:
            progress(done, spec.size, time.perf_counter() - start)

    def timed() -> SweepResult:  # the time of earlier calls included (a resumed sweep)
        return result.with_elapsed(result.elapsed_s + time.perf_counter() - start)

    report()
    if pending.size == 0:
        return result
    if points_per_task is None:  # size the chunks by the cost of the first point, computed here
        simulate_tally(spec.model, spec.base, z1_0=spec.z1_0, band=spec.band,
                       duration=1.0 / spec.rate)  # compile
        first = time.perf_counter()
        point = evaluate_chunk(spec, pending[:1])[0]
        result.store(point)
        done += 1
        report()
        pending = pending[1:]
        seconds = time.perf_counter() - first
        points_per_task = chunk_size(pending.size, workers, seconds)
    chunks = _chunks(pending, points_per_task)
    if executor is None:
        for chunk in chunks:
            if requests():
                break
            for point in evaluate_chunk(spec, chunk):
                result.store(point)
            done += chunk.size
            report()
        return timed()

    def store(points: list[PointResult]) -> None:
        nonlocal done
        for point in points:
            result.store(point)
        done += len(points)
        report()

    run_chunks(executor, partial(evaluate_chunk, spec), chunks, store, requests, workers + 1)
    return timed()


def run_chunks(executor: Executor, task: Callable[[np.ndarray], list], chunks: list[np.ndarray],
               store: Callable[[list], None], stops: StopRequests, in_flight: int) -> None:
    """``task(chunk)`` for every chunk on ``executor``, each task's results handed to ``store``
    as it finishes; the stops of ``run_sweep``: at the first request no task starts any more
    and the running ones are awaited (GRACE_SECONDS at most, until a further request); without
    one, on KeyboardInterrupt the same, and the interrupt propagates. A task that fails (its
    worker died: ``BrokenExecutor``): the tasks finished are stored and its error propagates;
    after a stop request, a broken executor is part of the stop (what finished is stored).

    At most ``in_flight`` tasks are submitted at a time (a process pool's workers and its one
    queued call): no future is ever cancelled, since a process pool's own thread may be
    completing it meanwhile (failing a cancelled future raises in that thread)."""
    waiting = list(reversed(chunks))
    running: set[Future] = set()

    def collect(finished: set[Future]) -> BaseException | None:
        """Store the results of the tasks in ``finished`` that succeeded; the first failure."""
        failure = None
        for future in finished:
            error = future.exception()
            if error is not None:
                failure = failure or error
                continue
            store(future.result())
        return failure

    def wind_down(first_request: int) -> None:
        """Await the running tasks (GRACE_SECONDS at most, until a further stop request)."""
        nonlocal running
        deadline = time.monotonic() + GRACE_SECONDS
        while running and stops() <= first_request and time.monotonic() < deadline:
            finished, running = wait(running, timeout=POLL_SECONDS)
            collect(finished)

    try:
        while (waiting or running) and not stops():
            while waiting and len(running) < in_flight:
                running.add(executor.submit(task, waiting.pop()))
            finished, running = wait(running, timeout=POLL_SECONDS,
                                     return_when=FIRST_COMPLETED)
            failure = collect(finished)
            if failure is not None:  # a task failed (a worker process died, ...)
                collect({f for f in running if f.done() and f.exception() is None})
                if stops() and isinstance(failure, BrokenExecutor):
                    return
                raise failure
    except KeyboardInterrupt:
        with contextlib.suppress(KeyboardInterrupt):
            wind_down(stops())
        raise
    except BrokenExecutor:  # submitting to a pool broken meanwhile
        if not stops():
            raise
    wind_down(stops())
