"""CSV and TDMS records given to ``cdpr-bench import`` (the fixtures/import_files/ corpus): a
damaged one is refused in one line naming the problem (exit 2, no traceback, nothing written), a
good one (time columns rounded by printing, epoch time stamps, --rate) imports into a recording
that ``validate`` calls complete, with the time base the file was made with."""

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli.main import main
from daq.reader import open_recording, validate_recording

FOLDER = Path(__file__).resolve().parent.parent / "fixtures" / "import_files"
EXPECTED = json.loads((FOLDER / "expected.json").read_text())
DAMAGED = sorted(name for name, case in EXPECTED.items() if case["refusal"] is not None)
GOOD = sorted(name for name, case in EXPECTED.items() if case["refusal"] is None)
RATES = {"300hz": 300.0, "256hz": 256.0}
"""The rate each good file was made at (500 Hz unless its name says)."""


def imported(tmp_path: Path, name: str, capsys) -> tuple[int, str, str, Path]:
    out = tmp_path / "out.h5"
    with pytest.raises(SystemExit) as exc:  # argparse exits, the command returns
        raise SystemExit(main(["import", str(FOLDER / name), "--model", "tmd", "--out",
                               str(out), *EXPECTED[name]["argv"]]))
    stdout, stderr = capsys.readouterr()
    return exc.value.code, stdout, stderr, out


def test_the_corpus_is_as_its_generator_made_it():
    assert {p.name for p in FOLDER.iterdir()} - {"expected.json"} == set(EXPECTED)
    assert len(DAMAGED) >= 65 and len(GOOD) >= 30
    assert sum(n.endswith(".tdms") for n in DAMAGED) >= 25


@pytest.mark.parametrize("name", DAMAGED)
def test_a_damaged_record_is_one_line_and_writes_nothing(tmp_path, capsys, name):
    code, out, err, _ = imported(tmp_path, name, capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert EXPECTED[name]["refusal"] in err, err
    assert out == "" and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", GOOD)
def test_a_good_record_imports_complete_at_its_own_rate(tmp_path, capsys, name):
    code, out, err, path = imported(tmp_path, name, capsys)
    assert code == 0, err
    verdict = validate_recording(path)
    assert verdict.ok and verdict.verdict.startswith("complete:"), verdict.verdict
    rate = next((r for key, r in RATES.items() if key in name), 500.0)
    with open_recording(path) as rec:
        assert rec.rate_hz == pytest.approx(rate, rel=1e-9)
        assert rec.n_samples == round(1.0 * rate) + 1
        z1 = rec.signal("z1")
        assert np.all(np.isfinite(z1)) and np.max(np.abs(z1)) == pytest.approx(0.03, rel=0.01)
    assert f"at {rate:g} Hz" in out


@pytest.mark.parametrize(("name", "first"), [("epoch_us.csv", 1_765_432_100.0),
                                             ("offset_start.csv", 12.5),
                                             ("epoch_ms_units.csv", 1_765_432_100.0)])
def test_an_offset_time_base_is_kept_as_the_time_of_the_first_sample(tmp_path, capsys, name,
                                                                      first):
    code, _, err, path = imported(tmp_path, name, capsys)
    assert code == 0, err
    with open_recording(path) as rec:
        assert rec.settings["source_time_of_first_sample_s"] == pytest.approx(first, abs=1e-6)


def test_the_release_time_counts_in_the_source_time_base(tmp_path, capsys):
    code, out, err, _ = imported(tmp_path, "release_time.csv", capsys)
    assert code == 0, err
    assert out.endswith("release at sample 50\n")  # 3.1 s in a base starting at 3.0 s, 500 Hz


@pytest.mark.parametrize("rate", ["nan", "inf", "0", "-300"])
def test_a_rate_that_is_not_a_positive_finite_number_is_refused(tmp_path, capsys, rate):
    out = tmp_path / "out.h5"
    code = main(["import", str(FOLDER / "rate_no_time.csv"), "--model", "tmd", "--rate", rate,
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "must be a positive, finite rate in Hz" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_the_rate_overrides_the_time_column(tmp_path, capsys):
    """A 500 Hz record declared 250 Hz: 250 Hz is what is written (the operator's word)."""
    out = tmp_path / "out.h5"
    assert main(["import", str(FOLDER / "fixed_4dp_500hz.csv"), "--model", "tmd", "--rate",
                 "250", "--out", str(out)]) == 0
    with open_recording(out) as rec:
        assert rec.rate_hz == 250.0
