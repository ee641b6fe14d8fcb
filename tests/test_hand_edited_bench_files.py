"""Hand-edited bench files (fixtures/bench_files/): ``calibrate status``, ``calibrate tare``,
``devices`` and ``record`` refuse a damaged one in one line naming the file and the problem
(exit 2) before anything is measured or any server asked, the file untouched; a good one (a
byte-order mark, CRLF or CR line endings, comments below the calibration line) is read, and a
save keeps every byte but the tables it updates and the entries it adds."""

import json
import shutil
import tomllib
from pathlib import Path

import pytest

import app.cli.main as cli
from analysis import Model
from daq import calibration
from daq.calibration_text import with_current
from daq.channels import load_channel_map
from daq.errors import ConfigurationError
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench
from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer

FOLDER = Path(__file__).resolve().parent.parent / "fixtures" / "bench_files"
EXPECTED = json.loads((FOLDER / "expected.json").read_text())
DAMAGED = sorted(name for name, words in EXPECTED.items() if isinstance(words, str))
UNSAVABLE = sorted(name for name, words in EXPECTED.items() if isinstance(words, dict))
"""Layouts ``status`` reads but a save cannot edit in place: ``tare`` refuses them."""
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
    assert len(DAMAGED) >= 86 and len(GOOD) >= 10 and len(UNSAVABLE) >= 4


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


@pytest.mark.parametrize("name", UNSAVABLE)
def test_a_layout_a_save_cannot_edit_is_read_and_refused_before_measuring(
        tmp_path, capsys, no_measuring, name):
    path = copied(tmp_path, name)
    code, out, err = command(["calibrate", "status", "--bench", str(path)], capsys)
    assert code == 0, err
    for what in (["tare", "--yes"], ["shunt", "--yes"],
                 ["laser", "z1", "--positions-mm", "-50", "50"]):
        code, out, err = command(["calibrate", *what, "--bench", str(path)], capsys)
        assert code == 2, err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert f"{path}: " in err and EXPECTED[name]["tare"] in err, err
        assert ".new" not in err and out == ""
    assert path.read_bytes() == (FOLDER / name).read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == [name]  # no backup, no temporary file


def _header(line: bytes) -> dict | None:
    """What a table header line declares, as TOML reads it (None: not a header)."""
    try:
        return tomllib.loads(line.decode()) if line.lstrip().startswith(b"[") else None
    except tomllib.TOMLDecodeError:
        return None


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
        updated = [{"calibration": {c: {}}} for c in ZEROS]
        kept, inside = [], False
        for line in lines_before[head.count(newline):]:
            declared = _header(line)
            if declared is not None:
                inside = declared in updated
            if not inside or not line.strip() or line.lstrip().startswith((b"#", b"[")):
                kept.append(line)
        assert _subsequence(kept, lines_after)
    else:
        assert after.startswith(before.rstrip(b"\r\n"))
    rows = calibration.history(path)
    assert [r.channel for r in rows[-4:]] == list(ZEROS)
    assert len(rows) == len(calibration.history(FOLDER / name)) + 4
    cells = load_channel_map(path)
    assert {c: cells[c].bridge.zero_mv_per_v for c in ZEROS} == pytest.approx(ZEROS)


def _tare_result() -> calibration.TareResult:
    zeros = tuple(calibration.ZeroChange(
        name, zero, 0.0, calibration.Reading(name, zero, 1e-4, 1000, "mV/V"), 15.0)
        for name, zero in ZEROS.items())
    return calibration.TareResult("2026-12-17T09:30:00Z", zeros)


@pytest.mark.parametrize("name", UNSAVABLE)
def test_a_save_that_cannot_edit_the_file_names_the_bench_file_not_its_temporary(tmp_path,
                                                                                 name):
    path = copied(tmp_path, name)
    with pytest.raises(ConfigurationError) as refused:
        calibration.save(path, _tare_result())
    assert str(refused.value).startswith(f"{path}: ") and ".new" not in str(refused.value)
    assert path.read_bytes() == (FOLDER / name).read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([name, f".{name}.lock"])


def test_a_tare_whose_save_fails_after_measuring_prints_the_values_not_written(
        tmp_path, capsys, server, monkeypatch):
    """The file edited into a layout a save cannot update between the check and the save."""
    path = copied(tmp_path, "layout_inline_table.toml")
    monkeypatch.setattr(calibration, "check_writable", lambda bench_path: None)
    code, out, err = command(["calibrate", "tare", "--bench", str(path), "--ni-grpc",
                              server.address, "--yes", "--seconds", "0.2"], capsys)
    assert code == 1, err
    assert f"NOT written to {path}" in out and "tension_1  +0.041" in out
    assert f"cannot update {path}: {path}: " in err and ".new" not in err, err
    assert path.read_bytes() == (FOLDER / "layout_inline_table.toml").read_bytes()


def test_a_new_table_goes_before_the_history_however_its_first_header_is_spelled():
    tail = ('\n[calibration.z1]\nmethod = "x"\n\n[[ calibration . history ]] # first\n'
            'channel = "z1"\n')
    assert with_current(tail, "z2", {"method": "laser two-point"}, "\n") == (
        '\n[calibration.z1]\nmethod = "x"\n\n[calibration.z2]\nmethod = "laser two-point"\n\n'
        '[[ calibration . history ]] # first\nchannel = "z1"\n')
