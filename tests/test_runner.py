"""The protocol runner on the simulated bench: repetitions, verdicts, reports, stopping."""

import json
from dataclasses import replace
from pathlib import Path

import pytest

from app.protocol import Acceptance, load_protocol
from app.report import write_report
from app.runner import ProtocolRunner, RunnerStage, Verdict
from daq.adjustment import Adjustment
from daq.channels import load_channel_map
from daq.errors import ConfigurationError
from daq.reader import open_recording, validate_recording
from daq.recording import RunStatus
from daq.simulated import AS_FAST_AS_POSSIBLE, Fault, FaultKind, Operator, SimulatedBench

ROOT = Path(__file__).parent.parent
CHANNELS = load_channel_map()


def simulated(protocol, k):
    return SimulatedBench(protocol.model, protocol.parameters,
                          operator=Operator(displacement_m=protocol.release.displacement_m),
                          speed=AS_FAST_AS_POSSIBLE, seed=k, block_size=1000)


def test_three_repetitions_pass_and_are_reported(tmp_path):
    tmd = load_protocol(ROOT / "protocols/tmd.toml")
    stages = []
    runner = ProtocolRunner([tmd], simulated, CHANNELS, tmp_path,
                            on_progress=lambda p: stages.append(p.stage))
    summary = runner.run()
    assert summary.all_passed and not summary.aborted
    result = summary.protocols[0]
    assert result.verdict is Verdict.PASS and len(result.repetitions) == 3
    for rep in result.repetitions:
        assert validate_recording(rep.path).ok
        # the simulated bench is the model: measured and simulated agree within the noise
        assert abs(rep.settling_time_s - rep.simulated_settling_time_s) < 3.0
        assert rep.rms_residual_m < 2e-5
    assert result.simulated_settling_time_s is not None
    assert stages.count(RunnerStage.REPETITION_DONE) == 3 and stages[-1] is RunnerStage.FINISHED
    report = write_report(summary, tmp_path)
    text = report.read_text()
    assert "| Simulated |" in text and "| Test 3 |" in text and tmd.sha256 in text
    assert summary.software_version in text
    for png in ("tmd.png", "settling_times.png"):
        assert (tmp_path / png).read_bytes()[:4] == b"\x89PNG"
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["protocols"][0]["sha256"] == tmd.sha256 and data["all_passed"]


def test_a_failing_criterion_fails(tmp_path):
    tmd = load_protocol(ROOT / "protocols/tmd.toml")
    strict = replace(tmd, repetitions=1, acceptance=Acceptance(max_settling_time_s=100.0))
    summary = ProtocolRunner([strict], simulated, CHANNELS, tmp_path).run()
    rep = summary.protocols[0].repetitions[0]
    assert rep.verdict is Verdict.FAIL and ">= 100" in rep.reasons[0]
    assert not summary.all_passed


def test_stop_during_the_second_repetition(tmp_path):
    tmd = load_protocol(ROOT / "protocols/tmd.toml")
    runner = None

    def progress(p):
        if p.repetition == 2 and p.acquisition is not None and p.acquisition.samples > 20000:
            runner.request_stop()

    runner = ProtocolRunner([tmd], simulated, CHANNELS, tmp_path, on_progress=progress,
                            progress_interval_s=0.0)
    summary = runner.run()
    reps = summary.protocols[0].repetitions
    assert summary.aborted and len(reps) == 2
    assert reps[0].status is RunStatus.COMPLETE and reps[0].verdict is Verdict.PASS
    assert reps[1].status is RunStatus.ABORTED and reps[1].verdict is Verdict.ABORTED
    assert validate_recording(reps[1].path).verdict.startswith("aborted")
    assert not (tmp_path / "tmd_rep3.h5").exists()
    text = write_report(summary, tmp_path).read_text()
    assert "ABORTED" in text and "not run" in text


def test_a_fault_gives_an_error_verdict_not_a_physics_one(tmp_path):
    free = load_protocol(ROOT / "protocols/free.toml")

    def faulty(protocol, k):
        return SimulatedBench(protocol.model, protocol.parameters, speed=AS_FAST_AS_POSSIBLE,
                              faults=[Fault(FaultKind.DEVICE_LOST, 100.0)] if k == 2 else [])

    summary = ProtocolRunner([free], faulty, CHANNELS, tmp_path).run()
    verdicts = [r.verdict for r in summary.protocols[0].repetitions]
    # a device error stops the protocol: repetition 3 is not run (it ran before issue #17)
    assert verdicts == [Verdict.PASS, Verdict.ERROR]
    assert "cannot be accessed" in summary.protocols[0].repetitions[1].reasons[0]
    assert summary.protocols[0].not_run == (3,) and not (tmp_path / "free_rep3.h5").exists()


