"""Start-up: the real ``cdpr-bench`` commands started as processes, beside Python's own start.

Each command runs several times (after one warm-up run that also warms numba's cache); prints
min and median wall time beside a baseline measured in the same run: ``python -c pass`` and
``python -c "import numpy"``. Targets: ``--help`` under 0.3 s, ``simulate tmd --json`` under
0.8 s. Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_startup.py [RUNS]``.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).parent.parent
CLI = [sys.executable, "-m", "app.cli"]
COMMANDS = {
    "python -c pass (baseline)": [sys.executable, "-c", "pass"],
    'python -c "import numpy" (baseline)': [sys.executable, "-c", "import numpy"],
    "cdpr-bench --help": [*CLI, "--help"],
    "cdpr-bench --version": [*CLI, "--version"],
    "cdpr-bench run --help": [*CLI, "run", "--help"],
    "cdpr-bench simulate tmd --json": [*CLI, "simulate", "tmd", "--json"],
}
TARGETS = {"cdpr-bench --help": 0.3, "cdpr-bench simulate tmd --json": 0.8}


def wall_time(argv: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=True)
    return time.perf_counter() - start


def main(runs: int = 7) -> None:
    for argv in COMMANDS.values():
        wall_time(argv)  # warm-up: file cache, numba's compiled-kernel cache
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for _ in range(runs):  # interleaved, so that a drift of the machine's speed hits all alike
        for name, argv in COMMANDS.items():
            times[name].append(wall_time(argv))
    numpy = statistics.median(times['python -c "import numpy" (baseline)'])
    print(f"start-up, {runs} runs each (wall s):")
    print(f"  {'command':<38} {'min':>6} {'median':>7} {'/ numpy':>8}  target")
    for name, values in times.items():
        median = statistics.median(values)
        target = TARGETS.get(name)
        verdict = "" if target is None else (
            f"< {target:g} s {'ok' if median < target else 'MISSED'}")
        print(f"  {name:<38} {min(values):6.3f} {median:7.3f} {median / numpy:7.1f}x  {verdict}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 7)
