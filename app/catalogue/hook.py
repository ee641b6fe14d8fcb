"""Where the catalogue is, and how a command adds what it has just written without ever failing:
the recording is closed before it is indexed, so a catalogue that cannot be written (read-only,
a full disk, damaged) loses nothing. The failure is said once, with the ``history --rebuild
FOLDER`` that indexes the folder later (``--sync`` only rescans folders the catalogue knows)."""

from __future__ import annotations

import os
import shlex
from collections.abc import Callable
from pathlib import Path

ENVIRONMENT = "CDPR_BENCH_CATALOG"
FILE_NAME = "catalogue.sqlite"


def catalogue_path(option: Path | None = None) -> Path:
    """``--catalog FILE``, else ``$CDPR_BENCH_CATALOG``, else the user's data folder
    (``$XDG_DATA_HOME/cdpr-bench/catalogue.sqlite``, by default under ``~/.local/share``)."""
    if option is not None:
        return Path(option)
    if os.environ.get(ENVIRONMENT):
        return Path(os.environ[ENVIRONMENT])
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data) / "cdpr-bench" / FILE_NAME


class CatalogueWriter:
    """Adds recordings and runs to the catalogue at ``path``; a failure goes to ``warn`` once
    (the first), the command goes on. Safe from any thread (one connection per addition)."""

    def __init__(self, path: Path, warn: Callable[[str], None]):
        self.path = Path(path)
        self._warn = warn
        self.failed = False

    def add_recording(self, recording: Path | str, verdict: str | None = None) -> None:
        """Index one closed recording (``verdict``: the run's, None: outside a run)."""
        from app.catalogue.index import Unindexed, recording_row
        from app.catalogue.store import Catalogue

        def add() -> None:
            row = recording_row(Path(recording), verdict)
            if isinstance(row, Unindexed):
                raise ValueError(f"{row.path}: {row.verdict}")
            with Catalogue.open(self.path) as catalogue:
                catalogue.put_recordings([row])

        self._guarded(add, Path(recording).absolute().parent)

    def add_run(self, folder: Path) -> None:
        """Index a run folder whose summary.json and report.md are written."""
        from app.catalogue.index import SUMMARY, SummaryError, run_row
        from app.catalogue.store import Catalogue

        def add() -> None:
            try:
                row = run_row(folder)
            except SummaryError as err:
                raise ValueError(f"{Path(folder) / SUMMARY}: {err}") from None
            with Catalogue.open(self.path) as catalogue:
                catalogue.put_run(row)

        self._guarded(add, Path(folder).absolute())

    def _guarded(self, add: Callable[[], None], folder: Path) -> None:
        try:
            add()
        except Exception as err:  # nothing the index does may fail the recording's command
            if not self.failed:
                self._warn(f"not added to the catalogue: {str(err).splitlines()[0]}; the "
                           "recordings are safe, index them later with: cdpr-bench history "
                           f"--rebuild {shlex.quote(str(folder))} "
                           f"--catalog {shlex.quote(str(self.path))}")
            self.failed = True
