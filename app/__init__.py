"""What people run: the command line, the protocol runner, reports and the GUI."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("cdpr-bench")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
