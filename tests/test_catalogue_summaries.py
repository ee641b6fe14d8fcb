"""Hand-edited run summaries (issue 18): a summary.json that does not read as a run's never
stops ``history --rebuild`` or ``--sync``; its run row is left out and named, its recordings
are still indexed (without a run verdict)."""

import json
import shutil

import pytest

from app.catalogue.hook import CatalogueWriter
from app.catalogue.index import SUMMARY, run_verdicts
from app.catalogue.rebuild import rebuild, sync
from app.catalogue.store import Catalogue

GOOD = {"status": "complete", "all_passed": True, "started": "2026-12-17T20:56:52+00:00",
        "finished": "2026-12-17T20:56:54+00:00",
        "protocols": [{"name": "fast", "repetitions": [
            {"path": "fast_rep1.h5", "verdict": "pass",
             "attempts": [{"path": "fast_rep1.h5", "verdict": "pass"}]}]}]}


def edited(change) -> str:
    summary = json.loads(json.dumps(GOOD))
    change(summary)
    return json.dumps(summary)


def repetition(summary: dict) -> dict:
    return summary["protocols"][0]["repetitions"][0]


UNREAD = {  # the summary's bytes -> what the line naming it says
    "bom": (b"\xef\xbb\xbf" + json.dumps(GOOD).encode(), "byte-order mark"),
    "latin-1": (json.dumps({**GOOD, "note": "\xe9"}, ensure_ascii=False).encode("latin-1"),
                "is not UTF-8"),
    "deep": (b'{"a":' + b"[" * 100_000 + b"]" * 100_000 + b"}", "nested too deep"),
    "list": (b"[1, 2]", "is not a JSON object"),
    "null": (b"null", "is not a JSON object"),
    "not json": (b"{status", "is not JSON"),
    "protocols a dict": (edited(lambda s: s.__setitem__("protocols", {"a": 1})).encode(),
                         "'protocols' is not a list"),
    "all_passed NaN": (edited(lambda s: s.__setitem__("all_passed", float("nan"))).encode(),
                       "'all_passed' is not true or false"),
    "no status": (edited(lambda s: s.pop("status")).encode(), "has no 'status'"),
}
ODD_BUT_READ = {  # a run row is indexed; the repetitions that do not read give no verdict
    "repetitions strings": edited(lambda s: s["protocols"][0].__setitem__("repetitions", ["x"])),
    "repetitions lists": edited(lambda s: s["protocols"][0].__setitem__("repetitions", [[1]])),
    "attempts strings": edited(lambda s: repetition(s).__setitem__("attempts", ["x"])),
    "verdict a dict": edited(lambda s: repetition(s)["attempts"][0].__setitem__("verdict", {})),
    "path a number": edited(lambda s: repetition(s)["attempts"][0].__setitem__("path", 5)),
    "started year 1": edited(lambda s: s.__setitem__("started", "0001-01-01T00:00:00+14:00")),
    "finished year 9999": edited(lambda s: s.__setitem__("finished",
                                                          "9999-12-31T23:59:59-14:00")),
}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """One short imported recording."""
    import pandas as pd

    from analysis import Model, Parameters, simulate
    from app.import_record import import_record
    from daq.channels import load_channel_map

    folder = tmp_path_factory.mktemp("rec")
    run = simulate(Model.FREE, Parameters(b_f=0.5), duration=5.0)
    csv = folder / "bench.csv"
    pd.DataFrame({"time_s": run.t, "z1_m": run.z1}).to_csv(csv, index=False)
    import_record(csv, folder / "fast_rep1.h5", Model.FREE, Parameters(b_f=0.5),
                  load_channel_map())
    return folder / "fast_rep1.h5"


def run_folder(tmp_path, recording, summary: bytes | str):
    folder = tmp_path / "run"
    folder.mkdir()
    shutil.copy(recording, folder / recording.name)
    if isinstance(summary, str):
        summary = summary.encode()
    (folder / SUMMARY).write_bytes(summary)
    return folder


