"""The window's decisions without Qt: the state machine, the enabled controls with every extra
condition, and the texts the operator reads, against hand-written expectations."""

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from analysis import Model, Parameters
from app.decay import Decay
from app.gui import presenter as say
from app.gui.formats import fmt, signed
from app.gui.presenter import Presenter, RunState, controls
from app.gui.protocol_choice import ProtocolChoice
from app.protocol import Adjustable, ProtocolError, Release, load_protocol
from app.run_setup import BenchChoice
from app.runner import (
    Decision,
    ProtocolResult,
    RepetitionResult,
    RunnerStage,
    RunSummary,
    SettlingSpread,
    Verdict,
)
from daq.acquisition import Acquisition, AcquisitionSettings, Phase, StopReason
from daq.at_rest import RestCheck, Unsteadiness
from daq.backend import DeviceInfo
from daq.channels import load_channel_map
from daq.errors import BufferOverflowError, DeviceLostError, SampleGapError
from daq.reader import open_recording
from daq.recording import RecordingWriter, RunMetadata, RunStatus
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench

ROOT = Path(__file__).parent.parent
S = RunState
CONTROLS = ("choose_work", "connect", "disconnect", "zero", "calibrate", "start", "release",
            "abort", "open_recording", "repeat")
# state: (choose work, connect, disconnect, zero, calibrate, start, release, abort, open,
# repeat) with a valid protocol, a backend, the box "release with the Release button" checked,
# the end effector held and a finished run to repeat a test of
ENABLED = {
    S.IDLE: (1, 1, 0, 0, 0, 0, 0, 0, 1, 0),
    S.CONNECTED: (1, 0, 1, 1, 1, 1, 0, 0, 1, 1),
    S.ARMED: (0, 0, 0, 0, 0, 0, 1, 1, 1, 0),
    S.RECORDING: (0, 0, 0, 0, 0, 0, 0, 1, 1, 0),
    S.ANALYSING: (0, 0, 0, 0, 0, 0, 0, 1, 1, 0),
    S.ASKING: (0, 0, 0, 0, 0, 0, 0, 1, 1, 0),
    S.DONE: (1, 0, 1, 1, 1, 1, 0, 0, 1, 1),
    S.ABORTED: (1, 0, 1, 1, 1, 1, 0, 0, 1, 1),
    S.FAILED: (1, 0, 1, 1, 1, 1, 0, 0, 1, 1),
}
READY = {"manual_release": True, "holding": True, "protocol_ok": True, "backend": True,
         "calibrating": False, "aborting": False, "repeatable": True}


def enabled(state, **conditions) -> set[str]:
    c = controls(state, **{**READY, **conditions})
    return {name for name in CONTROLS if getattr(c, name)}


@pytest.mark.parametrize("state", list(RunState))
def test_the_enabled_controls_of_each_state(state):
    assert enabled(state) == {n for n, on in zip(CONTROLS, ENABLED[state], strict=True) if on}


@pytest.mark.parametrize("state", [S.CONNECTED, S.DONE, S.ABORTED, S.FAILED])
def test_a_calibration_measurement_keeps_the_hardware(state):
    # the measurement has the hardware: nothing that would use or change it; the panel itself
    # (calibrate) and reviewing a recording stay
    assert enabled(state, calibrating=True) == {"calibrate", "open_recording"}


def test_no_backend_or_no_valid_protocol_cannot_connect_and_no_protocol_cannot_start():
    assert "connect" not in enabled(S.IDLE, backend=False)
    assert "connect" not in enabled(S.IDLE, protocol_ok=False)
    assert enabled(S.CONNECTED, protocol_ok=False) == {"choose_work", "disconnect", "zero",
                                                       "calibrate", "open_recording"}


def test_a_test_is_repeated_only_after_a_run_on_a_free_bench():
    for state in RunState:
        assert "repeat" not in enabled(state, repeatable=False)
    assert "repeat" not in enabled(S.DONE, calibrating=True)


def test_an_abort_under_way_cannot_be_asked_twice():
    for state in (S.ARMED, S.RECORDING, S.ANALYSING, S.ASKING):
        assert "abort" not in enabled(state, aborting=True)


def test_release_only_by_hand_while_holding():
    assert "release" not in enabled(S.ARMED, manual_release=False)
    assert "release" not in enabled(S.ARMED, holding=False)


# -- the state machine ------------------------------------------------------------------------


def test_a_run_through_the_state_machine():
    p = Presenter()
    assert p.state is S.IDLE
    p.connected()
    assert p.state is S.CONNECTED
    p.run_started()
    assert p.state is S.ARMED
    p.run_progressed(None, None)  # nothing known yet: the state stays
    assert p.state is S.ARMED
    for phase in (Phase.STARTING, Phase.ZEROING, Phase.WAITING, Phase.ARMED):
        p.run_progressed(RunnerStage.ACQUIRING, phase)
        assert p.state is S.ARMED
    p.run_progressed(RunnerStage.ACQUIRING, Phase.DECAY)
    assert p.state is S.RECORDING
    p.run_progressed(RunnerStage.ACQUIRING, Phase.DONE)  # done acquiring: still recording
    assert p.state is S.RECORDING
    p.run_progressed(RunnerStage.ANALYSING, Phase.DONE)
    assert p.state is S.ANALYSING
    p.run_progressed(RunnerStage.REPETITION_DONE, None)
    assert p.state is S.ANALYSING
    p.run_progressed(RunnerStage.REPETITION_STARTED, Phase.STARTING)  # the next repetition
    assert p.state is S.ARMED
    p.run_progressed(RunnerStage.ANALYSING, None, asking=True)  # a device error's question
    assert p.state is S.ASKING and say.status_state(p.state) == "state: waiting for your answer"
    assert p.controls(phase=None, manual_release=False, protocol_ok=True, backend=True,
                      calibrating=False, repeatable=False).abort  # Abort answers Stop
    p.run_progressed(RunnerStage.REPETITION_STARTED, Phase.STARTING)  # answered: repeat
    assert p.state is S.ARMED
    p.abort_requested()
    assert p.aborting
    outcome = p.run_finished(summary(aborted=True), None, Path("r/report.md"))
    assert p.state is S.ABORTED and outcome.state is S.ABORTED and not p.aborting
    p.disconnected()
    assert p.state is S.IDLE


