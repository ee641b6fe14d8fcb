"""Output paths of every command: checked before any computing, never overwritten.

One rule everywhere: a file a command writes (recording, plot, CSV, report) must not exist, must
have a name and a known format, and its folder must exist and be writable; a folder a command
fills (``run --out``, ``analyze --plots``) is claimed atomically, so that two processes never write
into the same one. A path that breaks the rule is a ``UsageError`` naming the flag. Files are then
created with ``open(..., "x")`` (:func:`create`), which fails rather than replace a file that
appeared in the meantime. Results written at the end of a long computation (sweep files, their
plots) are claimed at the start instead (:func:`claim_new_file`: an empty placeholder created
exclusively), so that of two processes given the same path exactly one computes, and written
whole at the end (:meth:`ClaimedFile.write`).
"""

from __future__ import annotations

import datetime as dt
import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from app.errors import UsageError

PLOT_FORMATS = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff", "webp")
"""File extensions matplotlib's Agg back end writes (checked without importing matplotlib)."""

RECORDING_FORMATS = ("h5", "hdf5", "nxs", "nx5")
"""Extensions of recordings (what ``analyze`` and ``identify`` look for in folders)."""

CLAIM_MARKER = ".cdpr-bench-claim"
"""Created exclusively in a claimed folder (holds the owner's process id); removed on release."""

MAX_DEFAULT_ATTEMPTS = 1000


def check_new_file(path: Path, flag: str, formats: tuple[str, ...]) -> Path:
    """``path`` if a new file of one of ``formats`` (extensions without the dot) can be written
    there; otherwise a UsageError naming ``flag``."""
    shown = f"{flag} {str(path)!r}"
    if not path.name or path.name in (".", ".."):
        raise UsageError(f"{shown}: needs a file name (such as result.{formats[0]})")
    if path.is_dir():
        raise UsageError(f"{shown}: is a folder; give a file name such as "
                         f"{path / ('result.' + formats[0])}")
    if path.exists() or path.is_symlink():
        raise UsageError(f"{shown}: {_why_taken(path)}")
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in formats:
        what = f"unknown format '.{suffix}'" if suffix else "no extension"
        raise UsageError(f"{shown}: {what}; use one of " + ", ".join("." + f for f in formats))
    _check_folder_writable(path.parent, shown)
    return path


def _why_taken(path: Path) -> str:
    """What the existing ``path`` is, for the refusal: an empty regular file is a claim's
    placeholder (:func:`claim_new_file`), of a sweep computing now (it holds the file's lock)
    or of one killed before it wrote its result; anything else is plainly there."""
    plain = "already exists (nothing is overwritten; choose another name)"
    try:
        st = os.lstat(path)
    except OSError:
        return plain
    if not stat.S_ISREG(st.st_mode) or st.st_size:
        return plain
    lock = _completing_lock(st)
    if lock is False:
        return ("already exists: the empty placeholder of a sweep computing into it now "
                "(nothing is overwritten; choose another name, or wait for that sweep to end)")
    if lock is not True:
        lock.close()
    return ("already exists and is empty: the placeholder of a sweep that was killed before it "
            "wrote its result (or an empty file of yours); nothing is overwritten: delete it "
            "and run again")


def check_new_folder(path: Path, flag: str) -> Path:
    """``path`` if it is a folder that can be created, or an existing empty writable one."""
    shown = f"{flag} {str(path)!r}"
    if not str(path).strip():
        raise UsageError(f"{shown}: needs a folder name")
    if path.exists():
        if not path.is_dir():
            raise UsageError(f"{shown}: exists and is not a folder (nothing is overwritten)")
        if any(path.iterdir()):
            raise UsageError(f"{shown}: exists and is not empty (nothing is overwritten; "
                             "choose a new folder)")
        _check_folder_writable(path, shown)
    else:
        parent = _existing_ancestor(path)
        if not parent.is_dir():
            raise UsageError(f"{shown}: {parent} is not a folder")
        _check_folder_writable(parent, shown)
    return path


@dataclass(frozen=True)
class ClaimedFolder:
    """A folder this process owns until :meth:`release`."""

    path: Path
    created: bool
    """True when the claim created the folder (release then removes it if left empty)."""

    def release(self) -> None:
        """Drop the claim marker; remove the folder if this claim created it and it is empty."""
        (self.path / CLAIM_MARKER).unlink(missing_ok=True)
        if self.created and self.path.is_dir() and not any(self.path.iterdir()):
            self.path.rmdir()


def claim_folder(path: Path, flag: str) -> ClaimedFolder:
    """Create ``path`` (or take an existing empty one) for this process alone.

    The claim is the exclusive creation of :data:`CLAIM_MARKER` inside: of two processes
    claiming the same folder, exactly one succeeds, the other gets a UsageError.
    """
    check_new_folder(path, flag)
    shown = f"{flag} {str(path)!r}"
    created = not path.exists()
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd = os.open(path / CLAIM_MARKER, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        raise UsageError(f"{shown}: another run is writing into it (nothing is overwritten)"
                         ) from None
    except OSError as err:
        raise UsageError(f"{shown}: cannot be created: {err.strerror or err}") from None
    with os.fdopen(fd, "w") as marker:
        marker.write(f"{os.getpid()}\n")
    if sorted(p.name for p in path.iterdir()) != [CLAIM_MARKER]:
        (path / CLAIM_MARKER).unlink()
        raise UsageError(f"{shown}: is being filled by another process (nothing is overwritten)")
    return ClaimedFolder(path, created)


def claim_default_folder(parent: Path, prefix: str) -> ClaimedFolder:
    """A new folder ``parent/PREFIX-YYYYmmdd-HHMMSS`` (``-2``, ``-3``... when taken), created
    atomically, so that runs started in the same second get different folders."""
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"cannot create {parent}: {err.strerror or err}") from None
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    for attempt in range(1, MAX_DEFAULT_ATTEMPTS + 1):
        path = parent / (f"{prefix}-{stamp}" + ("" if attempt == 1 else f"-{attempt}"))
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as err:
            raise UsageError(f"cannot create {path}: {err.strerror or err}") from None
        return ClaimedFolder(claim_folder(path, "--out").path, created=True)
    raise UsageError(f"{parent}: {MAX_DEFAULT_ATTEMPTS} folders {prefix}-{stamp}* exist already")


