"""Start-up: only the chosen command's modules are imported; interruptions and odd homes are
one line. (Timings are in benchmarks/bench_startup.py, not here.)"""

import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import app.cli.main as cli
from tests.needs import environment_fact, need

ROOT = Path(__file__).parent.parent
HEAVY = ("pandas", "matplotlib", "scipy", "numba", "nidaqmx", "h5py")


def imported_after(argv):
    """The heavy modules a fresh process has imported after ``main(argv)``."""
    code = (f"import sys, json\nfrom app.cli.main import main\ntry:\n    main({argv!r})\n"
            "except SystemExit:\n    pass\n"
            f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)), "
            "file=sys.stderr)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, check=False, timeout=120)
    return json.loads(done.stderr.strip().splitlines()[-1])


def test_help_and_version_import_nothing_heavy():
    assert imported_after(["--help"]) == []
    assert imported_after(["--version"]) == []


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_the_help_of_a_command_imports_nothing_heavy(command):
    assert imported_after([command, "--help"]) == []


def test_simulate_imports_only_what_it_needs():
    loaded = imported_after(["simulate", "tmd", "--duration", "1", "--json"])
    assert not {"pandas", "matplotlib", "nidaqmx", "h5py"} & set(loaded)


def test_every_command_is_in_the_table_and_has_its_help(capsys):
    for name, summary in cli.COMMANDS.items():
        assert callable(importlib.import_module(cli.command_module(name)).register) and summary
        with pytest.raises(SystemExit) as exc:
            cli.main([name, "--help"])
        assert exc.value.code == 0
        assert f"usage: cdpr-bench {name}" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    top = capsys.readouterr().out
    assert all(summary in " ".join(top.split()) for summary in cli.COMMANDS.values())


def test_ctrl_c_while_a_command_is_still_loading(capsys, monkeypatch):
    def interrupted(name):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.importlib, "import_module", interrupted)
    assert cli.main(["simulate", "tmd"]) == 130
    err = capsys.readouterr().err
    assert err == "cdpr-bench simulate: interrupted\n"


def test_a_home_that_is_not_writable():
    """As 'nobody' with HOME unwritable, the numba cache beside the code is unwritable too."""
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        environment_fact("not root, or no setpriv: cannot become a user without a home")
    env = {**os.environ, "HOME": "/nonexistent"}
    env.pop("NUMBA_CACHE_DIR", None)
    cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", sys.executable]
    kernels = "import numba, analysis.integrator; print(numba.config.CACHE_DIR)"
    for argv in (["-m", "app.cli", "--version"], ["-c", kernels]):
        done = subprocess.run([*cmd, *argv], capture_output=True, text=True, cwd=ROOT,
                              env=env, check=False, timeout=300)
        if "Permission denied" in done.stderr and "Traceback" not in done.stderr:
            environment_fact("this checkout is not readable by 'nobody'")
        assert done.returncode == 0, done.stderr
    # numba compiles (and caches) into a private temporary folder, not beside the code
    cache = Path(done.stdout.strip())
    assert cache.is_dir() and ROOT not in cache.parents and cache.stat().st_uid == 65534


def test_run_without_the_ni_driver_says_so_once_and_runs_nothing(tmp_path):
    need("nidaqmx")
    out = tmp_path / "o"
    done = subprocess.run([sys.executable, "-m", "app.cli", "run", "protocols/tmd.toml",
                           "--backend", "ni", "--out", str(out)], capture_output=True,
                          text=True, cwd=ROOT, check=False, timeout=120)
    if done.returncode == 0:
        environment_fact("an NI-DAQmx driver is installed here")
    assert done.returncode == 1
    assert done.stderr.count("\n") == 1 and "cannot be opened" in done.stderr
    assert "nothing was run" in done.stderr and done.stdout == ""
    assert not out.exists()
