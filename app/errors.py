"""Exit codes and the error type of user mistakes, shared by every command."""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_ABORTED = 130  # stopped by Ctrl-C or SIGTERM, everything saved


class UsageError(Exception):
    """A bad argument, parameter or input file; reported as one line with exit code 2."""

