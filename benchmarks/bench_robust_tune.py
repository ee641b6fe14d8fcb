"""Robust tuning speed: a p90 tune of the TMD's (k_a, b_a) over 21 releases a design.

Our side: ``analysis.tuning.tuning_study`` with the objective p90 over z0 27 to 33 mm (7) x mu
0.09 to 0.11 (3), k_a 4 to 40, b_a 0.05 to 3, 400 designs (its nominal tuning and the table's
designs included), on a local process pool (one worker per core), pool start-up included.
Baselines, in the same run: the same tune releasing every design in full (``give_up=False``:
the same decisions, so the same optimum, checked), for the time and the simulated seconds that
giving up trial designs saves; and the sweep's own rate, a 1-D sweep of k_a at Table 1 on the
same pool (points/s), against the tune's releases/s.
Target (issue 20): the whole robust tune in under 60 s on a 2-core machine.
The (k_a, b_a) optimum's p90 must not exceed 30.39 s, what a plain differential evolution
(scipy's defaults, 798 and 924 designs, seeds 1 and 2) found (30.38 s at k_a 10.440, b_a 0.1949).
``--plane m_a,k_a`` tunes (m_a 0.02 to 0.2, k_a 4 to 40) instead, issue 20's second Done-when
(too slow for a test): its p90 must not exceed 73.05 s, what a random search found at m_a 0.1156,
k_a 15.15 (an exact event-driven evaluation of its 21 points, tests/reference_stick_slip.py).

Run: ``.venv/bin/python benchmarks/bench_robust_tune.py [--evaluations N] [--no-full]
[--plane m_a,k_a]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from analysis import Model, Parameters, simulate
from analysis.grid import GridAxis
from analysis.settling_distribution import UncertainRange, Uncertainty
from analysis.sweep import SweepSpec, run_sweep
from analysis.tuning import TuningSpec, tuning_study
from benchmarks.measure import cpu_seconds

PLANES = {"k_a,b_a": {"k_a": (4.0, 40.0), "b_a": (0.05, 3.0)},
          "m_a,k_a": {"m_a": (0.02, 0.2), "k_a": (4.0, 40.0)}}
"""The two planes of issue 20's Done-when and the p90 (s) the robust optimum must not exceed."""
TARGET_P90_S = {"k_a,b_a": 30.39, "m_a,k_a": 73.05}
UNCERTAINTY = Uncertainty((UncertainRange("z0", 0.027, 0.033, 7),
                           UncertainRange("mu", 0.09, 0.11, 3)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=400, help="designs (default 400)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--no-full", action="store_true",
                        help="skip the baseline tune that releases every design in full")
    parser.add_argument("--plane", choices=PLANES, default="k_a,b_a",
                        help="the parameters tuned (default k_a,b_a)")
    args = parser.parse_args()

    simulate(Model.TMD, duration=1.0)  # compile or load the cache in this process
    load = os.getloadavg()[0]
    spec = TuningSpec(Model.TMD, Parameters(), PLANES[args.plane],
                      max_evaluations=args.evaluations, uncertainty=UNCERTAINTY,
                      objective="p90")
    sweep = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 40.0, 200),))
    with ProcessPoolExecutor(args.workers) as pool:
        start, cpu = time.perf_counter(), cpu_seconds()
        study = tuning_study(spec, pool, workers=args.workers)
        tune_s = time.perf_counter() - start
        start = time.perf_counter()
        run_sweep(sweep, pool, workers=args.workers)
        sweep_s = time.perf_counter() - start
    cpu = cpu_seconds() - cpu  # the workers' CPU counts once the pool has ended
    full = full_s = None
    if not args.no_full:
        with ProcessPoolExecutor(args.workers) as pool:
            start = time.perf_counter()
            full = tuning_study(dataclasses.replace(spec, give_up=False), pool,
                                workers=args.workers)
            full_s = time.perf_counter() - start
    releases = (len(study.tuning.evaluations) * UNCERTAINTY.size
                + len(study.nominal_tuning.evaluations)
                + len(study.comparison.designs) * (2 + UNCERTAINTY.size))
    best = study.robust_of(study.optimum).distribution
    print(f"load average at start {load:.2f} on {os.cpu_count()} cores, {args.workers} workers")
    print(f"robust tune: {len(study.tuning.evaluations)} designs x {UNCERTAINTY.size} samples "
          f"+ {len(study.nominal_tuning.evaluations)} nominal = {releases} releases in "
          f"{tune_s:.1f} s: {releases / tune_s:.0f} releases/s")
    optimum = ", ".join(f"{n} {getattr(study.optimum.parameters, n):.4g}"
                        for n in PLANES[args.plane])
    target = TARGET_P90_S[args.plane]
    print(f"  optimum {optimum}: {best.describe()}; p90 at most {target} s -> "
          f"{'met' if best.statistic('p90') <= target else 'NOT met'}")
    print(f"sweep of {sweep.size} points in {sweep_s:.1f} s: {sweep.size / sweep_s:.0f} "
          f"points/s; the tune's rate is {releases / tune_s / (sweep.size / sweep_s):.2f} x "
          "the sweep's")
    tuning = study.tuning
    print(f"  {tuning.given_up} of {len(tuning.evaluations)} designs given up; the "
          f"distributions simulated {tuning.simulated_s:.0f} s of decays")
    if full is not None:
        same = full.optimum.parameters == study.optimum.parameters
        print(f"  every design in full: {full_s:.1f} s, {full.tuning.simulated_s:.0f} s "
              f"simulated; giving up saved {full.tuning.simulated_s - tuning.simulated_s:.0f} "
              f"simulated s ({1 - tuning.simulated_s / full.tuning.simulated_s:.0%}), "
              f"{full_s / tune_s:.2f} x faster; the same optimum: {same}")
    print(f"CPU, tune and sweep together, workers included: {cpu:.1f} s")
    print(f"target: under 60 s -> {'met' if tune_s < 60 else 'NOT met'}")


if __name__ == "__main__":
    main()
