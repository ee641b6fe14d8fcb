"""Opening an HDF5 file for reading, whatever its damage, in bounded time.

Two dangers of a plain ``h5py.File(path, "r", swmr=True)`` on a damaged file: HDF5 retries every
metadata read whose checksum fails up to 100 times, sleeping 1 ns, 2 ns, 4 ns, ... between tries
(a truncated file then sleeps for hours), and its errors arrive as several exception types. So:

* the superblock (the first bytes of the format) is read here first, without HDF5: no signature,
  a superblock cut short, or a file shorter than the end-of-file address the superblock records
  (a copy cut short) are told at once, without opening the file;
* the file is opened in SWMR mode only when the superblock's status flags say a SWMR writer has
  it open (a live recording, or one whose writer died), and then with the metadata read attempts
  bounded (``H5Pset_metadata_read_attempts``, which h5py does not wrap: called through ctypes);
  a file closed cleanly is opened plainly, where HDF5 reads metadata once.
"""

from __future__ import annotations

import ctypes
import mmap
import os
from dataclasses import dataclass
from pathlib import Path

import h5py

SIGNATURE = b"\x89HDF\r\n\x1a\n"
# A global heap collection: "GCOL", version 1, three reserved zero bytes.
GLOBAL_HEAP_SIGNATURE = b"GCOL\x01\x00\x00\x00"
# HDF5 looks for the signature at 0 and at 512, 1024, 2048, ... (after a user block).
FIRST_USER_BLOCK = 512
# Superblock status flag (versions 3+): a SWMR writer has the file open (0x01: any writer).
SWMR_WRITE_ACCESS = 0x04
# SWMR metadata read attempts: HDF5's default is 100 with doubling sleeps (2^100 ns in all);
# 20 attempts sleep about 1 ms in all, ample for a reader racing a live writer's flush.
SWMR_READ_ATTEMPTS = 20
OFFSET_SIZES = (2, 4, 8, 16, 32)
UNDEFINED = -1


class HDF5FileError(ValueError):
    """A file HDF5 cannot read; ``kind`` is ``not_hdf5``, ``truncated`` or ``corrupt``."""

    def __init__(self, message: str, kind: str):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class Superblock:
    """What the superblock says about the file (HDF5 file format specification, section II.A)."""

    version: int
    base_address: int
    """Where the superblock starts (the size of a user block before it), bytes."""
    end_of_file: int
    """End-of-file address recorded by the writer, absolute bytes; ``UNDEFINED`` if unset."""
    flags: int
    length_size: int = 8
    """Bytes of a length field."""

    @property
    def swmr_writer(self) -> bool:
        """A SWMR writer has the file open, or died with it open (versions 3+)."""
        return self.version >= 3 and bool(self.flags & SWMR_WRITE_ACCESS)


def read_superblock(path: Path) -> Superblock:
    """The superblock of ``path``; HDF5FileError (not HDF5, truncated, corrupt) otherwise."""
    size = path.stat().st_size
    if size == 0:
        raise HDF5FileError("empty file (0 bytes)", "not_hdf5")
    with path.open("rb") as stream:
        base = 0
        while base < size:
            stream.seek(base)
            head = stream.read(len(SIGNATURE))
            if head == SIGNATURE:
                return _parse(stream.read(256), base, size)
            if base == 0 and SIGNATURE.startswith(head) and size < len(SIGNATURE):
                raise HDF5FileError(f"truncated: {size} bytes, part of an HDF5 signature",
                                    "truncated")
            base = FIRST_USER_BLOCK if base == 0 else 2 * base
    raise HDF5FileError("not an HDF5 file", "not_hdf5")


def _parse(body: bytes, base: int, size: int) -> Superblock:
    """``body``: the bytes after the signature."""

    def cut(needed: int) -> HDF5FileError:
        return HDF5FileError(
            f"truncated: {size} bytes, cut inside the HDF5 superblock (it needs "
            f"at least {base + len(SIGNATURE) + needed})", "truncated")

    if not body:
        raise cut(1)
    version = body[0]
    if version in (0, 1):
        if len(body) < 8:
            raise cut(8)
        offsets, lengths, flags = body[5], body[6], int.from_bytes(body[12:16], "little")
        addresses = 16 if version == 0 else 20
    elif version in (2, 3):
        if len(body) < 4:
            raise cut(4)
        offsets, lengths, flags, addresses = body[1], body[2], body[3], 4
    else:  # a newer superblock: leave the judgement to HDF5
        return Superblock(version, base, UNDEFINED, 0)
    if offsets not in OFFSET_SIZES or lengths not in OFFSET_SIZES:
        raise HDF5FileError(f"corrupt: superblock gives {offsets}-byte addresses and "
                            f"{lengths}-byte lengths", "corrupt")
    needed = addresses + 3 * offsets
    if len(body) < needed:
        raise cut(needed)
    start = addresses + 2 * offsets  # base address, then one more address, then the end of file
    raw_eof = body[start: start + offsets]
    eof = UNDEFINED if raw_eof == b"\xff" * offsets else base + int.from_bytes(raw_eof, "little")
    return Superblock(version, base, eof, flags, lengths)


