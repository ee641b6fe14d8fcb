"""Exit codes and the error type of user mistakes, shared by every command."""

from __future__ import annotations

import signal

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_ABORTED = 130  # stopped by Ctrl-C or a termination signal, everything saved
TERMINATION_SIGNALS = (signal.SIGTERM, *((signal.SIGHUP,) if hasattr(signal, "SIGHUP") else ()))
"""Signals that stop a command as Ctrl-C does: SIGTERM (``kill``, ``timeout``, systemd) and,
where it exists (POSIX), SIGHUP (the terminal closed over the command)."""


class UsageError(Exception):
    """A bad argument, parameter or input file; reported as one line with exit code 2."""

