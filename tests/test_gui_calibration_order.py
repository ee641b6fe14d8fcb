"""The window's calibration panel checks the bench (its lease, the hardware's identity) before
it asks the operator to slacken the cables: a refusal comes at once, with no question."""
# ruff: noqa: E402 (the imports follow need(): without those packages the file is skipped)

from pathlib import Path

from tests.needs import need, need_qt

need_qt()
need("nidaqmx")

from PySide6 import QtWidgets

from analysis import Model
from app.run_setup import BenchChoice
from daq.channels import load_channel_map
from daq.simulated import SimulatedBench
from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer
from tests.gui_helpers import click, connect, messages, open_window


def test_the_tare_question_comes_after_the_bench_is_checked(qtbot, tmp_path, monkeypatch):
    bench_file = tmp_path / "bench.toml"
    bench_file.write_text(Path(load_channel_map().source).read_text())
    asked = []

    def question(*args, **kwargs):
        asked.append(messages(window))
        return QtWidgets.QMessageBox.StandardButton.No

    monkeypatch.setattr(QtWidgets.QMessageBox, "question", question)
    with SimulatedDaqmxServer(lambda: SimulatedBench(Model.TMD, seed=3, speed=5.0,
                                                     block_size=50)) as server:
        window = open_window(qtbot, tmp_path, BenchChoice("ni", ni_grpc=server.address),
                             bench_path=bench_file)
        connect(qtbot, window, ready=False)
        panel = window.calibration_panel
        click(qtbot, panel.tare_button)
        qtbot.waitUntil(lambda: "tare cancelled: nothing written" in messages(window),
                        timeout=15000)
        assert len(asked) == 1 and "tare: checking the bench…" in asked[0]
        qtbot.waitUntil(panel.tare_button.isEnabled, timeout=15000)
        with server._chassis.lock:  # a module swapped for one simulated in NI MAX
            server._chassis.hardware.simulated_devices = True
        click(qtbot, panel.tare_button)
        def since_cancelled():
            return messages(window).split("tare cancelled: nothing written")[-1]

        qtbot.waitUntil(lambda: "nothing written" in since_cancelled(), timeout=15000)
        assert len(asked) == 1  # refused before any question
        assert "is simulated in NI MAX" in since_cancelled()
        assert bench_file.read_text() == Path(load_channel_map().source).read_text()
        window.shutdown()
