"""Between repetitions the runner is a gate: the bench the previous repetition left is waited for,
a device or DAQ error stops the run (or is repeated, if the hook says so), and a repetition can be
run again after the run into a new file, with every attempt in the report."""
import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import h5py
import pytest

from analysis import Model
from app.cli.main import main as cli_main
from app.protocol import load_protocol
from app.report import write_report
from app.run_setup import BenchChoice, RunRequest, backend_factory, prepare_run
from app.runner import MAX_ATTEMPTS, Decision, ProtocolRunner, RunnerStage, Verdict
from daq.acquisition import Phase
from daq.channels import load_channel_map
from daq.reader import open_recording, validate_recording
from daq.recording import RunStatus
from daq.simulated import (
    AS_FAST_AS_POSSIBLE,
    BenchMotion,
    Fault,
    FaultKind,
    Operator,
    Sensors,
    SimulatedBench,
)

ROOT = Path(__file__).parent.parent
CHANNELS = load_channel_map()
RATE = CHANNELS.rate_hz
NO_RELEASE = Fault(FaultKind.NO_RELEASE, 8.0)


def protocol_file(tmp_path, repetitions=2, extra=""):
    """The free protocol, fewer repetitions, an 8 s release timeout, ``extra`` appended."""
    text = (ROOT / "protocols/free.toml").read_text().replace(
        "repetitions = 3", f"repetitions = {repetitions}").replace(
        "[release]", "[release]\nrelease_timeout_s = 8")
    path = tmp_path / "free.toml"
    path.write_text(text + extra)
    return path


def lose_device(at_s, *, when):
    """A factory of simulated benches that lose their device at ``at_s`` when ``when(k, n)``
    (repetition k, n-th call of the factory)."""
    calls = []

    def make(protocol, k):
        calls.append(k)
        faults = [Fault(FaultKind.DEVICE_LOST, at_s)] if when(k, len(calls)) else []
        return SimulatedBench(protocol.model, protocol.parameters, speed=AS_FAST_AS_POSSIBLE,
                              seed=k, faults=faults, block_size=1000)

    make.calls = calls
    return make


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# -- the bench the previous repetition left ----------------------------------------------------


def test_a_release_timeout_leaves_the_bench_held_and_the_next_repetition_waits(tmp_path):
    """Repetition 1 times out with the end effector held at +30 mm; the operator lets go when
    it ends, and calms the swing by hand at the start of repetition 2, whose zero waits for it:
    the zero is the lasers' own offset, not a point of the swing."""
    prepared = prepare_run(RunRequest((protocol_file(tmp_path),),
                                      BenchChoice(faults=(NO_RELEASE,))))
    seen = []
    runner = prepared.runner(tmp_path / "out", on_progress=seen.append)
    runner.out_dir.mkdir()
    first, second = runner.run().protocols[0].repetitions
    assert first.status is RunStatus.FAILED and not first.device_error
    assert "no release within 8 s of the zero" in first.reasons[0]
    assert second.verdict is Verdict.PASS  # the protocol went on after a procedure failure
    with open_recording(second.path) as rec:
        raw = rec.signal("z1", zeroed=False)
        at_rest = next(e.sample_index for e in rec.events if e.kind == "at_rest")
        zero = rec.zero_offsets["z1"]
    assert raw[:500].max() - raw[:500].min() > 0.01  # swinging by centimetres at the start
    calm = Operator().calm_s * RATE
    assert at_rest >= calm  # judged at rest only once the hand let go of the calmed bench
    assert zero == pytest.approx(Sensors().laser_zero_offsets_m[0], abs=3e-6)
    waits = [p.acquisition.rest for p in seen if p.repetition == 2 and p.acquisition
             and p.acquisition.phase is Phase.WAITING_FOR_REST and p.acquisition.rest.window_full]
    assert waits and waits[0].unsteady[0].channel == "z1"
    assert "not at rest: z1 SD" in waits[0].describe()


def test_hands_off_the_next_repetition_fails_not_at_rest_and_the_protocol_goes_on(tmp_path):
    protocol = load_protocol(protocol_file(tmp_path, 3, "\n[at_rest]\nmax_wait_s = 20\n"))
    motion = BenchMotion()

    def hands_off(p, k):
        return SimulatedBench(p.model, p.parameters, speed=AS_FAST_AS_POSSIBLE, seed=k,
                              operator=Operator(calm_s=None), motion=motion, block_size=1000,
                              faults=[NO_RELEASE] if k == 1 else [])

    summary = ProtocolRunner([protocol], hands_off, CHANNELS, tmp_path).run()
    reps = summary.protocols[0].repetitions
    assert [r.status for r in reps] == [RunStatus.FAILED] * 3  # none stopped the protocol
    assert not summary.stopped_by and not any(r.device_error for r in reps)
    for rep in reps[1:]:
        assert "bench not at rest within 20 s" in rep.reasons[0]
        with open_recording(rep.path) as rec:
            assert rec.n_samples == 20 * RATE and rec.events[0].kind == "fault:not_at_rest"
            assert all(math.isnan(v) for v in rec.zero_offsets.values())  # nothing zeroed
            assert rec.settings["at_rest"] == protocol.at_rest.as_dict()  # the limits used