@dataclass(frozen=True)
class ClaimedFile:
    """An output file this process owns: its placeholder (a new claim) or the file as it was
    when claimed (a file to complete, ``sweep --resume``)."""

    path: Path
    identity: tuple[int, int, int, int]
    """(device, inode, size, modification time in ns) of the file claimed: :meth:`write`
    replaces only that file (an inode number alone may be reused at once)."""
    new: bool
    """True when the claim created the (empty) placeholder."""
    lock: IO[bytes] | None = None
    """The file's lock, held while this claim lives, so that a second process cannot complete
    the same file meanwhile, and a placeholder's lock tells a sweep computing now from one
    killed (kept in the lease folder, keyed by the file's device and inode: nothing is written
    beside the file)."""

    def write(self, data: bytes) -> Path:
        """Put ``data`` at ``path``, whole: written to a temporary file in the same folder,
        flushed to disk, then renamed over the claimed file (never over another one: a file
        that replaced the claim meanwhile is kept and FileExistsError raised). On an OSError
        (disk full, ...) the temporary file is removed and the claimed file left as it was."""
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part",
                                   dir=self.path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                umask = os.umask(0)
                os.umask(umask)
                os.fchmod(f.fileno(), 0o666 & ~umask)  # as an ordinary file, not mkstemp's 0600
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            if not self.holds():
                raise FileExistsError(f"{self.path} was replaced by another process; kept")
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return self.path

    def holds(self) -> bool:
        """Whether ``path`` is still the file this claim took."""
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            return False
        return _identity(st) == self.identity

    def release(self) -> None:
        """Remove the placeholder of a new claim that was never written."""
        if self.new and self.holds():
            self.path.unlink()


def claim_new_file(path: Path, flag: str, formats: tuple[str, ...]) -> ClaimedFile:
    """Claim a new output file: :func:`check_new_file`, then its placeholder created
    exclusively, so that of two processes claiming ``path`` exactly one succeeds (the other
    gets a UsageError naming ``flag`` and the path)."""
    check_new_file(path, flag, formats)
    shown = f"{flag} {str(path)!r}"
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
    except FileExistsError:
        raise UsageError(f"{shown}: already exists (another process claimed it just now; "
                         "nothing is overwritten)") from None
    except OSError as err:
        raise UsageError(f"{shown}: cannot be created: {err.strerror or err}") from None
    st = os.fstat(fd)
    os.close(fd)
    lock = _completing_lock(st)
    return ClaimedFile(path, _identity(st), new=True,
                       lock=lock if not isinstance(lock, bool) else None)


def claim_existing_file(path: Path, flag: str) -> ClaimedFile:
    """Claim an existing file to write it back completed: its folder must be writable (the
    new content is renamed over it), checked before any computing."""
    shown = f"{flag} {str(path)!r}"
    _check_folder_writable(path.parent, shown)
    if not os.access(path, os.R_OK):
        raise UsageError(f"{shown}: is not readable")
    st = os.stat(path)
    lock = _completing_lock(st)
    if lock is False:
        raise UsageError(f"{shown}: another process is completing this file now: wait for it "
                         "to end, then resume what it left")
    return ClaimedFile(path, _identity(os.lstat(path)), new=False, lock=lock or None)


def _completing_lock(st: os.stat_result) -> IO[bytes] | bool:
    """The lock of the file ``st`` describes, now held by this process; False when another
    process holds it; True when no lock can be made (a lease folder that cannot be written:
    the write-back's own check still keeps a file replaced meanwhile)."""
    from daq.bench_lease import lease_dir
    from daq.file_lock import hold_if_free

    try:
        folder = lease_dir()
        folder.mkdir(parents=True, exist_ok=True)
        held = hold_if_free(folder / f"completing-{st.st_dev}-{st.st_ino}.lock")
    except OSError:
        return True
    return False if held is None else held


def _identity(st: os.stat_result) -> tuple[int, int, int, int]:
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


@contextmanager
def create(path: Path, text: bool = False) -> Iterator[IO]:
    """A new file open for writing; fails (FileExistsError) rather than replace one, and
    removes what it wrote when the block raises."""
    with open(path, "x" if text else "xb", **({"encoding": "utf-8"} if text else {})) as f:
        try:
            yield f
        except BaseException:
            f.close()
            Path(path).unlink(missing_ok=True)
            raise


def _existing_ancestor(path: Path) -> Path:
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def _check_folder_writable(folder: Path, shown: str) -> None:
    folder = folder if str(folder) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"{shown}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{shown}: folder {folder} is not writable")
