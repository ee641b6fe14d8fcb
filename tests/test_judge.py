"""The runner's verdict on hand-built settling times: every acceptance criterion passes and fails.

The settling times and criteria are chosen so that the expected verdict follows from arithmetic
on the numbers written here (no simulation, no recording).
"""

import math

import pytest

from analysis import Model, Parameters
from analysis.settling import Settling
from app.protocol import Acceptance, Protocol, Release
from app.runner import Verdict, judge

NEVER = math.nan


def settled(time_s: float) -> Settling:
    return Settling(time_s, band=0.05, threshold_m=0.0015, z_eq_m=0.0, settled=True)


def unsettled() -> Settling:
    return Settling(NEVER, band=0.05, threshold_m=0.0015, z_eq_m=0.0, settled=False)


def protocol(**acceptance: float) -> Protocol:
    return Protocol(name="hand", title="hand-built", model=Model.TMD, parameters=Parameters(),
                    repetitions=1, release=Release(max_duration_s=600.0),
                    acceptance=Acceptance(**acceptance), required_sensors=("z1",))


# max_settling_time_s = 300 s: strictly shorter passes.
@pytest.mark.parametrize(("measured", "verdict", "reason"), [
    (250.0, Verdict.PASS, "settling 250.00 s < 300 s"),
    (299.9, Verdict.PASS, "settling 299.90 s < 300 s"),
    (300.0, Verdict.FAIL, "settling 300.00 s >= 300 s"),
    (350.0, Verdict.FAIL, "settling 350.00 s >= 300 s"),
])
def test_max_settling_time(measured, verdict, reason):
    assert judge(protocol(max_settling_time_s=300.0), settled(measured), settled(1.0)) == (
        verdict, (reason,))


# simulated_tolerance = 10 % of a 200 s simulation: 180 .. 220 s pass (20 / 200 is exactly the
# float 0.1), on either side.
@pytest.mark.parametrize(("measured", "verdict", "reason"), [
    (200.0, Verdict.PASS, "0.0% from the simulated 200.00 s (within 10%)"),
    (215.0, Verdict.PASS, "7.5% from the simulated 200.00 s (within 10%)"),
    (185.0, Verdict.PASS, "7.5% from the simulated 200.00 s (within 10%)"),
    (220.0, Verdict.PASS, "10.0% from the simulated 200.00 s (within 10%)"),
    (180.0, Verdict.PASS, "10.0% from the simulated 200.00 s (within 10%)"),
    (225.0, Verdict.FAIL, "12.5% from the simulated 200.00 s (beyond 10%)"),
    (175.0, Verdict.FAIL, "12.5% from the simulated 200.00 s (beyond 10%)"),
    (400.0, Verdict.FAIL, "100.0% from the simulated 200.00 s (beyond 10%)"),
])
def test_simulated_tolerance(measured, verdict, reason):
    assert judge(protocol(simulated_tolerance=0.10), settled(measured), settled(200.0)) == (
        verdict, (reason,))


def test_a_simulation_that_did_not_settle_fails_the_comparison():
    assert judge(protocol(simulated_tolerance=0.10), settled(200.0), unsettled()) == (
        Verdict.FAIL, ("the simulation did not settle: no comparison",))


def test_an_unsettled_simulation_without_a_tolerance_is_not_judged():
    assert judge(protocol(max_settling_time_s=300.0), settled(200.0), unsettled()) == (
        Verdict.PASS, ("settling 200.00 s < 300 s",))


# min_reduction = 25 % of a 400 s reference: at most 300 s passes.
@pytest.mark.parametrize(("measured", "verdict", "reason"), [
    (200.0, Verdict.PASS, "50.0% shorter than 400 s (>= 25%)"),
    (300.0, Verdict.PASS, "25.0% shorter than 400 s (>= 25%)"),
    (320.0, Verdict.FAIL, "20.0% shorter than 400 s (< 25%)"),
    (500.0, Verdict.FAIL, "-25.0% shorter than 400 s (< 25%)"),
])
def test_min_reduction(measured, verdict, reason):
    criteria = protocol(min_reduction=0.25, reference_settling_time_s=400.0)
    assert judge(criteria, settled(measured), settled(1.0)) == (verdict, (reason,))


@pytest.mark.parametrize("acceptance", [
    dict(max_settling_time_s=300.0),
    dict(simulated_tolerance=0.10),
    dict(min_reduction=0.25, reference_settling_time_s=400.0),
    dict(max_settling_time_s=300.0, simulated_tolerance=0.10, min_reduction=0.25,
         reference_settling_time_s=400.0),
])
def test_a_record_that_did_not_settle_fails_whatever_the_criteria(acceptance):
    assert judge(protocol(**acceptance), unsettled(), settled(200.0)) == (
        Verdict.FAIL, ("did not settle within the record (600 s)",))


EVERY = dict(max_settling_time_s=300.0, simulated_tolerance=0.10, min_reduction=0.25,
             reference_settling_time_s=400.0)


def test_all_three_criteria_pass_together():
    verdict, reasons = judge(protocol(**EVERY), settled(200.0), settled(210.0))
    assert verdict is Verdict.PASS
    assert reasons == ("settling 200.00 s < 300 s",
                       "4.8% from the simulated 210.00 s (within 10%)",
                       "50.0% shorter than 400 s (>= 25%)")


# Each case fails exactly one criterion and passes the two others.
@pytest.mark.parametrize(("measured", "simulated", "change", "reasons"), [
    (310.0, 300.0, dict(min_reduction=0.20), (
        "settling 310.00 s >= 300 s",
        "3.3% from the simulated 300.00 s (within 10%)",
        "22.5% shorter than 400 s (>= 20%)")),
    (200.0, 250.0, {}, (
        "settling 200.00 s < 300 s",
        "20.0% from the simulated 250.00 s (beyond 10%)",
        "50.0% shorter than 400 s (>= 25%)")),
    (290.0, 290.0, dict(reference_settling_time_s=350.0), (
        "settling 290.00 s < 300 s",
        "0.0% from the simulated 290.00 s (within 10%)",
        "17.1% shorter than 350 s (< 25%)")),
], ids=["max_settling_time_s", "simulated_tolerance", "min_reduction"])
def test_one_failing_criterion_fails_the_verdict(measured, simulated, change, reasons):
    criteria = protocol(**(EVERY | change))
    assert judge(criteria, settled(measured), settled(simulated)) == (Verdict.FAIL, reasons)


def test_an_unsettled_simulation_fails_the_verdict_when_the_others_pass():
    verdict, reasons = judge(protocol(**EVERY), settled(200.0), unsettled())
    assert verdict is Verdict.FAIL
    assert reasons == ("settling 200.00 s < 300 s",
                       "the simulation did not settle: no comparison",
                       "50.0% shorter than 400 s (>= 25%)")
