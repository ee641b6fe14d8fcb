"""Rebuild the catalogue from folders of recordings, or bring it in step with the files
(``sync``); the files are read on an executor (``app.executors``), in chunks."""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from app.catalogue.index import SUMMARY, SummaryError, Unindexed, recording_row, run_row
from app.catalogue.rows import RecordingRow
from app.catalogue.store import Catalogue, CatalogueError, DamagedCatalogueError
from app.executors import ExecutorChoice, open_executor
from app.recording_files import RECORDING_SUFFIXES, collect_recordings

CHUNK_FILES = 16
"""Recordings per task (a short recording takes tens of milliseconds to validate and read)."""

Progress = Callable[[int, int, float], None]
"""(files done, files in all, seconds since the start)."""


@dataclass
class ScanResult:
    """What a rebuild or sync did."""

    indexed: int = 0
    unindexed: list[Unindexed] = field(default_factory=list)
    """The files that are not recordings the catalogue can hold, with validate's verdict."""
    dropped: int = 0
    """sync: rows whose file is gone or changed (a changed one is indexed anew)."""
    runs: int = 0
    damaged_moved_to: Path | None = None
    """rebuild: where a damaged catalogue was moved before a fresh one was made."""
    seconds: float = 0.0


def _index_chunk(paths: Sequence[Path]) -> list[RecordingRow | Unindexed]:
    return [recording_row(p) for p in paths]


def _index(catalogue: Catalogue, files: list[Path], where: ExecutorChoice,
           progress: Progress | None, result: ScanResult) -> None:
    """Index ``files`` into ``catalogue``, the rows stored chunk by chunk as they come."""
    start = time.monotonic()
    chunks = [files[i:i + CHUNK_FILES] for i in range(0, len(files), CHUNK_FILES)]
    done = 0
    with open_executor(replace(where, workers=min(where.workers, max(1, len(chunks))))
                       ) as workers:
        for rows in workers.map(_index_chunk, chunks):
            good = [r for r in rows if isinstance(r, RecordingRow)]
            catalogue.put_recordings(good)
            result.indexed += len(good)
            result.unindexed += [r for r in rows if isinstance(r, Unindexed)]
            done += len(rows)
            if progress is not None:
                progress(done, len(files), time.monotonic() - start)
    for folder in sorted({f.parent.absolute() for f in files}):
        if (folder / SUMMARY).exists():
            try:
                catalogue.put_run(run_row(folder))
            except SummaryError as err:  # its recordings are indexed, without a run verdict
                result.unindexed.append(Unindexed(folder / SUMMARY, str(err)))
                continue
            result.runs += 1
    result.seconds = time.monotonic() - start


def _open_or_replace(path: Path) -> tuple[Catalogue, Path | None]:
    """The catalogue at ``path``; a damaged one is moved aside (never deleted) and a fresh one
    made. Returns it and where the damaged one went."""
    try:
        return Catalogue.open(path), None
    except DamagedCatalogueError:
        stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
        aside = path.with_name(f"{path.name}.damaged-{stamp}")
        try:
            path.rename(aside)
            for tail in ("-wal", "-shm"):
                companion = path.with_name(path.name + tail)
                if companion.exists():
                    companion.rename(aside.with_name(aside.name + tail))
        except OSError as err:
            raise CatalogueError(f"{path}: the catalogue is damaged and cannot be moved aside "
                                 f"({err.strerror or err}); move or delete it, then rebuild"
                                 ) from None
        return Catalogue.open(path), aside


def rebuild(path: Path, folders: Iterable[Path], where: ExecutorChoice | None = None,
            progress: Progress | None = None) -> ScanResult:
    """Index every recording in ``folders`` (searched recursively) and their run folders into
    the catalogue at ``path`` (created; a damaged one moved aside). UsageError for a folder
    that does not exist; CatalogueError when the catalogue cannot be used."""
    files = collect_recordings(list(folders))
    catalogue, aside = _open_or_replace(Path(path))
    result = ScanResult(damaged_moved_to=aside)
    with catalogue:
        _index(catalogue, files, where or ExecutorChoice(), progress, result)
    return result


def sync(path: Path, where: ExecutorChoice | None = None,
         progress: Progress | None = None) -> ScanResult:
    """Drop the rows whose file is gone or changed (size or modification time), index anew the
    changed ones and the new recordings in the folders the catalogue knows."""
    result = ScanResult()
    with Catalogue.open(path, create=False) as catalogue:
        known = catalogue.files()
        gone, changed = [], []
        for name, (size, mtime) in known.items():
            try:
                stat = Path(name).stat()
            except OSError:
                gone.append(name)
                continue
            if (stat.st_size, stat.st_mtime) != (size, mtime):
                changed.append(name)
        gone_runs = [f for f in catalogue.run_folders() if not (Path(f) / SUMMARY).is_file()]
        catalogue.remove([*gone, *changed, *gone_runs])
        result.dropped = len(gone) + len(changed)
        folders = {Path(p).parent for p in known} | {Path(f) for f in catalogue.run_folders()}
        new = [f.absolute() for folder in sorted(folders) if folder.is_dir()
               for f in sorted(folder.iterdir())
               if f.suffix in RECORDING_SUFFIXES and f.is_file()
               and str(f.absolute()) not in known]
        _index(catalogue, [Path(p) for p in changed] + new, where or ExecutorChoice(),
               progress, result)
    return result
