"""A sweep under uncertainty: at every grid point the nominal release and the distribution of
the settling time over the samples of an ``Uncertainty`` (min, median, p90, max, the share that
never settled, the worst sample's values)."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from functools import partial

import numpy as np

from analysis.grid import MAX_STUDY_RELEASES, GridError
from analysis.settling_distribution import (
    STATISTICS,
    SettlingDistribution,
    Uncertainty,
    settling_distribution,
)
from analysis.sweep import (
    PointResult,
    PointStatus,
    Progress,
    StopRequests,
    SweepResult,
    SweepSpec,
    chunk_size,
    evaluate_chunk,
    run_chunks,
)


@dataclass(frozen=True)
class DistributionSweep:
    """``nominal``: the plain sweep (one release a point at the spec's z1_0); ``statistics``:
    each of STATISTICS a point (s; inf: never settled); ``not_settled``: the share of the
    samples that never settled; ``worst``: each uncertain quantity's value in the point's worst
    sample (the one of the longest settling time)."""

    nominal: SweepResult
    uncertainty: Uncertainty
    statistics: dict[str, np.ndarray]
    not_settled: np.ndarray
    worst: dict[str, np.ndarray]

    @property
    def spec(self) -> SweepSpec:
        return self.nominal.spec

    def map(self, statistic: str) -> SweepResult:
        """``statistic`` as a sweep result: settled where finite (switches and damper share
        not kept)."""
        values = self.statistics[statistic]
        settled = np.isfinite(values)
        status = np.where(settled, PointStatus.SETTLED, PointStatus.NOT_SETTLED).astype(np.int8)
        return SweepResult(self.spec, np.where(settled, values, np.nan), status,
                           np.full(self.spec.shape, -1, dtype=np.int64),
                           np.full(self.spec.shape, np.nan), self.nominal.elapsed_s)


    @classmethod
    def empty(cls, spec: SweepSpec, uncertainty: Uncertainty) -> DistributionSweep:
        """Every point pending (NaN). GridError beyond MAX_STUDY_RELEASES points x samples."""
        releases = spec.size * uncertainty.size
        if releases > MAX_STUDY_RELEASES:
            raise GridError(f"{spec.size} points x {uncertainty.size} samples = {releases} "
                            f"releases: at most {MAX_STUDY_RELEASES}")
        return cls(SweepResult.empty(spec), uncertainty,
                   {s: np.full(spec.shape, np.nan) for s in STATISTICS},
                   np.full(spec.shape, np.nan),
                   {n: np.full(spec.shape, np.nan) for n in uncertainty.names})

    @property
    def pending(self) -> np.ndarray:
        """Flat indices of the points not yet computed (nominal and distribution alike)."""
        return self.nominal.pending

    @property
    def complete(self) -> bool:
        return self.nominal.complete

    def store(self, point: PointResult, dist: SettlingDistribution) -> None:
        self.nominal.store(point)
        where = np.unravel_index(point.index, self.spec.shape)
        for s in STATISTICS:
            self.statistics[s][where] = dist.statistic(s)
        self.not_settled[where] = dist.not_settled
        for name, value in dist.worst.items():
            if name in self.worst:
                self.worst[name][where] = value

    def with_elapsed(self, seconds: float) -> DistributionSweep:
        return DistributionSweep(self.nominal.with_elapsed(seconds), self.uncertainty,
                                 self.statistics, self.not_settled, self.worst)


def _grid_distributions(spec: SweepSpec, indices: Sequence[int], samples: Sequence[dict]
                        ) -> list[tuple[PointResult, SettlingDistribution]]:
    """The nominal release and the distribution at each grid point ``indices`` (one task)."""
    return [(point, settling_distribution(
        spec.model, spec.parameters_at(point.index), samples, z1_0=spec.z1_0, band=spec.band,
        duration=spec.duration, rate=spec.rate)) for point in evaluate_chunk(spec, indices)]


def sweep_distributions(result: DistributionSweep, executor: Executor | None = None, *,
                        workers: int = 1, points_per_task: int | None = None,
                        progress: Progress | None = None, stops: StopRequests | None = None
                        ) -> DistributionSweep:
    """Every pending point of ``result`` (``DistributionSweep.empty`` for a new sweep, filled
    in place) released nominally and over its uncertainty's samples (drawn about the spec's
    base, the same draws each time), on any executor, whole points a task. Stops, and a task
    that fails, as ``run_sweep``: the points computed are kept, the others stay pending."""
    spec, start = result.spec, time.perf_counter()
    requests: StopRequests = stops if stops is not None else (lambda: 0)
    samples = result.uncertainty.samples(spec.base)
    pending = result.pending
    done = spec.size - pending.size

    def store(part: list[tuple[PointResult, SettlingDistribution]]) -> None:
        nonlocal done
        for point, dist in part:
            result.store(point, dist)
        done += len(part)
        if progress is not None:
            progress(done, spec.size, time.perf_counter() - start)

    size = points_per_task or chunk_size(pending.size, workers, 0.01 * (1 + len(samples)))
    count = math.ceil(pending.size / size)
    chunks = [pending[k::count] for k in range(count)]
    task = partial(_grid_distributions, spec, samples=samples)
    if executor is None:
        for chunk in chunks:
            if requests():
                break
            store(task(chunk))
    else:
        run_chunks(executor, task, chunks, store, requests, workers + 1)
    return result.with_elapsed(result.nominal.elapsed_s + time.perf_counter() - start)
