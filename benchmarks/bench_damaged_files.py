"""Verdict time per file over the fixtures corpus and over cuts and flips of a good recording.

Prints the worst and median ``validate_recording`` time per file (goal: every verdict well under
2 s) and the worst as a ratio to validating the good recording ``small.h5`` in the same run.
Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_damaged_files.py``.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from daq.reader import validate_recording

RECORDINGS = Path(__file__).resolve().parent.parent / "fixtures" / "recordings"


def timed(path: Path) -> float:
    start = time.perf_counter()
    validate_recording(path)
    return time.perf_counter() - start


def variants(raw: bytes, folder: Path):
    """Cuts every 97 bytes of the first 8 kB and every 4 kB after; a flipped byte every 31."""
    path = folder / "variant.h5"
    for size in (*range(0, 8192, 97), *range(8192, len(raw), 4096)):
        path.write_bytes(raw[:size])
        yield path
    for offset in range(0, len(raw), 31):
        data = bytearray(raw)
        data[offset] ^= 0xFF
        path.write_bytes(bytes(data))
        yield path


def main() -> None:
    baseline = min(timed(RECORDINGS / "small.h5") for _ in range(5))
    corpus = {p.name: timed(p) for p in sorted(RECORDINGS.iterdir())}
    worst = max(corpus, key=corpus.get)
    print(f"corpus: {len(corpus)} files, worst {corpus[worst] * 1e3:.1f} ms ({worst}), "
          f"median {statistics.median(corpus.values()) * 1e3:.1f} ms, "
          f"worst / good small.h5 = {corpus[worst] / baseline:.1f}")
    for source in ("small.h5", "killed.h5"):
        with tempfile.TemporaryDirectory() as folder:
            times = [timed(p) for p in variants((RECORDINGS / source).read_bytes(), Path(folder))]
        print(f"{source} cut and flipped: {len(times)} files, worst {max(times) * 1e3:.1f} ms, "
              f"median {statistics.median(times) * 1e3:.1f} ms, "
              f"worst / good small.h5 = {max(times) / baseline:.1f}")


if __name__ == "__main__":
    main()
