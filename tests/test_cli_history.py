"""The run catalogue from the outside: ``run`` and ``record`` index what they write,
``history`` finds it, ``--rebuild`` restores it from the files (issue 21's "done when")."""

import contextlib
import json
import os
import shlex
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

from app.catalogue import rebuild
from app.cli.main import main
from app.errors import TERMINATION_SIGNALS
from daq.reader import VerdictKind, validate_recording
from tests.helpers import small_tmpfs

ROOT = Path(__file__).parent.parent


def short_protocol(folder: Path, name: str) -> Path:
    """The repository's protocol with a strong viscous damping (b_f): it settles in about 4 s
    instead of 400, so that three repetitions take a few seconds."""
    text = (ROOT / "protocols" / f"{name}.toml").read_text()
    text = (text.replace("[parameters]", "[parameters]\nb_f = 0.5", 1)
            .replace("max_duration_s = 1200", "max_duration_s = 60")
            .replace("settle_margin_s = 30", "settle_margin_s = 10"))
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def history(capsys, *argv):
    code = main(["history", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """tmd into 'A runs é' (a space and a non-ASCII letter), free into B, one catalogue."""
    root = tmp_path_factory.mktemp("runs")
    catalogue = root / "C.sqlite"
    a, b = root / "A runs é", root / "B"
    for name, out in (("tmd", a), ("free", b)):
        code = main(["run", str(short_protocol(root, name)), "--simulated-hardware", "--speed",
                     "max", "--operator", "Ada", "--out", str(out), "--catalog",
                     str(catalogue)])
        assert code == 0
    return root, catalogue, a, b


def test_two_runs_are_found_by_protocol_parameter_and_path(two_runs, capsys):
    _, catalogue, a, b = two_runs
    code, out, _ = history(capsys, "--catalog", str(catalogue), "--json")
    rows = json.loads(out)
    assert code == 0 and len(rows) == 6
    assert sorted(Path(r["path"]).name for r in rows) == sorted(
        [f"tmd_rep{k}.h5" for k in (1, 2, 3)] + [f"free_rep{k}.h5" for k in (1, 2, 3)])
    assert {r["verdict"] for r in rows} == {"pass"} and {r["operator"] for r in rows} == {"Ada"}
    assert all(r["run_folder"] in (str(a), str(b)) for r in rows)
    _, out, _ = history(capsys, "--catalog", str(catalogue), "--json", "--protocol", "tmd")
    assert len(json.loads(out)) == 3
    _, out, _ = history(capsys, "--catalog", str(catalogue), "--json", "--where", "k_a=12")
    assert {r["protocol"] for r in json.loads(out)} == {"tmd"} and len(json.loads(out)) == 3
    _, out, _ = history(capsys, "--catalog", str(catalogue), "--json", "--where",
                        "k_a=12.0000001")  # within the float tolerance
    assert len(json.loads(out)) == 3
    _, out, _ = history(capsys, "--catalog", str(catalogue), "--json", "--where", "k_a=12.1")
    assert json.loads(out) == []
    _, out, _ = history(capsys, "--catalog", str(catalogue), "--paths", "--protocol", "tmd")
    paths = out.splitlines()
    assert len(paths) == 3 and all(Path(p).is_file() and Path(p).parent == a for p in paths)


def test_filters_by_model_operator_verdict_dates_and_limit(two_runs, capsys):
    _, catalogue, _, _ = two_runs
    c = ["--catalog", str(catalogue), "--json"]
    count = lambda *argv: len(json.loads(history(capsys, *c, *argv)[1]))  # noqa: E731
    assert count("--model", "free") == 3
    assert count("--operator", "Ada") == 6 and count("--operator", "Bob") == 0
    assert count("--verdict", "pass") == 6 and count("--verdict", "fail") == 0
    assert count("--verdict", "complete") == 6
    assert count("--since", "2000-01-01") == 6 and count("--until", "2000-01-01") == 0
    assert count("--since", "2999-01-01") == 0
    assert count("--limit", "2") == 2
    code, out, _ = history(capsys, "--catalog", str(catalogue), "--csv", "--protocol", "free")
    header, *lines = out.splitlines()
    assert code == 0 and len(lines) == 3 and "k_a" not in header and "f_pt" in header


def test_runs_lists_the_two_run_folders_filtered(two_runs, capsys):
    _, catalogue, a, b = two_runs
    code, out, _ = history(capsys, "--catalog", str(catalogue), "--runs", "--json")
    runs = json.loads(out)
    assert code == 0 and [r["folder"] for r in runs] == [str(b), str(a)]  # newest first
    assert [r["protocols"] for r in runs] == ["free", "tmd"]
    assert all(r["recordings"] == 3 and r["all_passed"] and r["status"] == "complete"
               and r["operator"] == "Ada" for r in runs)
    assert all(Path(r["report"]) == Path(r["folder"]) / "report.md" for r in runs)
    c = ["--catalog", str(catalogue), "--runs"]
    _, out, _ = history(capsys, *c, "--paths", "--protocol", "tmd")
    assert out.splitlines() == [str(a)]
    count = lambda *argv: len(json.loads(history(capsys, *c, "--json", *argv)[1]))  # noqa: E731
    assert count("--protocol", "tm") == 0 and count("--operator", "Bob") == 0
    assert count("--since", "2999-01-01") == 0 and count("--until", "2000-01-01") == 0
    assert count("--since", "2000-01-01", "--limit", "1") == 1
    code, out, _ = history(capsys, *c)
    assert code == 0 and out.splitlines()[-1] == "2 runs" and f"  {a}" in out
    code, _, err = history(capsys, *c, "--model", "tmd")
    assert code == 2 and err.count("\n") == 1 and "--model does not apply to --runs" in err


def test_bad_filters_are_one_line(two_runs, capsys):
    _, catalogue, _, _ = two_runs
    code, _, err = history(capsys, "--catalog", str(catalogue), "--where", "x_y=1")
    assert code == 2 and err.count("\n") == 1 and "NAME a parameter" in err
    code, _, err = history(capsys, "--catalog", str(catalogue), "--where", "k_a=abc")
    assert code == 2 and "'abc' is not a number" in err
    code, _, err = history(capsys, "--catalog", str(catalogue), "--limit", "0")
    assert code == 2 and "--limit 0" in err
    for flag, value in (("--since", "March"), ("--verdict", "passed"), ("--model", "TMD")):
        with pytest.raises(SystemExit) as exc:
            main(["history", "--catalog", str(catalogue), flag, value])
        assert exc.value.code == 2 and capsys.readouterr().err.count("\n") == 1


def test_rebuild_restores_the_catalogue_and_names_a_damaged_file(two_runs, capsys, tmp_path):
    _, _, a, b = two_runs
    copy_a, copy_b = tmp_path / "A copy é", tmp_path / "B"
    shutil.copytree(a, copy_a)
    shutil.copytree(b, copy_b)
    damaged = copy_a / "tmd_rep9.h5"
    damaged.write_bytes((copy_a / "tmd_rep1.h5").read_bytes()[:5000])
    catalogue = tmp_path / "new" / "C.sqlite"
    code, out, err = history(capsys, "--rebuild", str(copy_a), str(copy_b), "--catalog",
                             str(catalogue), "--workers", "2")
    assert code == 1  # a file was not indexed
    assert err.count("not indexed:") == 1 and f"{damaged}: truncated" in err
    assert "6 recordings indexed" in out and "2 runs" in out
    code, out, _ = history(capsys, "--catalog", str(catalogue), "--json")
    rows = json.loads(out)
    assert code == 0 and len(rows) == 6 and {r["verdict"] for r in rows} == {"pass"}
    assert {Path(r["path"]).parent for r in rows} == {copy_a, copy_b}


@pytest.mark.parametrize("signum", [signal.SIGINT, *TERMINATION_SIGNALS], ids=lambda s: s.name)
def test_a_rebuild_stopped_by_a_signal_keeps_a_consistent_catalogue_in_one_line(
        capsys, tmp_path, monkeypatch, signum):
    """Ctrl-C, SIGTERM or SIGHUP (a real signal, sent as the second chunk of files starts):
    the rows stored before it stay (the previous catalogue's and the first chunk's, whole),
    one line after the progress bar, exit 130."""
    old, new = tmp_path / "old", tmp_path / "new"
    for folder, n in ((old, 2), (new, 2 * rebuild.CHUNK_FILES + 3)):
        folder.mkdir()
        for k in range(n):
            shutil.copy(ROOT / "fixtures" / "recordings" / "small.h5", folder / f"r{k}.h5")
    catalogue = tmp_path / "C.sqlite"
    assert history(capsys, "--rebuild", str(old), "--catalog", str(catalogue))[0] == 0
    real, chunks = rebuild._index_chunk, []

    def signalled_at_the_second(paths):
        chunks.append(paths)
        if len(chunks) == 2:
            os.kill(os.getpid(), signum)
        return real(paths)

    monkeypatch.setattr(rebuild, "_index_chunk", signalled_at_the_second)
    code, out, err = history(capsys, "--rebuild", str(new), "--catalog", str(catalogue),
                             "--progress", "--workers", "1")  # in this process: patched
    assert (code, out) == (130, "") and len(chunks) == 2
    bar, line = err.rsplit("\n", 2)[:2]
    assert bar.startswith("\r[") and f"] {rebuild.CHUNK_FILES}/35 files" in bar
    assert line == (f"cdpr-bench history: interrupted: {catalogue} keeps every row stored "
                    f"before the stop (each chunk of {rebuild.CHUNK_FILES} files is stored "
                    "whole, never half); --rebuild again indexes the rest")
    monkeypatch.undo()
    _, out, _ = history(capsys, "--catalog", str(catalogue), "--paths")
    assert sorted(Path(p) for p in out.splitlines()) == sorted(
        [old / "r0.h5", old / "r1.h5", *(new / p.name for p in chunks[0])])


def test_sync_drops_gone_and_changed_files_and_adds_new_ones(two_runs, capsys, tmp_path):
    _, _, a, _ = two_runs
    copy = tmp_path / "A"
    shutil.copytree(a, copy)
    catalogue = tmp_path / "C.sqlite"
    assert history(capsys, "--rebuild", str(copy), "--catalog", str(catalogue))[0] == 0
    (copy / "tmd_rep1.h5").unlink()
    shutil.copy(copy / "tmd_rep2.h5", copy / "tmd_rep7.h5")  # new, found by sync
    os.utime(copy / "tmd_rep3.h5", (1.0, 1.0))  # changed: indexed anew
    code, out, _ = history(capsys, "--sync", "--catalog", str(catalogue))
    assert code == 0 and "2 dropped" in out and "2 recordings indexed" in out
    _, out, _ = history(capsys, "--catalog", str(catalogue), "--paths")
    assert sorted(Path(p).name for p in out.splitlines()) == [
        "tmd_rep2.h5", "tmd_rep3.h5", "tmd_rep7.h5"]


@pytest.mark.parametrize("damage", ["random", "truncated", "future"])
def test_a_damaged_catalogue_is_one_line_naming_rebuild(two_runs, capsys, tmp_path, damage):
    import sqlite3

    _, good, _, _ = two_runs
    catalogue = tmp_path / "C é.sqlite"
    if damage == "random":
        catalogue.write_bytes(os.urandom(40_000))
    else:
        source = sqlite3.connect(good)
        source.execute(f"VACUUM INTO '{catalogue}'")
        source.close()
        if damage == "truncated":
            data = catalogue.read_bytes()
            catalogue.write_bytes(data[: len(data) // 2])
        else:
            db = sqlite3.connect(catalogue)
            db.execute("PRAGMA user_version = 99")
            db.close()
    code, out, err = history(capsys, "--catalog", str(catalogue))
    assert code == 1 and out == "" and err.count("\n") == 1 and "Traceback" not in err
    assert str(catalogue) in err and "history --rebuild" in err
    assert ("newer" in err) == (damage == "future")
    folder = tmp_path / "recordings"
    folder.mkdir()
    shutil.copy(ROOT / "fixtures" / "recordings" / "tmd.h5", folder / "tmd.h5")
    code, out, err = history(capsys, "--rebuild", str(folder), "--catalog", str(catalogue))
    if damage == "future":  # not damaged: a newer program's, left alone
        assert code == 1 and "newer" in err and err.count("\n") == 1
        return
    assert code == 0 and "1 recordings indexed" in out
    (aside,) = tmp_path.glob("C é.sqlite.damaged-*")  # kept, never deleted
    assert aside.stat().st_size > 0 and "moved to" in err
    assert len(json.loads(history(capsys, "--catalog", str(catalogue), "--json")[1])) == 1


def test_record_indexes_its_recording_and_a_catalogue_failure_is_said_once(capsys, tmp_path):
    catalogue = tmp_path / "C.sqlite"
    out = tmp_path / "r é 1.h5"
    argv = ["record", "--simulated-hardware", "--model", "free", "--set", "b_f=0.5",
            "--duration", "20", "--stop-when-settled", "10", "--speed", "max", "--hold", "0.5"]
    assert main([*argv, "--out", str(out), "--catalog", str(catalogue)]) == 0
    capsys.readouterr()
    code, printed, _ = history(capsys, "--catalog", str(catalogue), "--json")
    (row,) = json.loads(printed)
    assert row["path"] == str(out) and row["model"] == "free" and row["verdict"] == ""
    assert row["settling_time_s"] is not None and row["parameters"]["b_f"] == 0.5
    broken = tmp_path / "broken.sqlite"
    broken.write_bytes(b"not a database" * 100)
    code = main([*argv, "--out", str(tmp_path / "r2.h5"), "--catalog", str(broken)])
    err = capsys.readouterr().err
    assert code == 0 and (tmp_path / "r2.h5").is_file()
    assert err.count("not added to the catalogue") == 1
    assert f"history --rebuild {shlex.quote(str(tmp_path))} --catalog" in err
    advice = shlex.split(err.split("index them later with: cdpr-bench ")[1].splitlines()[0])
    assert main(advice) == 0  # the advice, followed, indexes the recording
    capsys.readouterr()
    code, printed, _ = history(capsys, "--catalog", str(broken), "--paths")
    assert str(tmp_path / "r2.h5") in printed.splitlines()


@pytest.mark.parametrize("disk", ["full", "read-only"])
def test_a_catalogue_on_a_full_or_read_only_disk_loses_no_recording(capsys, tmp_path, disk):
    """Real disks: a 64 KiB tmpfs filled to the last byte, or a tmpfs mounted read-only (which
    binds root too). The recording is written elsewhere; the catalogue's failure is one line."""
    with small_tmpfs(tmp_path / "disk", "64k") as mount:
        if disk == "full":
            with contextlib.suppress(OSError), (mount / "filler").open("wb") as filler:
                while True:
                    filler.write(b"\0" * 4096)
                    filler.flush()
        else:
            subprocess.run(["mount", "-o", "remount,ro", str(mount)], check=True)
        out = tmp_path / "r.h5"
        code = main(["record", "--simulated-hardware", "--model", "free", "--set", "b_f=0.5",
                     "--duration", "20", "--stop-when-settled", "10", "--speed", "max",
                     "--hold", "0.5", "--out", str(out), "--catalog", str(mount / "C.sqlite")])
        err = capsys.readouterr().err
    assert code == 0 and validate_recording(out).kind is VerdictKind.COMPLETE
    assert err.count("not added to the catalogue") == 1
    assert f"history --rebuild {shlex.quote(str(tmp_path))} --catalog" in err
    assert "Traceback" not in err


def test_paths_prints_only_files_on_disk_and_null_separates(two_runs, capsys, tmp_path):
    _, _, a, _ = two_runs
    copy = tmp_path / "copy"
    shutil.copytree(a, copy)
    catalogue = tmp_path / "C.sqlite"
    assert main(["history", "--rebuild", str(copy), "--catalog", str(catalogue)]) == 0
    (copy / "tmd_rep2.h5").unlink()
    capsys.readouterr()
    code, out, err = history(capsys, "--catalog", str(catalogue), "--paths")
    assert code == 0 and sorted(out.splitlines()) == [str(copy / "tmd_rep1.h5"),
                                                      str(copy / "tmd_rep3.h5")]
    assert "1 recording of the catalogue no longer on disk" in err and "--sync" in err
    code, out, _ = history(capsys, "--catalog", str(catalogue), "--paths", "--null")
    assert code == 0 and out.endswith("\0") and "\n" not in out
    assert sorted(out.split("\0")[:-1]) == [str(copy / "tmd_rep1.h5"), str(copy / "tmd_rep3.h5")]
    code, _, err = history(capsys, "--catalog", str(catalogue), "--null")
    assert code == 2 and "--null goes with --paths" in err
