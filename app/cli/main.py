"""The ``cdpr-bench`` command: one parser, one subcommand module per job, imported lazily.

``COMMANDS`` below is the whole list: the top-level ``--help`` is built from it without importing
any command module, and only the chosen subcommand's module is imported (so ``cdpr-bench --help``
and ``--version`` start in a fraction of a second). To add a command, add one line
``"name": "one-line help",`` and a module ``app/cli/commands/name.py`` with a
``register(commands)`` that adds the subparser and ``set_defaults(run=...)``; heavy imports
(pandas, matplotlib, scipy, numba, nidaqmx, Qt, dask) go inside its run function.

A user mistake ends with one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from typing import TextIO, TypeVar

from app import __version__
from app.errors import EXIT_ABORTED, EXIT_FAILED, EXIT_USAGE, UsageError

T = TypeVar("T")

COMMANDS: dict[str, str] = {
    "simulate": "simulate one release of a model and report its settling time",
    "record": "record one release test into an HDF5 file",
    "run": "run release tests per protocol and write a report",
    "validate": "check recordings: complete, interrupted, aborted, failed or not a recording",
    "analyze": "re-analyse recordings: settling, envelope, backbone, comparison with the model",
    "import": "turn a CSV or TDMS decay record into a cdpr-bench recording",
    "identify": "fit k_c, b_c, mu, b_a, C_em jointly to recorded decays",
    "devices": "list NI devices and check them against the bench's channel map",
    "calibrate": "tare the load cells, calibrate a laser, check the bridges with the shunt",
    "gui": "the operator's window: protocols, live bench, release tests, results, review",
    "sweep": "settling time over a 1-D or 2-D grid of parameters (heat map, HDF5/CSV)",
    "tune": "minimise the settling time over damper parameters; compare classical tunings",
    "history": "find recordings by protocol, parameters, operator, date and verdict",
}
"""Every subcommand and its one-line help; its module is ``command_module(name)``."""


def command_module(name: str) -> str:
    """The module of subcommand ``name``: ``app.cli.commands.NAME`` (``import_`` for import)."""
    return f"app.cli.commands.{name}_" if name == "import" else f"app.cli.commands.{name}"


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (usage stays available with --help)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def _chosen(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is not an option), if any."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The parser, with the full subparser of the command named in ``argv`` only."""
    parser = _Parser(
        prog="cdpr-bench",
        description=(
            "Vibration test bench for planar cable-driven parallel robots with a tuned mass "
            "damper (TMD) or an electromagnetic TMD (ETMD)."
        ),
        epilog="cdpr-bench COMMAND --help describes each command.",
    )
    parser.add_argument("--version", action="version", version=f"cdpr-bench {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True
    chosen = _chosen(argv)
    for name, summary in COMMANDS.items():
        if name == chosen:
            importlib.import_module(command_module(name)).register(commands)
        else:
            commands.add_parser(name, help=summary, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _chosen(argv) or "cdpr-bench"
    from app.cli.terminal import termination_as_interrupt

    # SIGTERM and SIGHUP as Ctrl-C from the start (a command's own handling takes over inside
    # it); the window has its own close, and Qt's event loop is no place for KeyboardInterrupt
    terminate = contextlib.nullcontext() if command == "gui" else termination_as_interrupt()
    stdout = sys.stdout
    sys.stdout = _GuardedOutput(stdout)  # type: ignore[assignment]
    try:
        with terminate:
            args = build_parser(argv).parse_args(argv)
            from app.cli.terminal import show_warnings_of
            from daq import bench_lease

            bench_lease.set_owner(args.command)
            show_warnings_of(bench_lease.log.name)  # a stale lease cleared
            with bench_lease.keeping():  # a lease the command takes lasts its whole run
                code = int(args.run(args))
            sys.stdout.flush()  # a full or closed output is said here, not at exit
            return code
    except UsageError as err:
        print(f"cdpr-bench {command}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # output piped into a program that stopped reading (| head)
        _quiet_stdout()
        return EXIT_FAILED
    except KeyboardInterrupt:  # also while a command's modules are still being imported
        print(f"cdpr-bench {command}: interrupted", file=sys.stderr)
        return EXIT_ABORTED
    except OutputError as err:
        _quiet_stdout()
        print(f"cdpr-bench {command}: cannot write the output: {err} (files written are "
              "kept)", file=sys.stderr)
        return EXIT_FAILED
    finally:
        sys.stdout = stdout


class OutputError(Exception):
    """Standard output could not be written (> /dev/full, a full disk)."""


class _GuardedOutput:
    """Standard output whose write failures are an OutputError (a pipe whose reader stopped
    stays a BrokenPipeError), so that no command's ``except OSError`` takes them for its own."""

    def __init__(self, stream: TextIO):
        self._stream = stream

    def write(self, text: str) -> int:
        return self._guarded(lambda: self._stream.write(text))

    def flush(self) -> None:
        self._guarded(self._stream.flush)

    def _guarded(self, act: Callable[[], T]) -> T:
        try:
            return act()
        except BrokenPipeError:
            raise
        except OSError as err:
            raise OutputError(err.strerror or str(err)) from err

    def __getattr__(self, name: str) -> object:
        return getattr(self._stream, name)


def _quiet_stdout() -> None:
    """Standard output pointed at /dev/null, so that the interpreter's own flush at exit
    finds nothing to fail on."""
    try:
        fd = sys.stdout.fileno()
    except (OSError, ValueError):  # not a file (captured in a test): nothing to flush at exit
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)

