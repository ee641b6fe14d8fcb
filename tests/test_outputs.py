"""Never overwrite an output, check every output path before computing, claim folders atomically."""

import datetime as real_dt
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backend_bases import FigureCanvasBase

from analysis import settling_time
from app import outputs
from app.cli.main import main
from app.errors import UsageError
from app.outputs import CLAIM_MARKER, PLOT_FORMATS, claim_folder
from app.plots import DecayCurve, plot_decay
from tests.needs import environment_fact

ROOT = Path(__file__).parent.parent


def test_plot_formats_are_formats_matplotlib_writes():
    assert set(PLOT_FORMATS) <= set(FigureCanvasBase.get_supported_filetypes())


def bad_outputs(tmp_path):
    """(argument, words of the one-line refusal) for every kind of unusable output file."""
    existing = tmp_path / "old.png"
    existing.write_bytes(b"keep me")
    folder = tmp_path / "folder.png"
    folder.mkdir()
    return [
        (str(existing), "already exists"),
        (str(folder), "is a folder"),
        (str(tmp_path / "x.txt"), "unknown format '.txt'"),
        (str(tmp_path / "x.foo"), "unknown format '.foo'"),
        (str(tmp_path / "noext"), "no extension"),
        (str(tmp_path / "nodir" / "x.png"), "does not exist"),
        ("", "needs a name"),
    ]


@pytest.mark.parametrize("command", [
    ["simulate", "tmd", "--plot"],
    ["identify", "NOFILE.h5", "--plot"],
])
def test_every_bad_plot_path_is_refused_before_computing(capsys, tmp_path, command):
    for value, words in bad_outputs(tmp_path):
        with pytest.raises(SystemExit) as exc:
            raise SystemExit(main([*command, value]))
        out, err = capsys.readouterr()
        assert exc.value.code == 2, (value, err)
        assert words in err and len(err.strip().splitlines()) == 1 and out == ""
        # nothing was computed: identify never complained about its missing input
        assert "NOFILE" not in err
    assert (tmp_path / "old.png").read_bytes() == b"keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.png", "old.png"]


def test_analyze_csv_and_record_out_follow_the_same_rule(capsys, tmp_path):
    existing = tmp_path / "table.csv"
    existing.write_text("keep me")
    for argv, words in [
        (["analyze", "NOFILE.h5", "--csv", "/nodir/x.csv"], "does not exist"),
        (["analyze", "NOFILE.h5", "--csv", str(tmp_path)], "is a folder"),
        (["analyze", "NOFILE.h5", "--csv", str(existing)], "already exists"),
        (["analyze", "NOFILE.h5", "--csv", str(tmp_path / "t.png")], "unknown format '.png'"),
        (["record", "--simulated-hardware", "--out", str(existing)], "already exists"),
        (["record", "--simulated-hardware", "--out", str(tmp_path / "r.txt")], "'.txt'"),
        (["import", "NOFILE.csv", "--model", "tmd", "--out", str(tmp_path)], "is a folder"),
    ]:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert existing.read_text() == "keep me"


def test_a_plot_never_replaces_a_file_that_appeared_meanwhile(tmp_path):
    t = np.linspace(0, 10, 500)
    z = 0.03 * np.exp(-t) * np.cos(10 * t)
    target = tmp_path / "late.png"
    target.write_bytes(b"written by someone else")
    with pytest.raises(FileExistsError):
        plot_decay(target, [DecayCurve(t, z, "z1")], settling_time(t, z), "x")
    assert target.read_bytes() == b"written by someone else"


def test_a_folder_is_claimed_by_one_process_only(tmp_path):
    first = claim_folder(tmp_path / "out", "--out")
    assert first.created and (tmp_path / "out" / CLAIM_MARKER).exists()
    with pytest.raises(UsageError, match="not empty"):
        claim_folder(tmp_path / "out", "--out")
    first.release()
    assert not (tmp_path / "out").exists()  # created, left empty: removed
    empty = tmp_path / "empty"
    empty.mkdir()
    claim = claim_folder(empty, "--out")
    (empty / "result.txt").write_text("x")
    claim.release()
    assert sorted(p.name for p in empty.iterdir()) == ["result.txt"]


def test_the_claim_itself_is_exclusive(tmp_path, monkeypatch):
    """Two processes that both saw the folder empty: the exclusive marker decides."""
    folder = tmp_path / "race"
    folder.mkdir()
    monkeypatch.setattr(outputs, "check_new_folder", lambda path, flag: path)
    claim_folder(folder, "--out")
    with pytest.raises(UsageError, match="another run is writing into it"):
        claim_folder(folder, "--out")


def test_default_folders_started_in_the_same_second_differ(tmp_path, monkeypatch):
    class Frozen(real_dt.datetime):
        @classmethod
        def now(cls, tz=None):
            return real_dt.datetime(2026, 1, 2, 3, 4, 5)

    monkeypatch.setattr(outputs.dt, "datetime", Frozen)
    claims = [outputs.claim_default_folder(tmp_path, "run") for _ in range(3)]
    assert [c.path.name for c in claims] == ["run-20260102-030405", "run-20260102-030405-2",
                                            "run-20260102-030405-3"]


