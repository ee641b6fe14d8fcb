"""The settling proof over the design grid of issue 13, against the whole 1200 s records.

Grid: m_a 0.03-0.2 kg (step 0.01) x k_a 4-40 N/m (step 2) x mu 0.05 / 0.1, 684 points per model,
Table 1 otherwise, released from 30 mm, band 5 %. Per point the whole 1200 s run and the
early-stopped ``simulated_settling_time``. Printed per model:

* points "not settled" by the energy bound alone (the criterion before issue 13: the last
  sample's mechanical energy below the cable energy at the band edge) and by the settling proof;
* points whose record is evidently settled (inside the band and the damper stuck over its last
  100 s) but reported not settled (target 0);
* early-stop verdicts that differ from the whole run's, and the largest settling-time difference
  (target 0 and < 1e-9 s);
* computing time of the whole runs against the early stops, over all points and over the points
  only the locked-damper proof settles (these ran the whole 1200 s before).

Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_settling_grid.py [tmd|etmd ...]``.
"""

from __future__ import annotations

import itertools
import sys
import time

import numpy as np

from analysis import Model, Parameters, cables, simulate, simulated_settling_time

BAND, Z0, TAIL_S = 0.05, 0.03, 100.0
M_A = np.round(np.arange(0.03, 0.2001, 0.01), 3)
K_A = np.arange(4.0, 40.01, 2.0)
MU = (0.05, 0.1)


def grid(model: Model) -> None:
    n = old_unsettled = new_unsettled = evident = evident_wrong = mismatched = 0
    largest = 0.0
    t_full = t_early = t_full_locked = t_early_locked = 0.0
    for m_a, k_a, mu in itertools.product(M_A, K_A, MU):
        p = Parameters(m_a=float(m_a), k_a=float(k_a), mu=mu)
        start = time.perf_counter()
        run = simulate(model, p, duration=1200.0)
        full = run.settling(BAND)
        middle = time.perf_counter()
        early = simulated_settling_time(model, p, z1_0=Z0, band=BAND)
        end = time.perf_counter()
        n += 1
        t_full += middle - start
        t_early += end - middle
        edge = cables.potential_energy(BAND * Z0, p.k_c, p.T_w, p.l_o, p.f_pt)
        inside_at_end = abs(run.z1[-1]) <= BAND * Z0
        old_settled = inside_at_end and run.energy()[-1] < edge
        old_unsettled += not old_settled
        new_unsettled += not full.settled
        if full.settled and not old_settled:
            t_full_locked += middle - start
            t_early_locked += end - middle
        tail = run.t >= run.t[-1] - TAIL_S
        if np.all(np.abs(run.z1[tail]) <= BAND * Z0) and np.all(run.v1[tail] == run.v2[tail]):
            evident += 1
            evident_wrong += not full.settled
        if early.settled != full.settled:
            mismatched += 1
        elif full.settled:
            largest = max(largest, abs(early.time_s - full.time_s))
    print(f"{model.value}: {n} points (m_a {M_A[0]}-{M_A[-1]} kg x k_a {K_A[0]:g}-{K_A[-1]:g} N/m "
          f"x mu {MU}), release {Z0 * 1e3:g} mm, band {BAND:.0%}")
    print(f"  not settled, energy bound alone   : {old_unsettled}")
    print(f"  not settled, settling proof       : {new_unsettled}")
    print(f"  evidently settled records         : {evident}, of them reported not settled: "
          f"{evident_wrong} (target 0)")
    print(f"  early verdict differs from full   : {mismatched} (target 0)")
    print(f"  largest |early - full| settling   : {largest:.2e} s (target < 1e-9 s)")
    print(f"  computing, whole runs / early     : {t_full:.2f} s / {t_early:.2f} s "
          f"({t_full / t_early:.1f}x)")
    if t_early_locked > 0.0:
        print(f"  points settled only by the lock   : {t_full_locked:.2f} s / "
              f"{t_early_locked:.2f} s ({t_full_locked / t_early_locked:.1f}x; they ran the "
              f"whole 1200 s before)")


def main() -> None:
    simulate(Model.TMD, duration=1.0)  # numba compile or cache load
    for name in sys.argv[1:] or ["tmd", "etmd"]:
        grid(Model(name))


if __name__ == "__main__":
    main()