def test_the_factory_keeps_one_bench_per_protocol():
    tmd = load_protocol(ROOT / "protocols/tmd.toml")
    free = load_protocol(ROOT / "protocols/free.toml")
    make = backend_factory(BenchChoice(faults=(NO_RELEASE,)))
    a, b, c = make(tmd, 1), make(tmd, 2), make(free, 1)
    assert a.motion is b.motion and c.motion is not a.motion
    assert (a.faults, b.faults, c.faults) == ((NO_RELEASE,), (), ())  # the first acquisition's
    assert (a.seed, b.seed) == (2, 3)  # each repetition its own noise, as before


# -- a device or DAQ error ---------------------------------------------------------------------


def test_a_device_error_stops_the_run_and_the_report_says_what_was_not_run(tmp_path):
    free = load_protocol(ROOT / "protocols/free.toml")
    later = replace(free, name="free_later", repetitions=2)
    factory = lose_device(20.0, when=lambda k, n: k == 2)
    runner = ProtocolRunner([free, later], factory, CHANNELS, tmp_path)
    summary = runner.run()
    first, second = summary.protocols
    assert [r.verdict for r in first.repetitions] == [Verdict.PASS, Verdict.ERROR]
    assert first.repetitions[1].device_error and factory.calls == [1, 2]
    assert first.not_run == (3,) and second.not_run == (1, 2) and not second.attempts
    assert "stopped after a device or DAQ error in free repetition 2: device" in (
        summary.stopped_by)
    assert first.not_run_reason == second.not_run_reason == summary.stopped_by
    assert summary.status == "stopped" and not summary.aborted and not summary.all_passed
    assert sorted(p.name for p in tmp_path.glob("*.h5")) == ["free_rep1.h5", "free_rep2.h5"]
    report = write_report(summary, tmp_path).read_text()
    assert "**STOPPED**" in report
    assert ("1 of 3 repetitions not run (repetition 3): stopped after a device or DAQ error in "
            "free repetition 2") in report
    assert "2 of 2 repetitions not run (repetitions 1, 2): stopped after" in report
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["status"] == "stopped" and data["stopped_by"] == summary.stopped_by
    assert [(p["not_run"], p["repetitions_not_run"]) for p in data["protocols"]] == [
        ([3], 1), ([1, 2], 2)]
    assert data["protocols"][0]["not_run_reason"] == summary.stopped_by
    assert data["protocols"][0]["at_rest"] == free.at_rest.as_dict()
    assert data["protocols"][0]["repetitions"][1]["attempts"][0]["device_error"] is True


def test_the_hook_can_repeat_the_repetition_after_the_operator_reconnected(tmp_path):
    free = load_protocol(ROOT / "protocols/free.toml")
    asked = []

    def reconnected(failed):
        asked.append(failed)
        return Decision.REPEAT

    stages = []
    factory = lose_device(20.0, when=lambda k, n: n == 2)  # only the first try of repetition 2
    summary = ProtocolRunner([free], factory, CHANNELS, tmp_path, on_device_error=reconnected,
                             on_progress=lambda p: stages.append((p.stage, p.repetition,
                                                                  p.attempt))).run()
    result = summary.protocols[0]
    assert [(a.index, a.attempt, a.verdict) for a in result.attempts] == [
        (1, 1, Verdict.PASS), (2, 1, Verdict.ERROR), (2, 2, Verdict.PASS), (3, 1, Verdict.PASS)]
    assert [(a.index, a.attempt) for a in asked] == [(2, 1)] and asked[0].device_error
    assert (RunnerStage.REPETITION_STARTED, 2, 2) in stages
    assert result.counting(2).attempt == 2 and summary.all_passed
    assert validate_recording(tmp_path / "free_rep2.h5").verdict.startswith("failed")
    assert validate_recording(tmp_path / "free_rep2_attempt2.h5").ok
    report = write_report(summary, tmp_path).read_text()
    assert "| 2 | 1 (does not count) | `free_rep2.h5` | failed |" in report
    assert "| 2 | 2 (counts) | `free_rep2_attempt2.h5` | complete |" in report
    assert "each repetition counts its last complete attempt" in report


def test_repeating_is_bounded():
    free = replace(load_protocol(ROOT / "protocols/free.toml"), repetitions=1)
    factory = lose_device(0.5, when=lambda k, n: True)
    summary = ProtocolRunner([free], factory, CHANNELS, Path("/nonexistent"),
                             on_device_error=lambda _failed: Decision.REPEAT).run()
    # the recordings cannot be created there: each attempt fails before its first sample
    assert len(summary.protocols[0].attempts) == MAX_ATTEMPTS
    assert summary.stopped_by == "" and summary.status == "complete"  # nothing left to run


