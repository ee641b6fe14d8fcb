"""The design studies as a script calls them (no command line): designs compared with and
without dry friction, the tuning study, the sweep summary and the simulated release, each
against single simulations or hand-built rows."""

import math
import re

import numpy as np
import pytest

from analysis import Model, Parameters, simulate, simulated_settling_time
from analysis.design_comparison import (
    Design,
    DesignComparison,
    DesignSettling,
    compare_designs,
    evaluate_design,
)
from analysis.grid import GridAxis, GridError
from analysis.simulated_release import simulate_release
from analysis.sweep import PointResult, PointStatus, SweepResult, SweepSpec, run_sweep
from analysis.sweep_summary import summarise_sweep
from analysis.tuning import TuningSpec, classical_tunings, coarse_grid_points, tuning_study
from analysis.uncertainty import identified_from_summary

BAND = 0.3  # short runs


def identified(b_c=(90.0, 0.0), mu=(0.1, 0.0)):
    """Identified b_c and mu, (value, standard error) each, uncorrelated."""
    return identified_from_summary({
        "parameters": {"b_c": {"value": b_c[0], "stderr": b_c[1]},
                       "mu": {"value": mu[0], "stderr": mu[1]}},
        "correlation": {"names": ["b_c", "mu"], "matrix": [[1.0, 0.0], [0.0, 1.0]]},
    })


def settling(model, parameters, **options):
    """The settling time of one release (s), None if it never settled."""
    s = simulated_settling_time(model, parameters, band=BAND, **options)
    return s.time_s if s.settled else None


def test_a_frictionless_design_is_its_own_evaluation_without_friction():
    row = evaluate_design(Model.TMD, Parameters(), Design("no friction", {"mu": 0.0}), band=BAND)
    assert row.with_friction == row.without_friction
    assert row.settling_time_s == row.settling_time_without_dry_friction_s
    assert row.settling_time_s == pytest.approx(settling(Model.TMD, Parameters(mu=0.0)),
                                                abs=1e-9)
    assert row.parameters == Parameters(mu=0.0) and row.uncertainty is None


def test_each_design_is_released_with_and_without_its_dry_friction():
    designs = [Design("Table 1"), Design("stiff", {"k_a": 20.0, "b_a": 0.1})]
    comparison = compare_designs(Model.TMD, Parameters(), designs, band=BAND)
    assert [r.design.label for r in comparison.designs] == ["Table 1", "stiff"]
    for row, p in zip(comparison.designs, (Parameters(), Parameters(k_a=20.0, b_a=0.1)),
                      strict=True):
        assert row.parameters == p
        assert row.settling_time_s == pytest.approx(settling(Model.TMD, p), abs=1e-9)
        assert row.settling_time_without_dry_friction_s == pytest.approx(
            settling(Model.TMD, p.replace(mu=0.0)), abs=1e-9)
        assert row.settling_time_s != row.settling_time_without_dry_friction_s


def row(label, with_friction, without):
    """A hand-built evaluated design; None for a release that never settled."""
    def point(seconds):
        if seconds is None:
            return PointResult(0, 900.0, PointStatus.NOT_SETTLED, 3, 0.5)
        return PointResult(0, seconds, PointStatus.SETTLED, 3, 0.5)

    return DesignSettling(Design(label), Parameters(), point(with_friction), point(without))


def test_the_ranking_note_says_when_dry_friction_changes_the_ranking():
    changed = DesignComparison((row("A", 10.0, 5.0), row("B", 20.0, 1.0), row("C", None, 3.0)))
    assert changed.ranking_with_friction == ["A", "B", "C"]  # never settled: last
    assert changed.ranking_without_friction == ["B", "C", "A"]
    assert changed.friction_changes_ranking
    assert changed.ranking_note == ("dry friction changes the ranking (shortest first): with it "
                                    "A < B < C; without it (mu = 0) B < C < A")
    alike = DesignComparison((row("D", None, None), row("B", 2.0, 3.0), row("A", 2.0, 1.5),
                              row("C", 1.0, 1.0)))
    assert alike.ranking_with_friction == ["C", "A", "B", "D"]  # equal times: in label order
    assert alike.ranking_without_friction == ["C", "A", "B", "D"]
    assert not alike.friction_changes_ranking
    assert alike.ranking_note == ("ranking (shortest first), with and without dry friction "
                                  "alike: C < A < B < D")


