"""A run's output names on a case-insensitive disk (Windows, macOS): protocols whose names
differ only in case, or a protocol named like the report's settling chart, are refused."""

from pathlib import Path

import pytest

from app.run_setup import BenchChoice, RunRequest, RunSetupError, prepare_run

ROOT = Path(__file__).parent.parent


def protocol(folder: Path, name: str) -> Path:
    path = folder / f"{name}.toml"
    path.write_text((ROOT / "protocols" / "free.toml").read_text().replace(
        'name = "free"', f'name = "{name}"', 1))
    return path


@pytest.mark.parametrize(("names", "words"), [
    (("fast", "FAST"), "protocol 'FAST' and protocol 'fast' differ only in case"),
    (("a", "b", "Tmd_1", "tmd_1"), "protocol 'tmd_1' and protocol 'Tmd_1' differ only"),
])
def test_names_alike_but_for_case_are_refused(tmp_path, names, words):
    paths = []
    for i, name in enumerate(names):  # one folder each: the files do not collide here
        (tmp_path / str(i)).mkdir()
        paths.append(protocol(tmp_path / str(i), name))
    with pytest.raises(RunSetupError) as err:
        prepare_run(RunRequest(paths, BenchChoice()))
    assert words in str(err.value) and "case-insensitive disk" in str(err.value)


def test_names_that_differ_beyond_case_are_accepted(tmp_path):
    prepared = prepare_run(RunRequest([protocol(tmp_path, "fast"), protocol(tmp_path, "slow")],
                                      BenchChoice()))
    assert [p.name for p in prepared.protocols] == ["fast", "slow"]
