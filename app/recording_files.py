"""The recordings a user names (files, and folders searched recursively) and a unique label for
each: what ``analyze`` and ``identify`` read."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

from app.errors import UsageError
from app.outputs import RECORDING_FORMATS

RECORDING_SUFFIXES = frozenset("." + f for f in RECORDING_FORMATS)


def collect_recordings(paths: Iterable[Path]) -> list[Path]:
    """The recordings named or inside the folders named, each once, in the order given.

    A folder is searched recursively for files ending in a recording suffix; a file named is
    taken whatever its suffix (it gets its verdict later). UsageError for a path that does not
    exist."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir() and path.suffix not in RECORDING_SUFFIXES:
            files += sorted(f for f in path.rglob("*") if f.suffix in RECORDING_SUFFIXES)
            # folders too: a folder named like a recording gets its row saying so
        elif path.exists() or path.is_symlink():
            files.append(path)
        else:
            raise UsageError(f"{path}: no such file or folder")
    seen: set[Path] = set()
    return [f for f in files if not (f.resolve() in seen or seen.add(f.resolve()))]


def unique_labels(files: list[Path]) -> dict[Path, str]:
    """A unique name per file for plots and results: its stem, or where stems repeat its path
    below the folder common to all (``a/run.h5``, ``b/run.h5`` -> ``a__run``, ``b__run``)."""
    stems = Counter(f.stem for f in files)
    root = Path(os.path.commonpath([f.resolve().parent for f in files])) if files else Path()
    out = {}
    for f in files:
        if stems[f.stem] == 1:
            out[f] = f.stem
        else:
            out[f] = "__".join(f.resolve().relative_to(root).with_suffix("").parts)
    return out
