"""The run log: a rotating text file beside the recordings, every line with the run's id.

Standard ``logging``: the program's loggers (``daq.*``, ``app.*``) write into
``<folder>/cdpr-bench.log`` through a ``RotatingFileHandler`` (``MAX_BYTES`` per file,
``BACKUPS`` older files kept as ``cdpr-bench.log.1`` ...), so that an internal error keeps its
traceback. Error messages on the terminal name the log's path.

    with RunLog(folder, run_id) as log:
        ...  # logging.getLogger("daq.acquisition").error(...) lands in log.path
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import uuid
from logging.handlers import RotatingFileHandler
from pathlib import Path

LOG_NAME = "cdpr-bench.log"
MAX_BYTES = 5_000_000
BACKUPS = 5
LOGGERS = ("daq", "app")
FORMAT = "%(asctime)s %(levelname)s run=%(run_id)s %(name)s: %(message)s"


def new_run_id() -> str:
    """A run id: UTC time and 6 random hex digits (``20261214T101500Z-3fa2c1``)."""
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return f"{stamp}-{uuid.uuid4().hex[:6]}"


class _RunId(logging.Filter):
    def __init__(self, run_id: str):
        super().__init__()
        self.run_id = run_id

    def filter(self, record: logging.LogRecord) -> bool:
        record.run_id = self.run_id
        return True


class RunLog:
    """The log of one run (a context manager); ``path`` is where it writes."""

    def __init__(self, folder: Path, run_id: str | None = None):
        self.folder = Path(folder)
        self.run_id = run_id or new_run_id()
        self.path = self.folder / LOG_NAME
        self._handler: logging.Handler | None = None
        self._levels: dict[str, int] = {}

    def open(self) -> RunLog:
        """Start logging into ``path`` (an unwritable folder: OSError)."""
        handler = RotatingFileHandler(self.path, maxBytes=MAX_BYTES, backupCount=BACKUPS,
                                      encoding="utf-8")
        handler.setFormatter(logging.Formatter(FORMAT))
        handler.addFilter(_RunId(self.run_id))
        for name in LOGGERS:
            logger = logging.getLogger(name)
            self._levels[name] = logger.level
            logger.setLevel(logging.INFO)
            logger.addHandler(handler)
        self._handler = handler
        logging.getLogger("app").info("run %s started (pid %d)", self.run_id, os.getpid())
        return self

    def close(self) -> None:
        handler, self._handler = self._handler, None
        if handler is None:
            return
        logging.getLogger("app").info("run %s ended", self.run_id)
        for name in LOGGERS:
            logger = logging.getLogger(name)
            logger.removeHandler(handler)
            logger.setLevel(self._levels.get(name, logging.NOTSET))
        handler.close()

    def __enter__(self) -> RunLog:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<RunLog {self.path} run={self.run_id}>"