def test_a_new_run_is_not_aborting():
    p = Presenter()
    p.connected()
    p.abort_requested()
    p.run_started()
    assert not p.aborting


def test_the_release_buttons_moment_is_the_hold():
    p = Presenter()
    p.connected()
    p.run_started()
    ready = {"manual_release": True, "protocol_ok": True, "backend": True, "calibrating": False,
             "repeatable": False}
    assert p.controls(phase=Phase.ARMED, **ready).release
    for phase in (None, Phase.STARTING, Phase.ZEROING, Phase.WAITING, Phase.DECAY):
        assert not p.controls(phase=phase, **ready).release
    p.abort_requested()
    assert not p.controls(phase=Phase.ARMED, **ready).abort


# -- the run, live ----------------------------------------------------------------------------


def test_the_guidance_of_each_phase():
    def said(phase, manual=False):
        return say.guidance(phase, 2, 3, 0.03, manual_release=manual)

    assert said(Phase.STARTING) == "Repetition 2/3: Starting the acquisition…"
    assert said(Phase.ZEROING) == "Repetition 2/3: Zeroing: keep the end effector at rest."
    assert said(Phase.WAITING) == ("Repetition 2/3: Displace the end effector (and the damper "
                                   "mass) to +30 mm and hold.")
    assert said(Phase.ARMED) == "Repetition 2/3: Holding at +30 mm: release when steady."
    assert said(Phase.ARMED, manual=True) == ("Repetition 2/3: Holding at +30 mm: press Release "
                                              "to let go.")
    assert said(Phase.DECAY) == ("Repetition 2/3: Released: recording the free decay. Hands off "
                                 "the bench.")
    assert said(Phase.DONE) == "Repetition 2/3: Repetition recorded."
    assert say.guidance(Phase.WAITING, 1, 1, -0.02, manual_release=False).endswith("to -20 mm "
                                                                                   "and hold.")


def test_the_runners_stage_overrides_the_guidance_only_while_analysing_or_asking():
    assert say.stage_display(RunnerStage.ANALYSING, 2) == ("Analysing", "Analysing repetition 2…")
    for stage in (None, RunnerStage.ACQUIRING, RunnerStage.REPETITION_DONE):
        assert say.stage_display(stage, 2) is None
    for stage in (None, RunnerStage.ANALYSING, RunnerStage.REPETITION_DONE):
        title, guidance = say.stage_display(stage, 2, asking=True)  # not "Analysing"
        assert title == "Stopped: your answer" and "Repetition 2 stopped on a device" in guidance


SETTINGS = AcquisitionSettings(release_displacement_m=0.03, max_duration_s=1200.0)
"""The release timeout 120 s, the band 5 %, the margin 30 s."""


def display(phase=Phase.DECAY, **kw):
    args = {"written": 22400, "rate_hz": 500.0, "zero_index": 0, "release_index": 2000,
            "amplitude_m": 0.004828, "nominal_s": 356.0, "settings": SETTINGS, "band": None,
            "rest": None, "manual_release": False}
    return say.run_display(phase, 1, 3, **{**args, **kw})


def test_the_run_figures_during_the_decay():
    # 22400 samples at 500 Hz: 44.8 s; released at sample 2000: 40.8 s ago
    d = display()
    assert d.labels == {"repetition": "repetition 1/3", "elapsed": "elapsed 44.8 s",
                        "since_release": "since release 40.8 s",
                        "amplitude": "amplitude 4.828 mm (last 1 s)",
                        "expected": "expected settling (model) 356 s, about 315 s to go"}
    assert d.guidance.startswith("Repetition 1/3: Released")
    assert not d.holding
    assert 33 <= d.decay_permille <= 34  # 40.8 of 1200 s: 3.4 %
    assert display(written=2000 + 500 * 60).decay_permille == 50  # 60 of 1200 s
    assert d.decay_text == "decay recorded: 41 s of at most 1200 s"
    assert d.status_time == "elapsed 45 s, remaining ≤ 1159 s"
    assert d.status_samples == "recorded: 22400 samples"


def test_the_run_figures_before_the_release_and_past_the_end():
    before = display(Phase.WAITING, written=1000, release_index=None, amplitude_m=0.0,
                     nominal_s=None)
    assert before.holding
    assert before.labels["since_release"] == "since release —"
    assert before.labels["expected"] == "expected settling: —"
    assert (before.decay_permille, before.decay_text) == (0, "decay recorded: 0 s of at most "
                                                             "1200 s")
    # before the release the release timeout applies, not the decay's longest record
    assert before.status_time == "elapsed 2 s, release within 118 s"
    assert display(release_index=2000 - 500 * 10).labels["expected"] == (
        "expected settling (model) 356 s, about 305 s to go")
    late = display(written=2000 + 500 * 400)  # 400 s after the release, past the model's 356 s
    assert late.labels["expected"] == "expected settling (model) 356 s, about 0 s to go"
    beyond = display(written=2000 + 500 * 1300,
                     settings=AcquisitionSettings(max_duration_s=1200.0))
    assert beyond.decay_permille == 1000


