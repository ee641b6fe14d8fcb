"""Hand-edited sweep files given to ``sweep --resume``: refused in one line (exit 2) before
anything is computed, the file byte for byte as it was (the fixtures/sweep_files/ corpus)."""

import json
import shutil
from pathlib import Path

import pytest

from app.cli.main import main

FOLDER = Path(__file__).resolve().parent.parent / "fixtures" / "sweep_files"
EXPECTED = json.loads((FOLDER / "expected.json").read_text())
DAMAGED = sorted(name for name, words in EXPECTED.items() if words is not None)


def resume(tmp_path: Path, name: str, capsys) -> tuple[int, str, str, Path]:
    """``sweep --resume`` of a copy of ``name`` (the refusal must not touch it)."""
    path = tmp_path / name
    shutil.copyfile(FOLDER / name, path)
    with pytest.raises(SystemExit) as exc:  # argparse exits, the command returns
        raise SystemExit(main(["sweep", "--resume", str(path), "--json"]))
    out, err = capsys.readouterr()
    return exc.value.code, out, err, path


def test_the_corpus_is_as_its_generator_made_it():
    names = {p.name for p in FOLDER.iterdir()} - {"expected.json"}
    assert names == set(EXPECTED) and len(DAMAGED) >= 40
    assert {"partial.h5", "partial.csv", "partial_estimate.csv"} <= names


@pytest.mark.parametrize("name", DAMAGED)
def test_a_hand_edited_sweep_file_is_refused_before_computing(tmp_path, capsys, name):
    code, out, err, path = resume(tmp_path, name, capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert f"--resume {path}: not a readable sweep file" in err and EXPECTED[name] in err, err
    assert out == ""
    assert path.read_bytes() == (FOLDER / name).read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == [name]  # no temporary file left either


@pytest.mark.parametrize("name", ["partial.h5", "partial.csv", "partial_estimate.csv"])
def test_the_unedited_partial_files_resume(tmp_path, capsys, name):
    code, out, err, path = resume(tmp_path, name, capsys)
    assert code == 0, err
    assert json.loads(out)["out"] == str(path)
    assert (json.loads(out)["uncertainty"] is not None) == ("estimate" in name)
    from app.sweep_file import read_sweep

    before, _ = read_sweep(FOLDER / name)
    after, _ = read_sweep(path)
    assert before.pending.tolist() == [2] and after.complete
    assert after.settling_time_s[:2].tolist() == before.settling_time_s[:2].tolist()


def test_the_unedited_statistic_sweep_reads_with_its_distribution():
    from app.sweep_file import read_sweep

    whole, _ = read_sweep(FOLDER / "partial_statistic.csv")
    assert whole.pending.tolist() == [2] and whole.uncertainty.size == 3
    assert whole.not_settled[:2].tolist() == [0.0, 0.0]
