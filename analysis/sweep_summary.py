"""What a sweep found: how its points ended, the shortest settling time and where, that
point's 95 % interval from an identification, and the pace of the computation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.parameters import Parameters
from analysis.sweep import PointStatus, SweepResult
from analysis.uncertainty import IdentifiedValues, UncertainSettling, settling_uncertainty


@dataclass(frozen=True)
class BestPoint:
    """The grid point of shortest settling time: flat index (C order), parameters, seconds."""

    index: int
    parameters: Parameters
    settling_time_s: float


@dataclass(frozen=True)
class SweepSummary:
    """Result of ``summarise_sweep``."""

    counts: dict[PointStatus, int]
    """Points per status, every status listed (pending included)."""
    best: BestPoint | None
    """None when no point settled."""
    uncertainty: UncertainSettling | None
    """The best point's interval over the identified values (None without them)."""
    computed: int
    """Points computed by the run that produced the result."""
    elapsed_s: float

    @property
    def points_per_second(self) -> float | None:
        """None when nothing was computed (or in no time)."""
        return self.computed / self.elapsed_s if self.computed and self.elapsed_s > 0 else None


def best_point(result: SweepResult) -> BestPoint | None:
    """The settled point of shortest settling time (the first of equals), None if none
    settled."""
    settled = result.status == PointStatus.SETTLED
    if not settled.any():
        return None
    index = int(np.nanargmin(np.where(settled, result.settling_time_s, np.nan)))
    return BestPoint(index, result.spec.parameters_at(index),
                     float(result.settling_time_s.ravel()[index]))


def summarise_sweep(
    result: SweepResult,
    *,
    computed: int | None = None,
    identified: IdentifiedValues | None = None,
    samples: int = 100,
) -> SweepSummary:
    """Counts, best point and pace of ``result``; with ``identified`` (the values the sweep
    leaves uncertain), the best point's interval over ``samples`` draws.

    ``computed``: points the run computed (default: every point not pending).
    """
    spec = result.spec
    counts = {s: int((result.status == s).sum()) for s in PointStatus}
    best = best_point(result)
    uncertainty = None
    if identified is not None and identified.names and best is not None:
        uncertainty = settling_uncertainty(spec.model, best.parameters, identified,
                                           samples=samples, z1_0=spec.z1_0, band=spec.band,
                                           duration=spec.duration, rate=spec.rate)
    done = spec.size - result.pending.size if computed is None else computed
    return SweepSummary(counts, best, uncertainty, done, result.elapsed_s)