def open_for_reading(path: Path) -> h5py.File:
    """Open ``path`` read-only: SWMR (bounded retries) only when a SWMR writer has it open.

    Raises HDF5FileError for a file that is not HDF5, truncated or that HDF5 cannot open.
    """
    superblock = read_superblock(path)
    size = path.stat().st_size
    if superblock.end_of_file > size:
        raise HDF5FileError(
            f"truncated: {size} bytes on disk, the file's own end is at "
            f"{superblock.end_of_file} (a copy cut short?)", "truncated")
    problem = global_heap_problem(path, superblock.length_size)
    if problem:
        raise HDF5FileError(f"corrupt: {problem}", "corrupt")
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_EARLIEST, h5py.h5f.LIBVER_LATEST)
    flags = h5py.h5f.ACC_RDONLY
    if superblock.swmr_writer:
        flags |= h5py.h5f.ACC_SWMR_READ
        _LIBRARY.bound_metadata_reads(fapl, SWMR_READ_ATTEMPTS)
    try:
        fid = h5py.h5f.open(os.fsencode(path), flags, fapl=fapl)
    except (OSError, RuntimeError, ValueError, KeyError) as err:
        raise HDF5FileError(f"corrupt: HDF5 cannot open it: {first_line(err)}",
                            "corrupt") from err
    return h5py.File(fid)


def global_heap_problem(path: Path, length_size: int) -> str:
    """Why a global heap collection of the file would trap HDF5, or "" (section III.E).

    Variable-length strings live in global heap collections, which carry no checksum; HDF5
    loops forever on an object whose size does not advance its parser (a zeroed byte run), so
    every collection is walked here first. Collections are found by their signature.
    """
    header = 8 + length_size  # index, reference count, reserved, size
    with path.open("rb") as stream, mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        at = buf.find(GLOBAL_HEAP_SIGNATURE)
        while at >= 0:
            size = int.from_bytes(buf[at + 8: at + 8 + length_size], "little")
            end = at + size
            if size < 8 + length_size or end > len(buf):
                return f"global heap collection at byte {at} claims {size} bytes"
            p = at + 8 + length_size
            while p + header <= end:
                index = int.from_bytes(buf[p: p + 2], "little")
                length = int.from_bytes(buf[p + 8: p + header], "little")
                need = header + -(-length // 8) * 8 if index else length
                if need <= 0 or p + need > end:
                    return f"global heap collection at byte {at}: object {index} at byte {p} " \
                           f"claims {length} bytes"
                p += need
            at = buf.find(GLOBAL_HEAP_SIGNATURE, at + 1)
    return ""


def first_line(err: BaseException) -> str:
    """An exception's message as one line (HDF5's can span several)."""
    text = str(err.args[0] if isinstance(err, KeyError) and err.args else err).strip()
    text = text or type(err).__name__
    return text.splitlines()[0]


class _HDF5Library:
    """The HDF5 library h5py is linked against, found once, for one call h5py does not wrap."""

    def __init__(self) -> None:
        self._searched = False
        self._function = None

    def bound_metadata_reads(self, fapl: h5py.h5p.PropFAID, attempts: int) -> bool:
        """``H5Pset_metadata_read_attempts(fapl, attempts)``; False where the library's
        function cannot be found (then HDF5 keeps its default)."""
        if not self._searched:
            self._function, self._searched = self._find(), True
        return self._function is not None and self._function(fapl.id, attempts) >= 0

    @staticmethod
    def _find():
        # The extension module's own handle sees the HDF5 it links (Linux, macOS); else the
        # library file beside h5py (wheels: h5py.libs/, h5py/.dylibs/, h5py/ on Windows).
        package = Path(h5py.__file__).parent
        candidates = [h5py.h5p.__file__]
        for folder in (package.parent / "h5py.libs", package / ".dylibs", package):
            if folder.is_dir():
                candidates += sorted(str(p) for p in folder.iterdir()
                                     if p.name.startswith(("libhdf5", "hdf5"))
                                     and "_hl" not in p.name)
        for candidate in candidates:
            try:
                function = ctypes.CDLL(candidate).H5Pset_metadata_read_attempts
            except (OSError, AttributeError):
                continue
            function.argtypes = [ctypes.c_int64, ctypes.c_uint]
            function.restype = ctypes.c_int
            return function
        return None


_LIBRARY = _HDF5Library()