def indexed(catalogue):
    with Catalogue.open(catalogue) as opened:
        return opened.recordings(), opened.runs()


def test_a_good_summary_gives_the_run_and_its_verdict(tmp_path, recording):
    folder = run_folder(tmp_path, recording, json.dumps(GOOD))
    result = rebuild(tmp_path / "C.sqlite", [folder])
    (row,), (run,) = indexed(tmp_path / "C.sqlite")
    assert (result.indexed, result.runs, result.unindexed) == (1, 1, [])
    assert row.verdict == "pass" and run.all_passed and run.protocols == "fast"


@pytest.mark.parametrize("case", UNREAD)
def test_a_summary_that_does_not_read_is_named_and_its_recordings_indexed(tmp_path, recording,
                                                                          case):
    data, reason = UNREAD[case]
    folder = run_folder(tmp_path, recording, data)
    result = rebuild(tmp_path / "C.sqlite", [folder])
    (row,), runs = indexed(tmp_path / "C.sqlite")
    (bad,) = result.unindexed
    assert (result.indexed, result.runs, runs) == (1, 0, [])
    assert bad.path == folder / SUMMARY and reason in bad.verdict and "\n" not in bad.verdict
    assert row.verdict == "" and row.run_folder == str(folder)


@pytest.mark.parametrize("case", ODD_BUT_READ)
def test_odd_repetitions_and_times_at_the_calendar_ends_still_index_the_run(tmp_path,
                                                                           recording, case):
    folder = run_folder(tmp_path, recording, ODD_BUT_READ[case])
    result = rebuild(tmp_path / "C.sqlite", [folder])
    (row,), (run,) = indexed(tmp_path / "C.sqlite")
    assert (result.indexed, result.runs, result.unindexed, run.protocols) == (1, 1, [], "fast")
    expected = "pass" if case in ("started year 1", "finished year 9999") else ""
    assert row.verdict == expected
    assert run_verdicts(folder) == ({"fast_rep1.h5": "pass"} if expected else {})


def test_a_summary_that_is_a_folder_is_named(tmp_path, recording):
    folder = run_folder(tmp_path, recording, b"")
    (folder / SUMMARY).unlink()
    (folder / SUMMARY).mkdir()
    result = rebuild(tmp_path / "C.sqlite", [folder])
    assert result.indexed == 1 and result.runs == 0
    assert [(b.path, b.verdict) for b in result.unindexed] == [
        (folder / SUMMARY, "cannot be read (Is a directory)")]


def test_sync_and_the_run_hook_name_a_bad_summary(tmp_path, recording):
    folder = run_folder(tmp_path, recording, json.dumps(GOOD))
    catalogue = tmp_path / "C.sqlite"
    rebuild(catalogue, [folder])
    (folder / SUMMARY).write_bytes(b"[1]")
    (folder / recording.name).touch()  # changed: indexed anew, with its run
    result = sync(catalogue)
    assert result.indexed == 1 and [b.path for b in result.unindexed] == [folder / SUMMARY]
    said = []
    CatalogueWriter(catalogue, said.append).add_run(folder)
    assert len(said) == 1 and f"{folder / SUMMARY}: is not a JSON object" in said[0]


def test_history_rebuild_names_the_summary_and_goes_on(tmp_path, recording, capsys):
    from app.cli.main import main

    folder = run_folder(tmp_path, recording, b'{"a":' + b"[" * 100_000 + b"]" * 100_000 + b"}")
    code = main(["history", "--rebuild", str(folder), "--catalog", str(tmp_path / "C.sqlite")])
    out, err = capsys.readouterr()
    assert code == 1 and "Traceback" not in err
    assert err.splitlines() == [f"not indexed: {folder / SUMMARY}: is nested too deep to read"]
    assert "1 recordings indexed" in out and "0 runs" in out