ONE_REPETITION = """\
[protocol]
name = "quick"
model = "free"
repetitions = 1
[release]
displacement_m = 0.03
max_duration_s = 60
settle_margin_s = 10
[sensors]
required = ["z1"]
[acceptance]
max_settling_time_s = 1000
"""


def test_two_runs_into_the_same_folder_one_refused(tmp_path):
    protocol = tmp_path / "quick.toml"
    protocol.write_text(ONE_REPETITION)
    out = tmp_path / "same"
    cli = [sys.executable, "-m", "app.cli", "run", str(protocol), "--simulated-hardware",
           "--out", str(out)]
    procs = [subprocess.Popen(cli, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    results = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
    for p in procs:
        p.stdout.close()
        p.stderr.close()
    codes = sorted(code for code, _ in results)
    assert codes[1] == 2 and codes[0] in (0, 1), results
    refusal = next(err for code, err in results if code == 2)
    assert "--out" in refusal and len(refusal.strip().splitlines()) == 1
    assert not (out / CLAIM_MARKER).exists() and (out / "report.md").exists()


def test_run_into_a_folder_that_cannot_be_created(capsys):
    assert main(["run", str(ROOT / "protocols/free.toml"), "--simulated-hardware",
                 "--out", "/proc/cdpr-bench-test/out"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and len(err.strip().splitlines()) == 1


NOBODY = 65534


def run_as_nobody(argv: list[str], home: Path) -> subprocess.CompletedProcess:
    """``cdpr-bench argv`` as the user 'nobody' with its own ``home`` (root writes into any
    folder)."""
    if shutil.which("setpriv") is None:
        environment_fact("root without setpriv: cannot become a user that permissions bind")
    home.mkdir()
    os.chown(home, NOBODY, NOBODY)
    cmd = ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups",
           sys.executable, "-m", "app.cli", *argv]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False,
                          timeout=120, env={**os.environ, "HOME": str(home)})
    if "Permission denied" in done.stderr and "Traceback" in done.stderr:
        environment_fact("this checkout is not readable by 'nobody'")
    return done


def test_run_into_a_read_only_folder(capsys, tmp_path):
    """Real permissions: the folder is not writable by whoever runs (as root: 'nobody')."""
    protocol = str(ROOT / "protocols/free.toml")
    if os.geteuid() != 0:
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o500)
        for out in (folder, folder / "new"):
            assert main(["run", protocol, "--simulated-hardware", "--out", str(out)]) == 2
            assert "not writable" in capsys.readouterr().err
        return
    # root's tmp_path is private to root: a world-readable folder that only root may write
    top = Path(tempfile.mkdtemp(prefix="cdpr-bench-ro-"))
    try:
        top.chmod(0o755)
        folder = top / "ro"
        folder.mkdir(mode=0o755)
        for k, out in enumerate((folder, folder / "new")):
            done = run_as_nobody(["run", protocol, "--simulated-hardware", "--out", str(out)],
                                 top / f"home{k}")
            assert done.returncode == 2, done.stderr
            assert "not writable" in done.stderr and len(done.stderr.strip().splitlines()) == 1
            assert not any(folder.iterdir())
    finally:
        shutil.rmtree(top)


@pytest.mark.parametrize("inside", [False, True], ids=["existing folder", "new folder inside"])
def test_a_folder_the_system_refuses_to_write_is_refused_before_running(capsys, tmp_path,
                                                                        monkeypatch, inside):
    """The refusal path whoever runs the tests (root included): os.access says no."""
    folder = tmp_path / "locked"
    folder.mkdir()
    real_access = os.access

    def access(path, mode, **kw):
        if Path(path) == folder and mode & os.W_OK:
            return False
        return real_access(path, mode, **kw)

    monkeypatch.setattr(os, "access", access)
    out = folder / "new" if inside else folder
    assert main(["run", str(ROOT / "protocols/free.toml"), "--simulated-hardware",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"folder {folder} is not writable" in err and len(err.strip().splitlines()) == 1
    assert not any(folder.iterdir())


def test_a_file_claim_is_exclusive_and_never_replaces_another_file(tmp_path, monkeypatch):
    """Two processes that both saw the path free: the exclusive placeholder decides; a file put
    in the claim's place meanwhile is kept, not replaced."""
    path = tmp_path / "race.csv"
    monkeypatch.setattr(outputs, "check_new_file", lambda p, flag, formats: p)
    claim = outputs.claim_new_file(path, "--out", ("csv",))
    assert path.read_bytes() == b""
    with pytest.raises(UsageError, match=r"--out .*race\.csv.*already exists"):
        outputs.claim_new_file(path, "--out", ("csv",))
    path.unlink()
    path.write_text("someone else's")
    with pytest.raises(FileExistsError):
        claim.write(b"mine")
    claim.release()
    assert path.read_text() == "someone else's"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["race.csv"]


def test_a_claimed_file_is_written_whole_or_left_as_it_was(tmp_path, monkeypatch):
    path = tmp_path / "out.csv"
    claim = outputs.claim_new_file(path, "--out", ("csv",))
    assert claim.write(b"all of it") == path and path.read_bytes() == b"all of it"
    claim.release()  # written: kept
    assert path.read_bytes() == b"all of it"
    again = outputs.claim_existing_file(path, "--resume")

    def full(_fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space"):
        again.write(b"more")
    assert path.read_bytes() == b"all of it"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]
