"""Hand-edited bench files (fixtures/bench_files/): ``calibrate status``, ``calibrate tare``,
``devices`` and ``record`` refuse a damaged one in one line naming the file and the problem
(exit 2) before anything is measured or any server asked, the file untouched; a good one (a
byte-order mark, CRLF or CR line endings, comments below the calibration line) is read, and a
save keeps every byte but the tables it updates and the entries it adds."""

import json
import shutil
from pathlib import Path

import pytest

import app.cli.main as cli
from analysis import Model
from daq import calibration
from daq.channels import load_channel_map
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench
from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer

FOLDER = Path(__file__).resolve().parent.parent / "fixtures" / "bench_files"
EXPECTED = json.loads((FOLDER / "expected.json").read_text())
DAMAGED = sorted(name for name, words in EXPECTED.items() if words is not None)
GOOD = sorted(name for name, words in EXPECTED.items() if words is None)
ZEROS = {"tension_1": 0.041, "tension_2": -0.022, "tension_3": 0.0274, "tension_4": -0.0109}
"""The server's zero balances: within 1 % of the rated output of the corpus's tare (0.051,
-0.032, 0.0174, -0.0009 mV/V) and 3 % of the certificate's zero (none: 0), the default limits."""


def copied(tmp_path: Path, name: str) -> Path:
    path = tmp_path / name
    shutil.copyfile(FOLDER / name, path)
    return path


def command(argv: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:  # argparse exits, the command returns
        raise SystemExit(cli.main(argv))
    out, err = capsys.readouterr()
    return exc.value.code, out, err


def test_the_corpus_is_as_its_generator_made_it():
    assert {p.name for p in FOLDER.iterdir()} - {"expected.json"} == set(EXPECTED)
    assert len(DAMAGED) >= 86 and len(GOOD) >= 8


@pytest.fixture
def no_measuring(monkeypatch):
    """Opening the hardware fails the test: a refusal must come before any measuring."""
    def measured(args):
        raise AssertionError("the bench was opened for measuring")

    monkeypatch.setattr("app.cli.commands.calibrate._backend", measured)


@pytest.mark.parametrize("name", DAMAGED)
@pytest.mark.parametrize("what", ["status", "tare"])
def test_a_hand_edited_bench_file_is_one_line_before_measuring(tmp_path, capsys, no_measuring,
                                                               name, what):
    path = copied(tmp_path, name)
    yes = ["--yes"] if what == "tare" else []
    code, out, err = command(["calibrate", what, "--bench", str(path), *yes], capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert str(path) in err and EXPECTED[name] in err, err
    assert out == ""
    assert path.read_bytes() == (FOLDER / name).read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == [name]  # no backup, no temporary file


def _no_devices_asked(*args, **kwargs):
    raise AssertionError("the devices were asked before the bench file was checked")


@pytest.mark.parametrize("name", DAMAGED)
@pytest.mark.parametrize("what", ["devices", "record"])
def test_every_command_reading_a_bench_file_refuses_it_alike(tmp_path, capsys, monkeypatch,
                                                             name, what):
    monkeypatch.setattr("daq.ni.check_devices", _no_devices_asked)
    path = copied(tmp_path, name)
    argv = {"devices": ["devices"],
            "record": ["record", "--simulated-hardware", "--model", "free", "--speed", "max",
                       "--duration", "1", "--out", str(tmp_path / "x.h5")]}[what]
    code, out, err = command([*argv, "--bench", str(path)], capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert str(path) in err and EXPECTED[name] in err, err
    assert out == ""
    assert [p.name for p in tmp_path.iterdir()] == [name]  # no recording, no temporary file


@pytest.mark.parametrize("name", GOOD)
def test_a_good_bench_file_gives_its_status(tmp_path, capsys, no_measuring, name):
    path = copied(tmp_path, name)
    code, out, err = command(["calibrate", "status", "--bench", str(path), "--json"], capsys)
    assert code == 0, err
    history = json.loads(out)["history"]
    assert len(history) == (0 if name in ("good_marker_only.toml", "good_no_section.toml")
                            else 5)
    assert path.read_bytes() == (FOLDER / name).read_bytes()


def _subsequence(short: list[str], long: list[str]) -> bool:
    rest = iter(long)
    return all(line in rest for line in short)


@pytest.fixture(scope="module")
def server():
    channels = load_channel_map()

    def bench():
        return SimulatedBench(Model.TMD, seed=3, speed=AS_FAST_AS_POSSIBLE, block_size=50)

    with SimulatedDaqmxServer(bench, channels, bridge_zero_mv_per_v=ZEROS) as s:
        s.slack_cables = True
        yield s


@pytest.mark.parametrize("name", GOOD)
def test_a_tare_keeps_every_byte_it_does_not_update(tmp_path, capsys, server, name):
    path = copied(tmp_path, name)
    before = (FOLDER / name).read_bytes()
    code, _, err = command(["calibrate", "tare", "--bench", str(path), "--ni-grpc",
                              server.address, "--yes", "--seconds", "0.2"], capsys)
    assert code == 0, err
    after = path.read_bytes()
    bom = before.startswith(b"\xef\xbb\xbf")
    assert after.startswith(b"\xef\xbb\xbf") == bom
    newline = b"\r\n" if b"\r\n" in before else (b"\r" if b"\n" not in before else b"\n")
    lines_before, lines_after = before.split(newline), after.split(newline)
    if newline == b"\r\n":
        assert after.count(b"\n") == after.count(b"\r\n")
    else:
        assert (b"\n" if newline == b"\r" else b"\r") not in after
    marker = calibration.MARKER.encode()
    head, sep, _ = before.partition(marker)
    if sep:
        assert after.startswith(head + marker)
        # below the line, only the updated tables' key lines changed: every other line kept
        updated = {f"[calibration.{c}]".encode() for c in ZEROS}
        kept, inside = [], False
        for line in lines_before[head.count(newline):]:
            if line.startswith(b"["):
                inside = line in updated
            if not inside or not line.strip() or line.startswith((b"#", b"[")):
                kept.append(line)
        assert _subsequence(kept, lines_after)
    else:
        assert after.startswith(before.rstrip(b"\r\n"))
    rows = calibration.history(path)
    assert [r.channel for r in rows[-4:]] == list(ZEROS)
    assert len(rows) == len(calibration.history(FOLDER / name)) + 4
    cells = load_channel_map(path)
    assert {c: cells[c].bridge.zero_mv_per_v for c in ZEROS} == pytest.approx(ZEROS)