def test_lost_samples_only_for_a_gap_or_an_overflow():
    assert say.lost_samples(SampleGapError("gap", sample_index=1234)) == (
        "lost samples: from sample 1234 (gap)")
    assert say.lost_samples(BufferOverflowError("full", sample_index=7)) == (
        "lost samples: from sample 7 (overflow)")
    assert say.lost_samples(DeviceLostError("gone", sample_index=7)) is None
    assert say.lost_samples(None) is None


# -- the status panel -------------------------------------------------------------------------


def test_the_release_countdown_counts_whole_seconds_up_to_the_timeout():
    assert say.release_countdown(2.5, 8.0) == "release within 6 s (limit 8 s from the zero)"
    assert say.release_countdown(7.01, 8.0) == "release within 1 s (limit 8 s from the zero)"
    assert say.release_countdown(0.0, 120.0) == "release within 120 s (limit 120 s from the zero)"
    assert say.release_countdown(8.0, 8.0) == "no release within 8 s: the repetition fails"


EIGHT_S = AcquisitionSettings(release_displacement_m=0.03, release_timeout_s=8.0)


def test_before_the_release_the_panel_counts_down_to_the_release_timeout_from_the_zero():
    # zeroed at 1500 samples (3 s), 2500 samples at 500 Hz: 2 s of the 8 s allowed
    waiting = display(Phase.WAITING, written=2500, zero_index=1500, release_index=None,
                      settings=EIGHT_S)
    assert (waiting.phase, waiting.holding) == ("Displace", True)
    assert waiting.countdown == "release within 6 s (limit 8 s from the zero)"
    assert waiting.status_time == "elapsed 5 s, release within 6 s"
    assert not waiting.urgent
    holding = display(Phase.ARMED, written=3250, zero_index=1500, release_index=None,
                      settings=EIGHT_S)
    assert holding.phase == "Holding" and holding.countdown.startswith("release within 5 s")
    assert holding.urgent  # 4.5 s left: red
    # before the zero no release countdown: the timeout has not begun
    zeroing = display(Phase.ZEROING, written=4500, zero_index=None, release_index=None,
                      settings=EIGHT_S)
    assert zeroing.phase == "Zeroing" and zeroing.countdown == "" and not zeroing.urgent
    assert zeroing.status_time == "elapsed 9 s, not zeroed yet"


def rest_check(**kw):
    args = {"judged_s": 2.0, "window_s": 2.0, "waited_s": 7.4, "max_wait_s": None,
            "unsteady": (Unsteadiness("z1", "SD", 1.42e-4, 5e-6),
                         Unsteadiness("z2", "drift", -3.1e-5, 1e-6))}
    return RestCheck(**{**args, **kw})


def test_while_waiting_for_rest_the_panel_says_what_moves_and_for_how_long():
    check = rest_check()
    d = display(Phase.WAITING_FOR_REST, written=3700, zero_index=None, release_index=None,
                rest=check, settings=EIGHT_S)
    assert d.phase == "Waiting for rest" and not d.urgent
    assert d.countdown == ("not at rest: z1 SD 142.0 µm (at most 5 µm); z2 drift -31.00 µm/s "
                           "(at most 1 µm/s) (waited 7 s)")
    assert d.guidance == "Repetition 1/3: Waiting for the bench to come to rest: hands off."
    assert d.status_time == "elapsed 7 s, not zeroed yet"
    filling = display(Phase.WAITING_FOR_REST, written=400, zero_index=None, release_index=None,
                      rest=rest_check(judged_s=0.8, unsteady=()), settings=EIGHT_S)
    assert filling.countdown == "judging the bench at rest (0.8 s of 2 s)"
    # none reported yet, or a judgement of a later phase: nothing in the countdown's place
    assert display(Phase.WAITING_FOR_REST, written=10, zero_index=None, release_index=None,
                   settings=EIGHT_S).countdown == ""
    assert display(Phase.ZEROING, written=3700, zero_index=None, release_index=None, rest=check,
                   settings=EIGHT_S).countdown == ""


def test_during_the_decay_the_panel_says_the_time_in_the_band_and_to_the_stop():
    band = say.BandState(0.0015, since_release_s=40.8, in_band_s=12.4)
    d = display(band=band)
    assert d.phase == "Free decay" and not d.urgent and not d.holding
    assert d.countdown == "in band (±1.50 mm) for 12 s, stops in 18 s"  # 30 s margin
    assert display(band=None).countdown == ""  # the display has not read the release yet


def test_the_decay_countdown_outside_inside_and_at_the_longest_record():
    outside = say.BandState(0.0015, since_release_s=40.8, in_band_s=None)
    assert say.decay_countdown(outside, 30.0, 1200.0) == (
        "not yet in the band (±1.50 mm): stops 30 s after z1 stays inside")
    # inside for less than a second: an oscillation at the band's edge, in and out each cycle
    edge = say.BandState(0.0015, since_release_s=340.0, in_band_s=0.3)
    assert say.decay_countdown(edge, 30.0, 1200.0) == say.decay_countdown(outside, 30.0, 1200.0)
    assert say.decay_countdown(replace(edge, in_band_s=1.0), 30.0, 1200.0) == (
        "in band (±1.50 mm) for 1 s, stops in 29 s")
    # 1200 - 1180.5 = 19.5 s left of the longest record: it ends before 30 s in the band
    ending = say.BandState(0.0015, since_release_s=1180.5, in_band_s=None)
    assert say.decay_countdown(ending, 30.0, 1200.0) == (
        "not yet in the band (±1.50 mm): stops 30 s after z1 stays inside, at the latest in 20 s")
    inside = say.BandState(0.0015, since_release_s=40.8, in_band_s=12.4)
    assert say.decay_countdown(inside, 30.0, 1200.0) == "in band (±1.50 mm) for 12 s, stops in 18 s"
    # 4.8 s before the longest record ends, earlier than 30 s in the band
    late = say.BandState(0.001, since_release_s=1195.2, in_band_s=20.0)
    assert say.decay_countdown(late, 30.0, 1200.0) == "in band (±1.00 mm) for 20 s, stops in 5 s"
    over = say.BandState(0.001, since_release_s=100.0, in_band_s=31.0)
    assert say.decay_countdown(over, 30.0, 1200.0).endswith("for 31 s, stops in 0 s")


