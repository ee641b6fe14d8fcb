"""What every command does when its own output or its process is cut short: a SIGTERM before a
command's own handling is in place is Ctrl-C's line and 130, an output that cannot be written
(> /dev/full) one line and 1, a reader that stopped reading (| head) exit 1 with nothing said."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.cli.main import main
from app.errors import TERMINATION_SIGNALS

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "app.cli"]


@pytest.mark.parametrize("signum", TERMINATION_SIGNALS, ids=lambda s: s.name)
def test_a_sigterm_before_the_commands_own_handling_is_ctrl_c(monkeypatch, capsys, signum):
    """Seen: SIGTERM while sweep, analyze or identify still imported their modules killed them
    with 143 and no line; after identify's fit, its values were lost the same way. SIGHUP (the
    terminal closed over the command) is the same stop (it killed them with 129)."""
    def importing(_args):
        os.kill(os.getpid(), signum)
        time.sleep(5)  # the handler interrupts this
        return 0

    monkeypatch.setattr("app.cli.commands.validate.run", importing)
    assert main(["validate", "x.h5"]) == 130
    assert capsys.readouterr().err == "cdpr-bench validate: interrupted\n"
    assert signal.getsignal(signum) is signal.SIG_DFL  # restored after the command


def test_an_output_that_cannot_be_written_is_one_line_and_exit_1():
    with open("/dev/full", "w") as full:
        done = subprocess.run([*CLI, "simulate", "tmd", "--set", "b_f=0.5"], stdout=full,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT, timeout=120, check=False)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert done.stderr == ("cdpr-bench simulate: cannot write the output: No space left on "
                           "device (files written are kept)\n")


def test_a_reader_that_stopped_reading_ends_the_command_quietly_with_1(monkeypatch, capsys):
    def reader_gone(_args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("app.cli.commands.validate.run", reader_gone)
    assert main(["validate", "x.h5"]) == 1 and capsys.readouterr().err == ""
