"""How much the simulated bench's repetitions scatter with the default variability.

Run: ``.venv/bin/python examples/bench_variability_spread.py [SEEDS]`` (default 10). For each seed
it runs the paper's three protocols (free, TMD, ETMD; three repetitions each) through
``cdpr-bench run --bench-variability default`` and prints the range and sample SD of each
protocol's three settling times, then their median and extremes over the seeds, beside the
paper's Table 2 tests. Nothing here is tuned to the paper: the defaults come from
docs/simulated-bench.md.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PROTOCOLS = ("free", "tmd", "etmd")
PAPER_TESTS = {"free": (390.88, 375.62, 365.75), "tmd": (333.96, 328.47, 305.84),
               "etmd": (289.64, 289.24, 287.29)}


def spreads(seed: int, folder: Path) -> dict[str, dict]:
    out = folder / f"seed{seed}"
    done = subprocess.run(
        [sys.executable, "-m", "app.cli", "run", *(f"protocols/{p}.toml" for p in PROTOCOLS),
         "--simulated-hardware", "--speed", "max", "--bench-variability", "default",
         "--seed", str(seed), "--json", "--out", str(out)],
        capture_output=True, text=True, check=False, cwd=ROOT)
    if done.returncode not in (0, 1):
        raise SystemExit(done.stderr)
    summary = json.loads(done.stdout)
    return {p["name"]: p["settling_spread"] for p in summary["protocols"]}


def main(n_seeds: int) -> None:
    rows = {p: [] for p in PROTOCOLS}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(1, n_seeds + 1):
            result = spreads(seed, Path(tmp))
            line = []
            for p in PROTOCOLS:
                s = result[p]
                rows[p].append(s)
                line.append(f"{p} {s['min_s']:.1f}-{s['max_s']:.1f} (range {s['range_s']:.1f}, "
                            f"SD {s['std_s']:.1f})")
            print(f"seed {seed:2d}: " + "; ".join(line), flush=True)
    print(f"\nover {n_seeds} seeds, 3 repetitions each (s):")
    print("| protocol | median range | range min..max | median SD | paper's 3 tests: range, SD |")
    print("|---|---|---|---|---|")
    for p in PROTOCOLS:
        ranges = np.array([s["range_s"] for s in rows[p]])
        sds = np.array([s["std_s"] for s in rows[p]])
        paper = np.array(PAPER_TESTS[p])
        print(f"| {p} | {np.median(ranges):.1f} | {ranges.min():.1f}..{ranges.max():.1f} | "
              f"{np.median(sds):.1f} | {np.ptp(paper):.1f}, {np.std(paper, ddof=1):.1f} |")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