# -- repeat one repetition after the run ---------------------------------------------------------


def test_repeat_after_the_run_writes_a_new_file_and_the_report_anew(tmp_path):
    # at 100x a decay lasts seconds: progress reports come during it (as fast as possible, the
    # first one of repetition 2's decay came after it had ended, and nothing was stopped)
    prepared = prepare_run(RunRequest((protocol_file(tmp_path),), BenchChoice(speed=100.0)))
    out = tmp_path / "out"
    out.mkdir()
    runner = None
    stop_in = [2]  # the repetitions to stop, in turn, once their decay is recorded

    def stop_in_the_decay(p):
        if stop_in and p.repetition == stop_in[0] and p.acquisition and (
                p.acquisition.since_release_s):
            stop_in.pop(0)
            runner.request_stop()

    runner = prepared.runner(out, on_progress=stop_in_the_decay)
    summary, report = prepared.run_and_report(runner)
    assert summary.aborted and "**ABORTED**" in report.read_text()
    kept = {p.name: digest(p) for p in out.glob("*.h5")}
    assert sorted(kept) == ["free_rep1.h5", "free_rep2.h5"]
    (out / "free_rep2_attempt2.h5").write_bytes(b"not ours")  # a name taken: never overwritten
    before = report.stat().st_ino

    summary, report = prepared.repeat_and_report(runner, "free", 2)
    assert (out / "free_rep2_attempt2.h5").read_bytes() == b"not ours"
    assert validate_recording(out / "free_rep2_attempt3.h5").ok
    assert {name: digest(out / name) for name in kept} == kept  # the recordings are untouched
    assert not summary.aborted and summary.all_passed  # the aborted attempt no longer counts
    assert report.stat().st_ino != before  # replaced (a new file), not rewritten in place
    text = report.read_text()
    assert "**complete**" in text and "ABORTED" not in text
    assert "| 2 | 1 (does not count) | `free_rep2.h5` | aborted |" in text
    assert "| 2 | 3 (counts) | `free_rep2_attempt3.h5` | complete |" in text
    data = json.loads((out / "summary.json").read_text())
    rep2 = data["protocols"][0]["repetitions"][1]
    assert rep2["attempt"] == 3 and rep2["path"].endswith("free_rep2_attempt3.h5")
    assert [(a["attempt"], a["counts"]) for a in rep2["attempts"]] == [(1, False), (3, True)]
    assert data["counting_rule"].startswith("each repetition counts its last complete attempt")
    with open_recording(out / "free_rep2_attempt3.h5") as rec:
        assert rec.settings["attempt"] == 3
    with h5py.File(out / "free_rep2_attempt3.h5", "r") as f:
        assert f["entry/title"][()].decode().endswith("repetition 2/2, attempt 3")
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary left

    stop_in.append(1)  # a repeat of a complete repetition, aborted: the complete one counts
    summary, report = prepared.repeat_and_report(runner, "free", 1)
    first = summary.protocols[0]
    assert [a.status for a in first.attempts_of(1)] == [RunStatus.COMPLETE, RunStatus.ABORTED]
    assert first.counting(1).attempt == 1 and not summary.aborted and summary.all_passed
    assert "| 1 | 2 (does not count) | `free_rep1_attempt2.h5` | aborted |" in report.read_text()
    for bad in (("tmd", 1), ("free", 3)):
        with pytest.raises(ValueError):
            runner.repeat(*bad)


# -- headless against the NI test server ----------------------------------------------------------


def test_a_device_lost_in_repetition_1_leaves_one_recording_and_exit_1(tmp_path, capsys):
    from tests.needs import need

    need("nidaqmx")
    from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer

    lost = [Fault(FaultKind.DEVICE_LOST, 8.0)]
    out = tmp_path / "out"
    with SimulatedDaqmxServer(lambda: SimulatedBench(Model.TMD, speed=AS_FAST_AS_POSSIBLE,
                                                     faults=lost, seed=3), CHANNELS) as server:
        code = cli_main(["run", "protocols/tmd.toml", "--backend", "ni", "--ni-grpc",
                         server.address, "--out", str(out)])
    assert code == 1
    assert [p.name for p in out.glob("*.h5")] == ["tmd_rep1.h5"]
    report = (out / "report.md").read_text()
    assert ("2 of 3 repetitions not run (repetitions 2, 3): stopped after a device or DAQ error "
            "in tmd repetition 1: device PXI1Slot2 cannot be accessed") in report
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "stopped" and summary["protocols"][0]["not_run"] == [2, 3]
    assert "the repetitions after it were not run" in capsys.readouterr().err
