"""An exclusive lock between processes of this PC, on a lock file."""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

_POLL_S = 0.05


class LockTimeoutError(TimeoutError):
    """A lock not free within the wait; the message names its holder."""


@contextlib.contextmanager
def exclusive_lock(lock_file: Path, *, wait_s: float | None = None) -> Iterator[None]:
    """While inside, this process alone holds ``lock_file`` (created if missing): waited for
    (forever, or ``wait_s``: then LockTimeoutError whose message names the holder, as it wrote
    itself into the file), released when the process ends however it ends."""
    with lock_file.open("a+b") as lock:
        deadline = None if wait_s is None else time.monotonic() + wait_s
        while not _try_lock(lock, blocking=deadline is None):
            if time.monotonic() > deadline:  # type: ignore[operator]
                raise LockTimeoutError(_named_holder(lock_file))
            time.sleep(_POLL_S)
        with contextlib.suppress(OSError):  # a full disk: the lock holds all the same
            lock.truncate(0)
            lock.write(f"pid {os.getpid()} on {socket.gethostname()}".encode())
            lock.flush()
        try:
            yield
        finally:
            _unlock(lock)  # closing the file releases it too


def hold_if_free(lock_file: Path) -> IO[bytes] | None:
    """``lock_file`` locked by this process until the returned file is closed (or the process
    ends); None when another process holds it."""
    if not lock_file.exists():
        lock_file.touch()
    lock = lock_file.open("rb")  # not open for writing: its folder may turn read-only
    if _try_lock(lock, blocking=False):
        return lock
    lock.close()
    return None


def _try_lock(lock: IO[bytes], *, blocking: bool) -> bool:
    if os.name != "nt":
        import fcntl

        try:
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            return False
        return True
    import msvcrt

    lock.seek(0)
    while True:  # LK_LOCK tries for about 10 s, then raises; LK_NBLCK once
        try:
            msvcrt.locking(lock.fileno(), msvcrt.LK_LOCK if blocking else msvcrt.LK_NBLCK, 1)
            return True
        except OSError:
            if not blocking:
                return False


def _unlock(lock: IO[bytes]) -> None:
    if os.name != "nt":
        import fcntl

        fcntl.flock(lock.fileno(), fcntl.LOCK_UN)
        return
    import msvcrt

    lock.seek(0)
    msvcrt.locking(lock.fileno(), msvcrt.LK_UNLCK, 1)


def _named_holder(lock_file: Path) -> str:
    """Who holds ``lock_file``, as it wrote itself there (``pid 4242 on HOST``)."""
    try:
        named = lock_file.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        named = ""
    return named or "another process"
