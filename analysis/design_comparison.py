"""Designs side by side: each one's settling time with its dry friction and without (mu = 0),
its 95 % interval from an identification, and whether dry friction changes their ranking.

>>> designs = [Design("Table 1", {}), Design("stiffer", {"k_a": 14.0})]
>>> comparison = compare_designs(Model.TMD, Parameters(), designs, band=0.3)
>>> [d.design.label for d in comparison.designs]
['Table 1', 'stiffer']
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from analysis.models import Model
from analysis.parameters import Parameters
from analysis.sweep import PointResult, PointStatus, evaluate_point
from analysis.uncertainty import IdentifiedValues, UncertainSettling, settling_uncertainty


@dataclass(frozen=True)
class Design:
    """A named design: the parameters it changes from a base set (SI)."""

    label: str
    changes: Mapping[str, float] = field(default_factory=dict)


def _seconds(point: PointResult) -> float | None:
    return point.settling_time_s if point.status is PointStatus.SETTLED else None


@dataclass(frozen=True)
class DesignSettling:
    """One design evaluated: a release with its dry friction, the same without it (mu = 0),
    and the 95 % interval over the identified values it leaves uncertain (None without)."""

    design: Design
    parameters: Parameters
    with_friction: PointResult
    without_friction: PointResult
    uncertainty: UncertainSettling | None = None

    @property
    def settling_time_s(self) -> float | None:
        """With dry friction; None if it never settled."""
        return _seconds(self.with_friction)

    @property
    def settling_time_without_dry_friction_s(self) -> float | None:
        """With mu = 0; None if it never settled."""
        return _seconds(self.without_friction)


def _ranking(rows: Sequence[DesignSettling],
             seconds: Callable[[DesignSettling], float | None]) -> list[str]:
    """Labels, shortest settling first (never settled last); ties in label order."""
    keyed = [(math.inf if (t := seconds(r)) is None else t, r.design.label) for r in rows]
    return [label for _, label in sorted(keyed)]


@dataclass(frozen=True)
class DesignComparison:
    """Evaluated designs, in the order given, and their rankings with and without dry
    friction."""

    designs: tuple[DesignSettling, ...]

    @property
    def ranking_with_friction(self) -> list[str]:
        return _ranking(self.designs, lambda r: r.settling_time_s)

    @property
    def ranking_without_friction(self) -> list[str]:
        return _ranking(self.designs, lambda r: r.settling_time_without_dry_friction_s)

    @property
    def friction_changes_ranking(self) -> bool:
        return self.ranking_with_friction != self.ranking_without_friction

    @property
    def ranking_note(self) -> str:
        """One sentence: the ranking, and whether dry friction changes it."""
        a = " < ".join(self.ranking_with_friction)
        if not self.friction_changes_ranking:
            return f"ranking (shortest first), with and without dry friction alike: {a}"
        b = " < ".join(self.ranking_without_friction)
        return (f"dry friction changes the ranking (shortest first): with it {a}; "
                f"without it (mu = 0) {b}")


def evaluate_design(
    model: Model,
    base: Parameters,
    design: Design,
    *,
    identified: IdentifiedValues | None = None,
    samples: int = 100,
    **options: float,
) -> DesignSettling:
    """``base`` changed by ``design``, released with and without dry friction; the interval
    over ``identified`` less the design's own settings (they are chosen, not uncertain).

    ``options`` go to ``evaluate_point`` (z1_0, band, duration, rate).
    """
    p = base.replace(**design.changes)
    with_friction = evaluate_point(model, p, **options)
    without = evaluate_point(model, p.replace(mu=0.0), **options)
    uncertain = identified.without(list(design.changes)) if identified is not None else None
    uncertainty = None
    if uncertain is not None and uncertain.names:
        uncertainty = settling_uncertainty(model, p, uncertain, samples=samples, **options)
    return DesignSettling(design, p, with_friction, without, uncertainty)


def compare_designs(
    model: Model,
    base: Parameters,
    designs: Sequence[Design],
    *,
    identified: IdentifiedValues | None = None,
    samples: int = 100,
    **options: float,
) -> DesignComparison:
    """Every design of ``designs`` evaluated by ``evaluate_design``."""
    return DesignComparison(tuple(
        evaluate_design(model, base, d, identified=identified, samples=samples, **options)
        for d in designs))
