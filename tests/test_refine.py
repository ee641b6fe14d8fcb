"""The local refinement (analysis/refine.py): a (1+1)-CMA evolution strategy in the unit box."""

from __future__ import annotations

import doctest
import math

import pytest

import analysis.refine
from analysis.refine import SIGMA_RESTART, refine


def oblique_valley(u, above=math.inf):
    """A valley 1e-4 wide along u1 = 0.25 u0 + 0.1 (the shape of the robust (k_a, b_a) valley
    in the box's units), its floor falling towards u0 = 0.8."""
    return 1e6 * (u[1] - 0.25 * u[0] - 0.1) ** 2 + (u[0] - 0.8) ** 2


def test_the_docstring_example():
    assert doctest.testmod(analysis.refine).failed == 0


def test_it_follows_a_narrow_oblique_valley_to_its_floor():
    start = [0.2, 0.16]
    result = refine(oblique_valley, start, oblique_valley(start), evaluations=600, seed=3)
    assert result.x == pytest.approx([0.8, 0.3], abs=1e-3)
    assert result.value < 1e-6 < oblique_valley(start)
    assert result.evaluations == 600 and result.improvements > 10


def test_giving_up_above_the_parent_changes_no_step():
    """An objective that stops at the parent's value (returning anything above it once its
    value provably exceeds it) takes the same steps to the same point as the exact one."""
    asked: list[float] = []

    def giving_up(u, above):
        asked.append(above)
        value = oblique_valley(u)
        return math.inf if value > above else value

    start = [0.5, 0.5]
    exact = refine(oblique_valley, start, oblique_valley(start), evaluations=300, seed=7)
    cut = refine(giving_up, start, oblique_valley(start), evaluations=300, seed=7)
    assert cut == exact
    assert len(asked) == 300 and asked[0] == oblique_valley(start)
    assert sorted(asked, reverse=True) == asked  # always the parent's value: never rising


def test_a_local_floor_restarts_and_the_budget_is_spent():
    calls = []

    def cone(u, above):
        calls.append(list(u))
        return math.hypot(u[0] - 0.3, u[1] - 0.6)

    result = refine(cone, [0.5, 0.5], cone([0.5, 0.5], math.inf), evaluations=400, seed=1)
    assert result.restarts >= 1  # the step fell below SIGMA_RESTART at the apex
    assert result.value < SIGMA_RESTART
    assert len(calls) == 1 + 400 == 1 + result.evaluations


def test_a_trial_outside_the_box_is_not_evaluated():
    calls = []

    def corner(u, above):
        calls.append(list(u))
        return u[0] + u[1]

    result = refine(corner, [0.0, 0.0], 0.0, evaluations=50, seed=2)
    assert all(0.0 <= v <= 1.0 for point in calls for v in point)
    assert len(calls) == result.evaluations == 50
    assert result.x == (0.0, 0.0) and result.value == 0.0