BAND_SETTINGS = AcquisitionSettings(release_displacement_m=0.03, settle_band=0.05,
                                    settle_margin_s=30.0)


def held_then_decaying() -> np.ndarray:
    """At 100 Hz: held at 30 mm up to sample 150 (the release), then 10 mm (outside a band of
    0.05 x 30 = 1.5 mm) up to sample 499, then 1 mm (inside) from sample 500 on."""
    z1 = np.full(3000, 0.001)
    z1[:151] = 0.03
    z1[151:500] = -0.01
    return z1


def test_the_band_watch_follows_the_stop_rule_block_by_block():
    z1 = held_then_decaying()
    watch = say.BandWatch(BAND_SETTINGS, 100.0)
    watch.add(0, z1[:100], None)
    assert watch.state is None
    watch.add(100, z1[100:140], 150)  # the release named before its sample was read
    assert watch.state is None
    watch.add(140, z1[140:400], 150)
    state = watch.state
    assert state.band_m == pytest.approx(0.0015)  # 5 % of z1 at the release sample
    assert state.since_release_s == pytest.approx(2.5) and state.in_band_s is None
    watch.add(400, z1[400:1700], 150)
    state = watch.state  # last outside: sample 499; newest 1699: 1200 samples inside
    assert state.in_band_s == pytest.approx(12.0) and state.since_release_s == pytest.approx(15.5)
    watch.add(1800, z1[1800:1900], 150)  # samples 1700..1799 were not read: not known inside
    assert watch.state.in_band_s == pytest.approx(1.0)
    watch.add(1900, np.array([0.002]), 150)  # out again
    assert watch.state.in_band_s is None


def test_the_band_watch_without_the_release_sample_takes_the_protocols_displacement():
    z1 = held_then_decaying()
    watch = say.BandWatch(replace(BAND_SETTINGS, release_displacement_m=0.02), 100.0)
    watch.add(0, z1[:1000], None)  # 2 s kept: samples 800..999, the release at 150 is gone
    watch.add(1000, z1[1000:1100], 150)
    assert watch.state.band_m == pytest.approx(0.001)  # 5 % of 20 mm
    # inside from sample 800 (the oldest kept: the ones before count as outside) to 1099
    assert watch.state.in_band_s == pytest.approx(3.0)


def test_the_band_watch_agrees_with_the_acquisitions_stop(tmp_path):
    """Fed the recording block by block, the watch says the decay stayed in the band for the
    settle margin (within one block) when the acquisition stopped as settled."""
    settings = AcquisitionSettings(max_duration_s=600.0, stop_when_settled=True,
                                   settle_margin_s=10.0)
    channels = load_channel_map().without("z2", "tension_1", "tension_2", "tension_3",
                                          "tension_4")

    def writer(device):
        meta = RunMetadata(software_version="test", device=device, model=Model.TMD)
        return RecordingWriter.create(tmp_path / "settled.h5", channels, meta)

    bench = SimulatedBench(Model.TMD, speed=AS_FAST_AS_POSSIBLE, seed=5, block_size=50)
    result = Acquisition(bench, channels, writer, settings).run()
    assert result.stop_reason is StopReason.SETTLED
    with open_recording(tmp_path / "settled.h5") as rec:
        z1 = rec.signal("z1")  # zeroed as the acquisition judged it
    watch = say.BandWatch(settings, 500.0)
    for first in range(0, z1.size, 50):
        watch.add(first, z1[first:first + 50], result.release_index)
    state = watch.state
    assert state.in_band_s == pytest.approx(10.0, abs=50 / 500.0)
    assert say.decay_countdown(state, 10.0, 600.0).endswith("stops in 0 s")


def rep_done(index, verdict, settling=None, simulated=None, reasons=("ok",)):
    return RepetitionResult("tmd", index, f"/out/tmd_rep{index}.h5", RunStatus.COMPLETE,
                            verdict, tuple(reasons), settling, simulated)


def test_a_tile_per_test_says_its_verdict_and_settling():
    passed = rep_done(1, Verdict.PASS, 356.314, 355.8, ("settling 356.31 s < 400 s",))
    assert say.verdict_tile(1, passed, running=False, final=False) == say.Tile(
        "Test 1\nPASS\nsettling 356.31 s\n(model 355.80 s)", say.PASS_COLOUR,
        "settling 356.31 s < 400 s")
    late = rep_done(2, Verdict.FAIL, 450.0, None, ("settling 450.00 s >= 400 s",))
    assert say.verdict_tile(2, late, running=False, final=False).text == (
        "Test 2\nFAIL\nsettling 450.00 s")
    timeout = rep_done(3, Verdict.ERROR, reasons=(
        "no release within 8 s of the zero: the end effector was displaced and held but not "
        "let go; recorded up to 8.1 s. Release sooner",))
    tile = say.verdict_tile(3, timeout, running=False, final=False)
    assert tile.text == "Test 3\nERROR\nno release within 8 s of the zero"
    assert tile.colour == say.ERROR_COLOUR and tile.tooltip.startswith("no release within 8 s")
    tiles = say.verdict_tiles(3, [passed], 2, final=False)
    assert [t.text for t in tiles[1:]] == ["Test 2\nrunning…", "Test 3\nto come"]
    assert tiles[1].colour == say.RUNNING_COLOUR and tiles[2].colour is None
    assert [t.text for t in say.verdict_tiles(3, [passed], 2, final=True)[1:]] == [
        "Test 2\nnot run", "Test 3\nnot run"]