def test_a_design_is_uncertain_only_in_what_it_does_not_set():
    """mu known to 10 %, b_c exactly: a design that sets mu has no spread left, one that sets
    neither has; one that sets both has no interval at all."""
    values = identified(mu=(0.1, 0.01))
    sets_mu, sets_both, sets_none = (
        evaluate_design(Model.TMD, Parameters(), Design(label, changes), identified=values,
                        samples=10, band=BAND)
        for label, changes in (("mu", {"mu": 0.08}), ("both", {"mu": 0.08, "b_c": 85.0}),
                               ("none", {})))
    nominal = settling(Model.TMD, Parameters(mu=0.08))
    assert sets_mu.uncertainty.low_s == sets_mu.uncertainty.high_s == pytest.approx(nominal,
                                                                                    abs=1e-9)
    assert sets_both.uncertainty is None
    assert sets_none.uncertainty.high_s - sets_none.uncertainty.low_s > 1e-3


def test_coarse_grid_points_are_about_fifty_in_all():
    assert [coarse_grid_points(d) for d in (1, 2, 3, 4)] == [50, 7, 4, 3]
    assert coarse_grid_points(2, 5) == 5


@pytest.mark.parametrize(("bounds", "options", "message"), [
    ({"k_a": (5.0, 4.0)}, {}, "LO < HI"),
    ({}, {}, "nothing to vary"),
    ({"R_l": (1.0, 10.0)}, {}, "R_l"),
    ({"k_a": (4.0, 30.0)}, {"max_evaluations": 0}, "max_evaluations"),
    ({"k_a": (4.0, 30.0), "m_a": (0.05, 0.1)}, {"grid_points": 5, "max_evaluations": 24},
     "coarse grid (25 points)"),
    ({"k_a": (4.0, 1e9)}, {}, "integration steps"),
    ({"k_a": (4.0, 30.0)}, {"band": 1.5}, "band"),
])
def test_a_tuning_spec_is_refused_before_any_computing(bounds, options, message):
    with pytest.raises(GridError, match=re.escape(message)):
        TuningSpec(Model.TMD, Parameters(), bounds, **options)


def test_the_tuning_study_compares_every_design_as_single_simulations():
    spec = TuningSpec(Model.TMD, Parameters(), {"k_a": (4.0, 30.0)}, grid_points=2,
                      max_evaluations=12, band=BAND)
    study = tuning_study(spec, reference="Table 1")
    labels = [r.design.label for r in study.comparison.designs]
    assert labels == ["Table 1", "optimum", "coarse-grid best", "den_hartog", "free_decay"]
    assert study.reference.design.changes == {}
    assert [r.design.changes for r in study.baseline_designs] == [
        t.changes for t in classical_tunings(Model.TMD, Parameters())]
    grid = [settling(Model.TMD, Parameters(k_a=k)) for k in (4.0, 30.0)]
    assert study.grid_best.settling_time_s == pytest.approx(min(grid), abs=1e-9)
    assert study.optimum.design.changes == study.tuning.best.parameters
    assert study.optimum.settling_time_s < study.grid_best.settling_time_s  # the optimiser ran
    for design in study.comparison.designs:
        p = Parameters().replace(**design.design.changes)
        assert design.settling_time_s == pytest.approx(settling(Model.TMD, p), abs=1e-9)
        assert design.uncertainty is None
    times = {r.design.label: r.settling_time_s for r in study.comparison.designs}
    assert study.comparison.ranking_with_friction == sorted(times, key=lambda k: (times[k], k))
    assert study.mass_ratio == pytest.approx(0.067 / 0.5225)


