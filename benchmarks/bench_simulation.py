"""Simulation speed: the compiled integrator against scipy's solve_ivp, in the same process.

Baseline: ``solve_ivp(method="DOP853", rtol=1e-9, atol=1e-12)`` with a plain-Python right-hand side
of the free model (smooth, so both methods are comparable), evaluated at 500 Hz for 1200 s.
Targets (issue 2): >= 50x faster at equal settling time (within 0.01 s); the Table 1 TMD settling
time with the early stop >= 3x faster again than the full TMD run. Also (issue 13) the early stop
of a damper that locks with its spring loaded (m_a = 0.1 kg, k_a = 14 N/m), which only the
locked-damper proof settles: before issue 13 it ran the whole 1200 s and was "not settled".

Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_simulation.py``.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

from analysis import Model, Parameters, settling_time, simulate, simulated_settling_time

DURATION, RATE = 1200.0, 500.0
P = Parameters()


def python_rhs(_t: float, y: list[float]) -> list[float]:
    """Eq. 15-21 in plain Python (math module, scalars)."""
    z, v = y
    length = math.sqrt(P.l_o**2 + z * z)
    spring = z * (8 * P.f_pt + 4 * P.T_w + 8 * P.k_c * (length - P.l_o)) / length
    damping = 8 * P.b_c * z * z / (length * length) * v
    return [v, -(spring + damping + P.b_f * v) / P.m_e]


def timed(fn, repeat: int):
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def main() -> None:
    t_eval = np.arange(int(DURATION * RATE) + 1) / RATE

    def baseline():
        sol = solve_ivp(python_rhs, (0.0, DURATION), [0.03, 0.0], method="DOP853",
                        rtol=1e-9, atol=1e-12, t_eval=t_eval)
        return settling_time(sol.t, sol.y[0]).time_s

    start = time.perf_counter()
    simulate(Model.FREE, duration=1.0)
    simulate(Model.TMD, duration=1.0)
    compile_s = time.perf_counter() - start

    t_base, ts_base = timed(baseline, 1)
    t_ours, ts_ours = timed(lambda: simulate(Model.FREE, duration=DURATION).settling().time_s, 5)
    t_tmd, ts_tmd = timed(lambda: simulate(Model.TMD, duration=DURATION).settling().time_s, 5)
    t_early, ts_early = timed(lambda: simulated_settling_time(Model.TMD).time_s, 5)
    locked = P.replace(m_a=0.1, k_a=14.0)
    t_lfull, ts_lfull = timed(
        lambda: simulate(Model.TMD, locked, duration=DURATION).settling().time_s, 5)
    t_lock, ts_lock = timed(lambda: simulated_settling_time(Model.TMD, locked).time_s, 5)

    print(f"first call (numba compile or cache load): {compile_s:.2f} s")
    print("free model, 1200 s at 500 Hz:")
    print(f"  solve_ivp DOP853 rtol 1e-9 : {t_base:8.3f} s   settling {ts_base:.4f} s")
    print(f"  cdpr-bench simulate        : {t_ours:8.3f} s   settling {ts_ours:.4f} s")
    print(f"  speed-up {t_base / t_ours:.0f}x (target >= 50x), "
          f"settling difference {abs(ts_base - ts_ours):.2e} s (target <= 0.01 s)")
    print("TMD, Table 1, 1200 s at 500 Hz:")
    print(f"  full run                   : {t_tmd:8.3f} s   settling {ts_tmd:.4f} s")
    print(f"  early stop                 : {t_early:8.3f} s   settling {ts_early:.4f} s")
    print(f"  speed-up {t_tmd / t_early:.1f}x over the full run (target >= 3x), "
          f"{t_base / t_early:.0f}x over the baseline")
    print("TMD, damper locked with its spring loaded (m_a = 0.1 kg, k_a = 14 N/m):")
    print(f"  full run                   : {t_lfull:8.3f} s   settling {ts_lfull:.4f} s")
    print(f"  early stop (locked damper) : {t_lock:8.3f} s   settling {ts_lock:.4f} s")
    print(f"  speed-up {t_lfull / t_lock:.1f}x over the full run")


if __name__ == "__main__":
    main()