def test_the_overall_verdict_counts_how_the_tests_ended():
    p = Verdict.PASS
    assert say.overall_tile(summary(rep(1, p), rep(2, p), rep(3, p)), None) == say.Tile(
        "PASS\n3 passed (of 3 tests)", say.PASS_COLOUR)
    failed = say.overall_tile(summary(rep(1, p), rep(2, Verdict.FAIL), rep(3, p)), None)
    assert failed == say.Tile("FAIL\n2 passed, 1 failed (of 3 tests)", say.ERROR_COLOUR)
    errors = say.overall_tile(summary(rep(1, p), rep(2, Verdict.ERROR), rep(3, Verdict.ERROR)),
                              None)
    assert errors.text == "FAIL\n1 passed, 2 errors (of 3 tests)"
    aborted = say.overall_tile(summary(rep(1, p), rep(2, Verdict.ABORTED), aborted=True), None)
    assert aborted == say.Tile("ABORTED\n1 passed, 1 aborted, 1 not run (of 3 tests)",
                               say.WARN_COLOUR)
    assert say.overall_tile(summary(rep(1, Verdict.FAIL)), None).text == (
        "FAIL\n1 failed, 2 not run (of 3 tests)")
    crashed = say.overall_tile(None, RuntimeError("disk full"))
    assert crashed == say.Tile("FAIL\nthe run failed (see the messages)", say.ERROR_COLOUR,
                               "disk full")


# -- the end of a run -------------------------------------------------------------------------


def rep(index, verdict, reasons=("ok",), settling=300.0, **kw):
    return RepetitionResult("tmd", index, f"/out/tmd_rep{index}.h5", RunStatus.COMPLETE,
                            verdict, tuple(reasons), settling, **kw)


def summary(*reps, aborted=False):
    protocol = load_protocol(ROOT / "protocols" / "tmd.toml")
    return RunSummary((ProtocolResult(protocol, 356.0, tuple(reps)),), "t0", "t1", aborted)


REPORT = Path("/out/report.md")


def test_a_run_that_passed():
    o = say.run_outcome(summary(rep(1, Verdict.PASS), rep(2, Verdict.PASS),
                                rep(3, Verdict.PASS)), None, REPORT)
    assert o.state is S.DONE and not o.error and o.report == REPORT
    assert o.message == "run done: all passed; report /out/report.md"
    assert (o.title, o.guidance) == ("Run done", "See Results; Start runs the protocol again.")


def test_a_run_that_did_not_all_pass_is_done():
    o = say.run_outcome(summary(rep(1, Verdict.PASS), rep(2, Verdict.FAIL), rep(3, Verdict.PASS)),
                        None, REPORT)
    assert o.state is S.DONE and not o.error
    assert o.message == "run done: not all passed; report /out/report.md"


def test_an_aborted_run_keeps_its_recordings():
    o = say.run_outcome(summary(rep(1, Verdict.PASS), rep(2, Verdict.ABORTED), aborted=True),
                        None, REPORT)
    assert o.state is S.ABORTED and not o.error
    assert o.message == ("run aborted: stopped by the operator; the recordings so far are kept; "
                         "report /out/report.md")
    assert (o.title, o.guidance) == ("Run aborted",
                                     "See Results; Start runs the protocol again.")


def test_errors_name_the_first_and_what_to_do():
    o = say.run_outcome(summary(rep(1, Verdict.PASS),
                                rep(2, Verdict.ERROR, ("device lost", "no decay"), None),
                                rep(3, Verdict.ERROR, ("timeout",), None)), None, REPORT)
    assert o.state is S.FAILED and o.error
    assert o.message == ("run failed: 2 of 3 repetitions ended in an error (first: device lost; "
                         "no decay); check the bench, then Start again; report /out/report.md")
    assert (o.title, o.guidance) == ("Run failed",
                                     "See Results; Start runs the protocol again.")


def test_a_run_that_raised_has_no_report():
    o = say.run_outcome(None, RuntimeError("disk full"), None)
    assert o.state is S.FAILED and o.error and o.report is None
    assert o.message == "the run failed: RuntimeError: disk full"
    assert say.run_outcome(summary(rep(1, Verdict.PASS)), OSError("x"), REPORT).report is None


# -- the bench --------------------------------------------------------------------------------


