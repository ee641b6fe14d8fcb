"""Damaged, truncated, foreign and random files: one verdict each, in bounded time, never a
traceback (the fixtures/ corpus, and loops over cut sizes and flipped bytes)."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from daq.reader import VerdictKind, validate_recording

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
RECORDINGS = FIXTURES / "recordings"
EXPECTED = json.loads((FIXTURES / "expected.json").read_text())
CLI = [sys.executable, "-m", "app.cli"]
SECONDS_PER_FILE = 5.0  # a hang guard under load, not a timing goal (see benchmarks/)


def corpus() -> list[Path]:
    return sorted(RECORDINGS.iterdir())


def test_the_corpus_is_complete_and_small():
    assert {p.name for p in corpus()} == set(EXPECTED)
    # every corpus (recordings 3.1 MB, imports 1.3 MB, sweep and bench files 0.8 MB): a clone
    # stays light
    assert sum(p.stat().st_size for p in FIXTURES.rglob("*") if p.is_file()) < 6e6


def test_validate_gives_every_file_its_expected_verdict_line():
    files = corpus()
    done = subprocess.run([*CLI, "validate", *map(str, files), "--json"], capture_output=True,
                          text=True, timeout=SECONDS_PER_FILE * len(files), check=False)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    rows = json.loads(done.stdout)
    assert [Path(r["path"]).name for r in rows] == [p.name for p in files]
    for row in rows:
        name = Path(row["path"]).name
        assert row["kind"] == EXPECTED[name], (name, row["verdict"])
        assert row["verdict"] and "\n" not in row["verdict"]
        assert row["ok"] == (EXPECTED[name] == "complete")
    text = subprocess.run([*CLI, "validate", *map(str, files)], capture_output=True, text=True,
                          timeout=SECONDS_PER_FILE * len(files), check=False)
    verdicts = [line for line in text.stdout.splitlines() if not line.startswith("  ")]
    assert len(verdicts) == len(files) and not text.stderr  # indented: calibration lines


def test_analyze_gives_every_recording_a_row():
    files = corpus()
    done = subprocess.run([*CLI, "analyze", str(RECORDINGS), "--json", "--workers", "2"],
                          capture_output=True, text=True,
                          timeout=30 + SECONDS_PER_FILE * len(files), check=False)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    rows = {Path(r["file"]).name: r for r in json.loads(done.stdout)}
    assert set(rows) == {p.name for p in files}  # the folder named *.h5 too
    for name, row in rows.items():
        assert row["ok"] == (EXPECTED[name] == "complete"), (name, row["reason"])
        if not row["ok"]:  # one judgement: analyze gives validate's verdict as its reason
            assert row["reason"] == validate_recording(RECORDINGS / name).verdict, name


@pytest.mark.parametrize("source", ["small.h5", "killed.h5"])
def test_every_cut_is_truncated(tmp_path, source):
    """A copy cut anywhere from 0 bytes to one byte short is told as truncated (an empty file
    as not a recording), whether the writer closed it or died (SWMR flags set)."""
    raw = (RECORDINGS / source).read_bytes()
    sizes = [*range(0, 4096, 9), *range(4096, len(raw), 1999), len(raw) - 1]
    cut = tmp_path / "cut.h5"
    for size in sizes:
        cut.write_bytes(raw[:size])
        verdict = validate_recording(cut)
        expected = VerdictKind.NOT_A_RECORDING if size == 0 else VerdictKind.TRUNCATED
        assert verdict.kind is expected, (size, verdict.verdict)


@pytest.mark.parametrize("source", ["small.h5", "killed.h5"])
def test_flipped_bytes_never_escape_the_verdict(tmp_path, source):
    """A flipped byte anywhere in the metadata gives a one-line verdict, never an exception;
    in a checksummed data chunk it is always corrupt."""
    raw = (RECORDINGS / source).read_bytes()
    damaged = tmp_path / "flip.h5"
    for offset in range(0, 6000, 7):
        data = bytearray(raw)
        data[offset] ^= 0xFF
        damaged.write_bytes(bytes(data))
        verdict = validate_recording(damaged)
        assert verdict.verdict and "\n" not in verdict.verdict, offset
    with h5py.File(RECORDINGS / source, "r", swmr=True) as f:
        chunk = f["entry/data/z1"].id.get_chunk_info(0)
    for offset in range(chunk.byte_offset, chunk.byte_offset + chunk.size - 4, 997):
        data = bytearray(raw)
        data[offset] ^= 0x01
        damaged.write_bytes(bytes(data))
        assert validate_recording(damaged).kind is VerdictKind.CORRUPT, offset


def test_import_sources_import_to_valid_recordings(tmp_path):
    csv = subprocess.run([*CLI, "import", str(FIXTURES / "import" / "tmd.csv"), "--model", "tmd",
                          "--out", str(tmp_path / "csv.h5")], capture_output=True, text=True,
                         check=False)
    assert csv.returncode == 0, csv.stderr
    tdms = subprocess.run([*CLI, "import", str(FIXTURES / "import" / "tmd.tdms"), "--model",
                           "tmd", "--map", "z1=Lasers/EndEffector", "--map", "z2=Lasers/Damper",
                           "--out", str(tmp_path / "tdms.h5")], capture_output=True, text=True,
                          check=False)
    assert tdms.returncode == 0, tdms.stderr
    for name in ("csv.h5", "tdms.h5"):
        assert validate_recording(tmp_path / name).ok


def test_a_damaged_header_in_a_file_a_swmr_writer_held_is_corrupt(tmp_path):
    """Opened in SWMR mode, HDF5 would retry the failing checksum 100 times with doubling
    sleeps (hours); the bounded retries give the verdict at once."""
    raw = bytearray((RECORDINGS / "killed.h5").read_bytes())
    assert raw[11] & 0x04  # superblock v3 status flags: a SWMR writer had it open
    root_header = int.from_bytes(raw[36:44], "little")
    raw[root_header + 8] ^= 0xFF
    damaged = tmp_path / "header.h5"
    damaged.write_bytes(bytes(raw))
    verdict = validate_recording(damaged)
    assert verdict.kind is VerdictKind.CORRUPT and "checksum" in verdict.verdict