def test_infeasible_classical_tunings_are_marked():
    """Table 1's ETMD: b_a alone exceeds Den Hartog's c, and the coil cannot reach the
    free-decay c: both labelled with ' *'."""
    spec = TuningSpec(Model.ETMD, Parameters(), {"k_a": (4.0, 30.0)}, grid_points=2,
                      max_evaluations=2, band=BAND)
    study = tuning_study(spec)
    assert [r.design.label for r in study.baseline_designs] == ["den_hartog *", "free_decay *"]
    assert study.reference.design.label == "reference"


def test_no_tuning_study_without_a_damper():
    spec = TuningSpec(Model.FREE, Parameters(), {"m_e": (0.4, 0.6)}, grid_points=2,
                      max_evaluations=2, band=BAND)
    with pytest.raises(GridError, match="need a damper"):
        tuning_study(spec)


SPEC = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 8.0, 14.0, 4),), band=BAND)


def test_the_sweep_summary_of_hand_built_points():
    result = SweepResult.empty(SPEC).with_elapsed(4.0)
    result.store(PointResult(0, 3.0, PointStatus.SETTLED, 1, 0.5))
    result.store(PointResult(1, 1.0, PointStatus.NOT_SETTLED, 1, 0.5))  # shorter, not proved
    result.store(PointResult(2, 2.0, PointStatus.SETTLED, 1, 0.5))
    summary = summarise_sweep(result, computed=2)
    assert summary.counts == {PointStatus.PENDING: 1, PointStatus.SETTLED: 2,
                              PointStatus.NOT_SETTLED: 1, PointStatus.FAILED: 0}
    assert summary.best.index == 2 and summary.best.settling_time_s == 2.0
    assert summary.best.parameters == Parameters(k_a=12.0)
    assert summary.points_per_second == 0.5 and summary.uncertainty is None
    assert summarise_sweep(result).computed == 3  # by default: every point not pending
    assert summarise_sweep(result, computed=0).points_per_second is None
    nothing = SweepResult.empty(SPEC)
    nothing.store(PointResult(0, math.nan, PointStatus.FAILED, -1, math.nan))
    assert summarise_sweep(nothing).best is None


def test_the_best_point_gets_the_identifications_interval():
    result = run_sweep(SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 8.0, 14.0, 2),),
                                 band=BAND))
    exact = summarise_sweep(result, identified=identified(), samples=10)
    best = min(settling(Model.TMD, Parameters(k_a=k)) for k in (8.0, 14.0))
    assert exact.best.settling_time_s == pytest.approx(best, abs=1e-9)
    assert exact.uncertainty.low_s == exact.uncertainty.high_s == pytest.approx(best, abs=1e-9)
    spread = summarise_sweep(result, identified=identified(mu=(0.1, 0.01)), samples=10)
    assert spread.uncertainty.low_s < spread.uncertainty.high_s
    fixed = summarise_sweep(result, identified=identified().without(["b_c", "mu"]))
    assert fixed.uncertainty is None


def test_a_simulated_release_is_the_simulation_and_its_settling():
    release = simulate_release(Model.TMD, Parameters(), band=BAND, stop_when_settled=True)
    run = simulate(Model.TMD, Parameters(), stop_band=BAND)
    assert release.settling == run.settling(BAND)
    np.testing.assert_array_equal(release.trajectory.z1, run.z1)
    assert release.uncertainty is None
    sampled = simulate_release(Model.TMD, Parameters(), band=BAND, identified=identified(),
                               samples=10)
    assert sampled.uncertainty.low_s == sampled.uncertainty.high_s == pytest.approx(
        release.settling.time_s, abs=1e-9)
    unsettled = simulate_release(Model.FREE, Parameters(), duration=10.0,
                                 identified=identified(mu=(0.1, 0.01)), samples=10)
    assert not unsettled.settling.settled and unsettled.uncertainty is None
