"""The window's decisions without Qt: the state machine, the enabled controls with every extra
condition, and the texts the operator reads, against hand-written expectations."""

import math
import subprocess
import sys
from pathlib import Path

import pytest

from analysis import Parameters
from app.gui import presenter as say
from app.gui.formats import fmt, signed
from app.gui.presenter import Presenter, RunState, controls
from app.gui.protocol_choice import ProtocolChoice
from app.protocol import Adjustable, ProtocolError, Release, load_protocol
from app.run_setup import BenchChoice
from app.runner import ProtocolResult, RepetitionResult, RunnerStage, RunSummary, Verdict
from daq.acquisition import Phase
from daq.backend import DeviceInfo
from daq.errors import BufferOverflowError, DeviceLostError, SampleGapError
from daq.recording import RunStatus

ROOT = Path(__file__).parent.parent
S = RunState
CONTROLS = ("choose_work", "connect", "disconnect", "zero", "calibrate", "start", "release",
            "abort", "open_recording")
# state: (choose work, connect, disconnect, zero, calibrate, start, release, abort, open)
# with a valid protocol, a backend, the box "release with the Release button" checked and the
# end effector held
ENABLED = {
    S.IDLE: (1, 1, 0, 0, 0, 0, 0, 0, 1),
    S.CONNECTED: (1, 0, 1, 1, 1, 1, 0, 0, 1),
    S.ARMED: (0, 0, 0, 0, 0, 0, 1, 1, 1),
    S.RECORDING: (0, 0, 0, 0, 0, 0, 0, 1, 1),
    S.ANALYSING: (0, 0, 0, 0, 0, 0, 0, 1, 1),
    S.DONE: (1, 0, 1, 1, 1, 1, 0, 0, 1),
    S.ABORTED: (1, 0, 1, 1, 1, 1, 0, 0, 1),
    S.FAILED: (1, 0, 1, 1, 1, 1, 0, 0, 1),
}
READY = {"manual_release": True, "holding": True, "protocol_ok": True, "backend": True,
         "calibrating": False, "aborting": False}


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


def test_an_abort_under_way_cannot_be_asked_twice():
    for state in (S.ARMED, S.RECORDING, S.ANALYSING):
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
    ready = {"manual_release": True, "protocol_ok": True, "backend": True, "calibrating": False}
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


def test_the_runners_stage_overrides_the_guidance_only_while_analysing():
    assert say.stage_guidance(RunnerStage.ANALYSING, 2) == "Analysing repetition 2…"
    for stage in (None, RunnerStage.ACQUIRING, RunnerStage.REPETITION_DONE):
        assert say.stage_guidance(stage, 2) is None


RELEASE = Release(displacement_m=0.03, max_duration_s=1200.0)


def display(**kw):
    args = {"written": 22400, "rate_hz": 500.0, "release_index": 2000, "amplitude_m": 0.004828,
            "nominal_s": 356.0, "release": RELEASE, "manual_release": False}
    return say.run_display(Phase.DECAY, 1, 3, **{**args, **kw})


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
    before = say.run_display(Phase.WAITING, 1, 3, written=1000, rate_hz=500.0,
                             release_index=None, amplitude_m=0.0, nominal_s=None,
                             release=RELEASE, manual_release=False)
    assert before.holding
    assert before.labels["since_release"] == "since release —"
    assert before.labels["expected"] == "expected settling: —"
    assert (before.decay_permille, before.decay_text) == (0, "decay recorded: 0 s of at most "
                                                             "1200 s")
    assert before.status_time == "elapsed 2 s, remaining ≤ 1200 s"
    assert display(release_index=2000 - 500 * 10).labels["expected"] == (
        "expected settling (model) 356 s, about 305 s to go")
    late = display(written=2000 + 500 * 400)  # 400 s after the release, past the model's 356 s
    assert late.labels["expected"] == "expected settling (model) 356 s, about 0 s to go"
    beyond = display(written=2000 + 500 * 1300, release=Release(max_duration_s=1200.0))
    assert beyond.decay_permille == 1000


def test_lost_samples_only_for_a_gap_or_an_overflow():
    assert say.lost_samples(SampleGapError("gap", sample_index=1234)) == (
        "lost samples: from sample 1234 (gap)")
    assert say.lost_samples(BufferOverflowError("full", sample_index=7)) == (
        "lost samples: from sample 7 (overflow)")
    assert say.lost_samples(DeviceLostError("gone", sample_index=7)) is None
    assert say.lost_samples(None) is None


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
    assert o.guidance == "Run done. See Results; Start runs the protocol again."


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
    assert o.guidance == "Run aborted. See Results; Start runs the protocol again."


def test_errors_name_the_first_and_what_to_do():
    o = say.run_outcome(summary(rep(1, Verdict.PASS),
                                rep(2, Verdict.ERROR, ("device lost", "no decay"), None),
                                rep(3, Verdict.ERROR, ("timeout",), None)), None, REPORT)
    assert o.state is S.FAILED and o.error
    assert o.message == ("run failed: 2 of 3 repetitions ended in an error (first: device lost; "
                         "no decay); check the bench, then Start again; report /out/report.md")
    assert o.guidance == "Run failed. See Results; Start runs the protocol again."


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
    assert say.repetition_cells(r) == ["2", "301.23", "290.00", "0.123", "fail", "slow; late",
                                       "tmd_rep2.h5"]
    assert say.repetition_cells(rep(1, Verdict.ERROR, (), None)) == [
        "1", "—", "—", "—", "error", "", "tmd_rep1.h5"]
    assert say.verdict_colour(Verdict.PASS) is None
    assert say.verdict_colour(Verdict.ERROR) == "#ffb3b3"
    assert say.verdict_colour(Verdict.FAIL) == say.verdict_colour(Verdict.ABORTED) == "#ffe4a8"
    assert say.repetition_message(r) == "repetition 2: fail: slow; late -> /out/tmd_rep2.h5"


def test_the_table2_column_fills_as_the_repetitions_finish():
    assert say.table2_rows(3) == ["Simulated", "Test 1", "Test 2", "Test 3"]
    done = [rep(1, Verdict.PASS, settling=356.314), rep(2, Verdict.ABORTED, settling=None)]
    assert say.table2_column(356.0, 3, done, final=False) == ["356.00", "356.31", "aborted", ""]
    assert say.table2_column(None, 3, done, final=True) == ["—", "356.31", "aborted", "not run"]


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
    assert html.startswith("<b>A TMD test</b><br>For the presenter.<br>model <b>tmd</b>; "
                           "2 repetitions; release from +30.0 mm, band 5%, at most 600 s, "
                           "stop 10 s after settling<br>acceptance: settling time < 500 s<br>")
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