def test_operator_and_note_reach_every_recording_and_the_report(tmp_path):
    free = replace(load_protocol(ROOT / "protocols/free.toml"), repetitions=2)
    runner = ProtocolRunner([free], simulated, CHANNELS.without("z2"), tmp_path,
                            operator="A. Lovelace", note="cable 3 re-tensioned")
    summary = runner.run()
    write_report(summary, tmp_path)
    for rep in summary.protocols[0].repetitions:
        with open_recording(rep.path) as rec:
            assert (rec.operator, rec.note) == ("A. Lovelace", "cable 3 re-tensioned")
    assert "A. Lovelace" in (tmp_path / "report.md").read_text()
    data = json.loads((tmp_path / "summary.json").read_text())
    assert (data["operator"], data["note"]) == ("A. Lovelace", "cable 3 re-tensioned")


def test_operator_name_and_note_are_bounded(tmp_path):
    free = load_protocol(ROOT / "protocols/free.toml")
    with pytest.raises(ValueError, match="operator name"):
        ProtocolRunner([free], simulated, CHANNELS, tmp_path, operator="x" * 81)
    with pytest.raises(ValueError, match="note"):
        ProtocolRunner([free], simulated, CHANNELS, tmp_path, note="x" * 1001)


class Unplugged(SimulatedBench):
    """A backend that cannot be opened (a missing driver, a device not there)."""

    def open(self, channels):
        raise ConfigurationError("NI-DAQmx is not installed on this computer")


def test_a_backend_that_cannot_open_lists_no_recording(tmp_path):
    free = replace(load_protocol(ROOT / "protocols/free.toml"), repetitions=2)
    summary = ProtocolRunner([free], lambda p, k: Unplugged(p.model, p.parameters), CHANNELS,
                             tmp_path).run()
    reps = summary.protocols[0].repetitions
    # a backend that cannot open is a device error: the second repetition is not run
    assert [r.verdict for r in reps] == [Verdict.ERROR]
    assert all(r.path == "" and "not installed" in r.reasons[0] for r in reps)
    assert summary.protocols[0].not_run == (2,)
    text = write_report(summary, tmp_path).read_text()
    assert ".h5" not in text and text.count("| none |") == 1
    assert "1 of 2 repetitions not run (repetition 2): stopped after a device or DAQ error" in text
    assert not list(tmp_path.glob("*.h5"))


def test_every_recording_and_the_report_name_the_parameters_used(tmp_path):
    free = replace(load_protocol(ROOT / "protocols/free.toml"), repetitions=1)
    tense = free.with_adjustments(["f_pt=12"])
    summary = ProtocolRunner([tense], simulated, CHANNELS.without("z2"), tmp_path).run()
    heading = "Free vibration, no damper, 30 mm (l_o = 1.06 m, f_pt = 12 N (protocol: 10 N))"
    with open_recording(summary.protocols[0].repetitions[0].path) as rec:
        assert rec.title == f"{heading}, repetition 1/1"
        assert rec.adjustments == (Adjustment("f_pt", 10.0, 12.0, "N"),)
        assert rec.parameters == tense.parameters and rec.parameters.f_pt == 12.0
    text = write_report(summary, tmp_path).read_text()
    assert f"## free: {heading}\n" in text and f"sha256 `{free.sha256}`" in text
    assert ("adjusted for this run (the parameters used differ from the protocol file's): "
            "f_pt = 12 N (protocol: 10 N)") in text
    data = json.loads((tmp_path / "summary.json").read_text())["protocols"][0]
    assert data["title"] == heading and data["sha256"] == free.sha256
    assert data["adjustments"] == [{"name": "f_pt", "protocol_value": 10.0, "value": 12.0,
                                    "unit": "N"}]


def test_a_protocol_run_as_written_says_so(tmp_path):
    free = replace(load_protocol(ROOT / "protocols/free.toml"), repetitions=1)
    summary = ProtocolRunner([free], simulated, CHANNELS.without("z2"), tmp_path).run()
    with open_recording(summary.protocols[0].repetitions[0].path) as rec:
        assert rec.adjustments == ()
        assert rec.title == ("Free vibration, no damper, 30 mm (l_o = 1.06 m, f_pt = 10 N), "
                             "repetition 1/1")
    text = write_report(summary, tmp_path).read_text()
    assert "- adjustments: none (the parameters are the protocol file's)\n" in text
    assert json.loads((tmp_path / "summary.json").read_text())["protocols"][0][
        "adjustments"] == []
