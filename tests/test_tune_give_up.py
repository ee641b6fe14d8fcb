"""Giving up a trial design's releases once its statistic provably exceeds the population member
it would replace: the same tuning, less simulated time; and the kernel's give-up itself."""

import dataclasses
import math

import numpy as np
import pytest

from analysis import Model, Parameters
from analysis.settling_distribution import (
    GiveUp,
    UncertainRange,
    Uncertainty,
    samples_above,
    settling_distribution,
)
from analysis.sweep import PointStatus, evaluate_point
from analysis.tuning import TuningSpec, first_population, tune

UNCERTAINTY = Uncertainty((UncertainRange("z0", 0.027, 0.033, 7),
                           UncertainRange("mu", 0.09, 0.11, 3)))
QUICK = {"band": 0.3, "duration": 60.0}  # short decays: the test stays fast


def test_samples_above_is_the_count_numpys_percentile_interpolates_from():
    assert samples_above("p90", 21) == 3  # rank 0.9 * 20 = 18: the 19th of 21
    assert samples_above("max", 21) == 1 and samples_above("min", 21) == 21
    assert samples_above("median", 21) == 11 and samples_above("p90", 10) == 2
    for n in (5, 10, 21):
        x = np.arange(n, dtype=float)
        for name, q in (("median", 50), ("p90", 90), ("max", 100)):
            k = samples_above(name, n)
            cut = x[n - k] - 0.5  # exactly k samples above it
            assert np.percentile(x, q) > cut


def test_the_kernel_gives_up_outside_the_band_after_the_time_and_only_there():
    full = evaluate_point(Model.TMD, Parameters(), z1_0=0.033)  # Table 1: a long decay
    assert full.status is PointStatus.SETTLED and full.settling_time_s > 300
    cut = evaluate_point(Model.TMD, Parameters(), z1_0=0.033, give_up_s=20.0)
    assert cut.gave_up and cut.status is PointStatus.NOT_SETTLED
    assert 20.0 < cut.simulated_s < 21.0 < full.simulated_s
    later = evaluate_point(Model.TMD, Parameters(), z1_0=0.033, give_up_s=1e4)
    assert not later.gave_up and later == full


def test_a_distribution_given_up_is_marked_and_one_that_is_not_is_the_same():
    samples = UNCERTAINTY.samples()
    exact = settling_distribution(Model.TMD, Parameters(k_a=10.39, b_a=0.183), samples,
                                  z1_0=0.03, **QUICK)
    p90 = exact.statistic("p90")
    below = settling_distribution(Model.TMD, Parameters(k_a=10.39, b_a=0.183), samples,
                                  z1_0=0.03, give_up=GiveUp("p90", p90), **QUICK)
    assert below.given_up_above_s is None
    np.testing.assert_array_equal(below.times_s, exact.times_s)
    np.testing.assert_array_equal(below.strokes_m, exact.strokes_m)
    above = settling_distribution(Model.TMD, Parameters(k_a=10.39, b_a=0.183), samples,
                                  z1_0=0.03, give_up=GiveUp("p90", 0.9 * p90), **QUICK)
    assert above.given_up_above_s == 0.9 * p90
    assert above.simulated_s < exact.simulated_s
    with pytest.raises(ValueError, match="given up"):
        above.statistic("p90")


def test_giving_up_changes_no_decision_of_the_optimiser():
    """The same seed evaluates the same designs in the same order with and without giving up
    (each generation's trials come from the population the previous one kept): every design
    released in full has the same distribution, every one given up really exceeds its
    threshold, and the best is the same."""

    def run(give_up: bool):
        spec = TuningSpec(Model.TMD, Parameters(), {"k_a": (4.0, 40.0), "b_a": (0.05, 3.0)},
                          max_evaluations=60, uncertainty=UNCERTAINTY, objective="p90",
                          grid_points=3, give_up=give_up, **QUICK)
        return tune(spec)

    fast, full = run(True), run(False)
    assert [e.parameters for e in fast.evaluations] == [e.parameters for e in full.evaluations]
    assert fast.given_up > 0 and full.given_up == 0
    for cut, whole in zip(fast.evaluations, full.evaluations, strict=True):
        if cut.given_up_above_s is None:
            assert cut.settling_time_s == whole.settling_time_s or (
                math.isnan(cut.settling_time_s) and math.isnan(whole.settling_time_s))
            np.testing.assert_array_equal(cut.robust.distribution.times_s,
                                          whole.robust.distribution.times_s)
        else:
            assert not whole.settling_time_s <= cut.given_up_above_s
    assert fast.best.parameters == full.best.parameters and fast.message == full.message
    assert fast.best.settling_time_s == full.best.settling_time_s
    assert fast.simulated_s < full.simulated_s


def test_giving_up_on_the_coarse_grid_keeps_its_best_and_the_first_population():
    """A grid larger than the first population's evaluated designs (10 of 24 + 2 starts, the
    other 5 explorers), released in rounds: the priority puts the starts, the grid's 6 best and
    2 worst first, so that its 7th and 8th best, still in the first population, come in a later
    round with the worst, given up. The grid's best, the best, every design released in full
    and the designs the optimiser tried are the same as without giving up."""
    spec = TuningSpec(Model.TMD, Parameters(), {"k_a": (4.0, 40.0)}, max_evaluations=40,
                      uncertainty=UNCERTAINTY, objective="p90", grid_points=24, **QUICK)
    starts = [{"k_a": 10.4}, {"k_a": 11.0}]
    full = tune(dataclasses.replace(spec, give_up=False), starts=starts)
    ranked = [full.evaluations[k].parameters for k in
              np.argsort([e.settling_time_s for e in full.evaluations[:24]], kind="stable")]
    keep = first_population(1, "p90", 26)[0]
    assert keep == 10
    priority = starts + ranked[:keep - 4] + ranked[-2:] + ranked[keep - 4:-2]
    fast = tune(spec, starts=starts, priority=priority)
    assert [e.parameters for e in fast.evaluations] == [e.parameters for e in full.evaluations]
    given_up = [e.parameters for e in fast.evaluations[:24] if e.given_up_above_s is not None]
    assert given_up and all(p in ranked[keep - 2:] for p in given_up)  # never the first population
    assert fast.grid_best.parameters == full.grid_best.parameters
    assert fast.grid_best.settling_time_s == full.grid_best.settling_time_s
    assert fast.best.parameters == full.best.parameters and fast.message == full.message
    for cut, whole in zip(fast.evaluations, full.evaluations, strict=True):
        if cut.given_up_above_s is None:
            np.testing.assert_array_equal(cut.robust.distribution.times_s,
                                          whole.robust.distribution.times_s)
        else:
            assert not whole.settling_time_s <= cut.given_up_above_s
