"""The ``cdpr-bench`` command: one parser, one subcommand module per job.

A user mistake ends with one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from app import (
    __version__,
    analyze_command,
    calibrate_command,
    devices_command,
    gui_command,
    identify_command,
    import_command,
    record_command,
    run_command,
    simulate_command,
    validate_command,
)
from app.errors import EXIT_USAGE, UsageError


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (usage stays available with --help)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="cdpr-bench",
        description=(
            "Vibration test bench for planar cable-driven parallel robots with a tuned mass "
            "damper (TMD) or an electromagnetic TMD (ETMD)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"cdpr-bench {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True
    simulate_command.register(commands)
    record_command.register(commands)
    run_command.register(commands)
    validate_command.register(commands)
    analyze_command.register(commands)
    import_command.register(commands)
    identify_command.register(commands)
    devices_command.register(commands)
    gui_command.register(commands)
    calibrate_command.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args))
    except UsageError as err:
        print(f"cdpr-bench {args.command}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # output piped into a program that stopped reading (| head)
        sys.stderr.close()
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"cdpr-bench {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