def test_the_bench_line_names_the_backend(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    inside = tmp_path / "daq" / "bench.toml"
    assert say.bench_line(None, inside) == (
        "backend: none, review only (start with --simulated-hardware or --backend ni to run "
        "tests); channel map daq/bench.toml")
    assert say.bench_line(BenchChoice(speed=math.inf, seed=4), inside) == (
        "backend: simulated bench (decay at speed max; seed 4); channel map daq/bench.toml")
    assert say.bench_line(BenchChoice(speed=10.0), "/elsewhere/b.toml") == (
        "backend: simulated bench (decay at speed x10; seed 1); channel map /elsewhere/b.toml")
    assert say.bench_line(BenchChoice("ni", ni_grpc="host:31763"), inside) == (
        "backend: NI-DAQmx via gRPC host:31763; channel map daq/bench.toml")
    assert say.bench_line(BenchChoice("ni"), inside) == (
        "backend: NI-DAQmx (local driver); channel map daq/bench.toml")


def test_the_devices_and_a_lost_monitor():
    device = DeviceInfo("simulated", {"PXI1Slot3": "PXIe-6363", "PXI1Slot2": "PXIe-4330"},
                        "one sample clock")
    assert say.devices_line(device) == ("simulated: PXI1Slot3: PXIe-6363, PXI1Slot2: "
                                        "PXIe-4330\none sample clock")
    assert say.connected_message(device) == "connected: PXI1Slot3: PXIe-6363, PXI1Slot2: PXIe-4330"
    assert say.monitor_lost(DeviceLostError("the device cannot be accessed")) == (
        "bench: the device cannot be accessed. Check the bench and its connection, then press "
        "Connect again.", "not connected: the device cannot be accessed")
    assert say.monitor_lost(None) == (
        "bench: the monitor stopped. Check the bench and its connection, then press Connect "
        "again.", "not connected: the monitor stopped")
    assert say.monitor_samples(1500) == "monitor: 1500 samples"


def test_the_zero_message_names_the_lasers_only():
    offsets = {"z1": 3e-5, "z2": -2e-5, "tension_1": 0.7}
    assert say.zeroed_message(offsets) == ("lasers zeroed (offsets z1 +0.030 mm, z2 -0.020 mm); "
                                           "each repetition zeroes again at rest")


def test_the_pretension_targets_at_rest():
    # at rest each upper corner carries two segments at f_pt + T_w, each lower two at f_pt
    p = Parameters().replace(f_pt=10.0, T_w=3.4)
    targets, explanation = say.pretension_targets(p)
    assert targets == pytest.approx([26.8, 26.8, 20.0, 20.0])
    assert "upper corners 2 (f_pt + T_w) = 26.80 N, lower 2 f_pt = 20.00 N" in explanation


def test_the_gauge_is_green_within_a_tenth_of_the_release():
    assert say.gauge_target(Release(displacement_m=0.03)) == pytest.approx((0.03, 0.003))
    assert say.gauge_target(Release(displacement_m=0.02)) == pytest.approx((0.02, 0.002))


def test_the_run_lines():
    protocol = load_protocol(ROOT / "protocols" / "tmd.toml")
    assert say.run_started_message(protocol, Path("/out/tmd-1")) == (
        "run started: tmd, 3 repetitions -> /out/tmd-1")
    assert say.zeroing_message(2, 3) == "repetition 2/3: zeroing"
    assert say.release_message(1, 3, 4.0) == ("repetition 1/3: release detected at 4.00 s (the "
                                              "decay is recorded)")
    assert say.out_root_line(Path("/out")) == "recordings go to a new folder in /out"
    assert say.out_folder_line(Path("/out/tmd-1")) == "recordings: /out/tmd-1"
    assert say.status_state(S.RECORDING) == "state: recording"


# -- the results ------------------------------------------------------------------------------


def test_a_repetitions_row_and_its_colour():
    r = rep(2, Verdict.FAIL, ("slow", "late"), 301.234, simulated_settling_time_s=290.0,
            rms_residual_m=0.00012345)
    assert say.repetition_cells(r, [r]) == ["2", "301.23", "290.00", "0.123", "fail",
                                            "slow; late", "tmd_rep2.h5"]
    error = rep(1, Verdict.ERROR, (), None)
    assert say.repetition_cells(error, [error, r]) == [
        "1", "—", "—", "—", "error", "", "tmd_rep1.h5"]
    assert say.verdict_colour(Verdict.PASS) is None
    assert say.verdict_colour(Verdict.ERROR) == "#ffb3b3"
    assert say.verdict_colour(Verdict.FAIL) == say.verdict_colour(Verdict.ABORTED) == "#ffe4a8"
    assert say.repetition_message(r) == "repetition 2: fail: slow; late -> /out/tmd_rep2.h5"


def test_every_attempt_of_a_repeated_test_says_whether_it_counts():
    first = replace(rep(2, Verdict.ABORTED, ("stopped on request",), None),
                    status=RunStatus.ABORTED)
    second = replace(rep(2, Verdict.PASS, settling=301.0, attempt=2),
                     path="/out/tmd_rep2_attempt2.h5")
    third = replace(rep(2, Verdict.ERROR, ("device lost",), None, attempt=3),
                    status=RunStatus.FAILED)
    one = rep(1, Verdict.PASS)
    assert say.attempt_cell(first, [one, first]) == "2"  # tried once: its number only
    assert say.counting_note([one, first]) == ""
    attempts = [one, first, second, third]
    # the last complete attempt counts, not the later failed one
    assert [say.attempt_cell(a, attempts) for a in attempts] == [
        "1", "2, attempt 1 (does not count)", "2, attempt 2 (counts)",
        "2, attempt 3 (does not count)"]
    assert say.counting_note(attempts) == (
        "several attempts of a test: each repetition counts its last complete attempt (its last "
        "attempt when none completed)")
    assert say.repetition_cells(second, attempts)[0] == "2, attempt 2 (counts)"
    # the tiles show the attempt that counts, and a test being repeated as running
    tiles = say.verdict_tiles(3, attempts, None, final=True)
    assert tiles[1].text == "Test 2 (attempt 2)\nPASS\nsettling 301.00 s"
    assert tiles[2].text == "Test 3\nnot run"
    assert say.verdict_tiles(3, [one, first], 2, final=False)[1].text == "Test 2\nrunning…"
    assert say.table2_column(356.0, 3, attempts, None, final=True)[1:4] == [
        "300.00", "301.00", "not run"]
    assert say.repetition_message(second) == (
        "repetition 2 (attempt 2): pass: ok -> /out/tmd_rep2_attempt2.h5")


def test_the_question_after_a_device_error_and_its_answers():
    lost = replace(rep(2, Verdict.ERROR, ("device PXI1Slot2 cannot be accessed",), None,
                       device_error=True), status=RunStatus.FAILED)
    assert say.device_error_question(lost) == (
        "Test 2 ended in a device or DAQ error: device PXI1Slot2 cannot be accessed.\n"
        "Reconnect the bench (cables, power, the chassis), then repeat test 2 into a new file; "
        "or stop the run: the tests after it are reported not run.")
    assert say.repeat_after_error_label(lost) == "Reconnect and repeat test 2"
    assert say.device_error_answered(lost, Decision.REPEAT) == (
        "test 2 is repeated into a new file (attempt 2)")
    assert say.device_error_answered(lost, Decision.STOP) == (
        "stopped after the error in test 2: the tests after it are not run")


def test_the_repeat_box_proposes_the_first_test_that_did_not_pass():
    passed, failed = rep(1, Verdict.PASS), rep(2, Verdict.FAIL)
    assert say.first_to_repeat(3, [passed, failed]) == 2
    assert say.first_to_repeat(3, [passed]) == 2  # not run
    fixed = rep(2, Verdict.PASS, attempt=2)
    assert say.first_to_repeat(2, [passed, failed, fixed]) == 1  # all pass: the first
    assert say.first_to_repeat(3, [passed, failed, fixed]) == 3
    assert say.repeat_started_message("tmd", 2, Path("/out/tmd-1")) == (
        "repeating test 2 of tmd into a new file in /out/tmd-1; the report is written anew "
        "with every attempt")


def test_the_table2_column_fills_as_the_repetitions_finish():
    assert say.table2_rows(3) == ["Simulated", "Test 1", "Test 2", "Test 3", "Tests: mean ± SD",
                                  "Tests: min to max (range)"]
    done = [rep(1, Verdict.PASS, settling=356.314), rep(2, Verdict.ABORTED, settling=None)]
    one = SettlingSpread.of([356.314])
    assert say.table2_column(356.0, 3, done, one, final=False) == [
        "356.00", "356.31", "aborted", "", "356.31 ± — (n = 1)", "356.31 to 356.31 (0.00)"]
    assert say.table2_column(None, 3, done, None, final=True) == [
        "—", "356.31", "aborted", "not run", "—", "—"]


def test_the_mean_and_sd_row_as_the_report_writes_it():
    # 300, 310, 320: mean 310, sample SD sqrt((100 + 0 + 100) / 2) = 10, range 20
    assert say.spread_cells(SettlingSpread.of([300.0, 320.0, 310.0])) == [
        "310.00 ± 10.00 (n = 3)", "300.00 to 320.00 (20.00)"]
    # 95.1, 95.5: mean 95.3, SD sqrt(2 * 0.2**2 / 1) = 0.283
    assert say.spread_cells(SettlingSpread.of([95.1, 95.5])) == [
        "95.30 ± 0.28 (n = 2)", "95.10 to 95.50 (0.40)"]
    assert say.spread_cells(None) == ["—", "—"]


def test_the_decay_plots_title():
    assert say.decay_title(rep(1, Verdict.ABORTED, settling=None)) == (
        "test 1: aborted, no decay recorded")
    decay = object()  # any recorded decay
    settled = rep(2, Verdict.PASS, settling=300.0, simulated_settling_time_s=301.5, decay=decay)
    assert say.decay_title(settled) == "test 2: pass, settling 300.00 s (simulated 301.50 s)"
    failed = rep(3, Verdict.ERROR, settling=None, decay=decay)
    assert say.decay_title(failed) == "test 3: error, settling none (simulated none)"


def test_the_settling_band_is_a_fraction_of_the_measured_release():
    assert say.settling_band_m(rep(1, Verdict.PASS, release_displacement_m=-0.03), 0.05) == (
        pytest.approx(0.0015))
    assert say.settling_band_m(rep(1, Verdict.PASS), 0.05) is None


def test_the_overlays_curves_and_envelope_of_a_test():
    # a decay about z_eq = 1 mm: 20 mm e^(-t / 10 s) cos(2 pi 2 Hz t), 20 s at 500 Hz; its
    # peaks every half period (0.25 s) at 20 mm e^(-t / 10 s)
    t = np.arange(10_000) / 500.0
    about = 0.02 * np.exp(-t / 10.0) * np.cos(2 * np.pi * 2.0 * t)
    decay = Decay(t, 0.001 + about, 0.001 + 0.5 * about, 0.001)
    model = 0.9 * about[:9_000]  # the model a little lower, and shorter than the record
    r = rep(2, Verdict.PASS, settling=15.0, decay=decay, simulated_z1=model,
            release_displacement_m=0.02)
    c = say.decay_curves(r, 0.05)
    assert c.index == 2 and c.band_m == pytest.approx(0.001) and c.settling_s == 15.0
    assert np.allclose(c.z1, about) and np.allclose(c.z2, 0.5 * about)
    assert c.peaks.t[:3] == pytest.approx([0.0, 0.25, 0.5])
    assert c.peaks.amplitude == pytest.approx(0.02 * np.exp(-c.peaks.t / 10.0), rel=1e-3)
    assert c.simulated_peaks.t[-1] < 18.0
    assert c.simulated_peaks.amplitude == pytest.approx(
        0.9 * 0.02 * np.exp(-c.simulated_peaks.t / 10.0), rel=1e-3)
    assert say.decay_curves(rep(1, Verdict.ERROR, settling=None), 0.05) is None
    assert say.model_name(3) == "model (from test 3's release)"
    assert say.band_name(0.0015) == "band ±1.50 mm"


# -- the protocol -----------------------------------------------------------------------------

PROTOCOL = """\
[protocol]
name = "{name}"
title = "A TMD test"
description = "For the presenter."
model = "tmd"
repetitions = 2

[parameters]
k_a = 12.0
m_a = 0.067

[adjustable]
k_a = {{ min = 4.0, max = 40.0 }}
m_a = {{ min = 0.02, max = 0.2 }}

[release]
displacement_m = 0.03
max_duration_s = 600
band = 0.05
settle_margin_s = 10

[sensors]
required = ["z1", "z2"]

[acceptance]
max_settling_time_s = 500
"""


@pytest.fixture
def folder(tmp_path) -> Path:
    for name in ("free", "tmd", "zeta"):
        (tmp_path / f"{name}.toml").write_text(PROTOCOL.format(name=name))
    (tmp_path / "broken.toml").write_text("[protocol]\n")
    return tmp_path


def offered(folder: Path) -> ProtocolChoice:
    choice = ProtocolChoice()
    for path in sorted(folder.glob("*.toml")):
        choice.add(path)
    return choice


def test_the_default_is_tmd_and_an_invalid_file_is_offered_as_such(folder):
    choice = offered(folder)
    assert [e.label for e in choice.entries] == ["broken (invalid)", "free", "tmd", "zeta"]
    assert choice.default_index() == 2
    (folder / "tmd.toml").unlink()
    assert offered(folder).default_index() == 0
    entry = choice.select(0)
    assert choice.protocol is None and choice.base is None and "broken.toml" in entry.error
    assert choice.index_of(folder / "zeta.toml") == 3 and len(choice.entries) == 4


def test_changes_are_checked_kept_and_listed_as_run_takes_them(folder):
    choice = offered(folder)
    choice.select(2)
    assert not choice.adjust("k_a", "12")  # unchanged
    assert choice.adjust("k_a", "10")
    assert choice.adjust("m_a", "0.1")
    assert choice.protocol.parameters.k_a == 10.0 and choice.base.parameters.k_a == 12.0
    assert choice.assignments() == ["k_a=10.0", "m_a=0.1"]
    with pytest.raises(ProtocolError) as refused:
        choice.adjust("k_a", "50")
    assert str(refused.value) == "k_a = 50 is outside the protocol's limits [4, 40]"
    with pytest.raises(ProtocolError):
        choice.adjust("k_a", "stiff")
    assert choice.protocol.parameters.k_a == 10.0 and choice.protocol.parameters.m_a == 0.1
    choice.select(2)  # chosen again: as the file says
    assert choice.assignments() == []


def test_a_file_changed_on_disk_is_read_again(folder):
    choice = offered(folder)
    choice.select(2)
    choice.adjust("k_a", "10")
    (folder / "tmd.toml").write_text(PROTOCOL.format(name="tmd").replace("repetitions = 2",
                                                                         "repetitions = 3"))
    choice.reload()
    assert choice.protocol.repetitions == 3 and choice.protocol.parameters.k_a == 12.0


def test_the_protocols_texts(folder):
    p = load_protocol(folder / "tmd.toml")
    html = say.protocol_html(p)
    assert html.startswith("<b>A TMD test (m_a = 0.067 kg, k_a = 12 N/m)</b><br>For the "
                           "presenter.<br>model <b>tmd</b>; "
                           "2 repetitions; release from +30.0 mm, band 5%, at most 600 s, "
                           "stop 10 s after settling<br>a repetition passes when: settling "
                           "time &lt; 500 s<br>")
    assert say.protocol_html(p.with_adjustments(["k_a=20"])).startswith(
        "<b>A TMD test (m_a = 0.067 kg, k_a = 20 N/m (protocol: 12 N/m))</b><br>")
    fixed = say.fixed_parameters(p)
    assert fixed.startswith("fixed parameters: m_e = ")
    assert "k_a" not in fixed and "m_a" not in fixed and "mu = " in fixed
    k_a = Adjustable("k_a", 4.0, 40.0)
    assert say.adjustable_label(k_a) == "k_a (N/m), [4, 40]"
    assert say.adjustable_tooltip(k_a).endswith("; allowed [4, 40] N/m")
    assert say.adjustment_refused("k_a", "50", "too stiff") == "k_a = '50' refused: too stiff"
    assert say.adjustment_set("k_a", 10.0) == "k_a set to 10 N/m"
    assert say.invalid_protocol_message(Path("/p/bad.toml"), "no name") == (
        "protocol bad.toml is invalid: no name")
    assert say.changed_on_disk(p).endswith("tmd.toml changed since it was chosen and is read "
                                           "again: check it, then Start")


def test_the_presenter_imports_no_qt():
    code = ("import sys, app.gui.presenter, app.gui.protocol_choice; "
            "print(sorted(m for m in sys.modules if m.startswith(('PySide6', 'pyqtgraph'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


def test_numbers_read_without_minus_zero():
    assert signed(-0.002, 2) == "+0.00" and signed(-0.006, 2) == "-0.01"
    assert fmt(None) == "—" and fmt(0.1234, 3) == "0.123"
