"""Reproduce the simulated row of the paper's Table 2 and the sensitivities docs/physics.md quotes.

Run: ``.venv/bin/python examples/table2_comparison.py`` (about half a minute).
Nothing here is tuned: every line states which definition or parameter it changes.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from analysis import Friction, Model, Parameters, settling_time, simulate, simulated_settling_time

PAPER = {Model.FREE: 369.16, Model.TMD: 324.57, Model.ETMD: 292.15}
P = Parameters()


def free_model_ode45_defaults(p: Parameters) -> float:
    """The free model with RK45 at MATLAB ode45's default tolerances (rtol 1e-3, atol 1e-6)."""
    t_eval = np.arange(600_001) / 500.0

    def rhs(_t, y):
        z, v = y
        length = np.sqrt(p.l_o**2 + z * z)
        cable = z * (8 * p.f_pt + 4 * p.T_w + 8 * p.k_c * (length - p.l_o)) / length
        cable += 8 * p.b_c * z * z / length**2 * v + p.b_f * v
        return [v, -cable / p.m_e]

    sol = solve_ivp(rhs, (0, 1200), [0.03, 0.0], t_eval=t_eval, rtol=1e-3, atol=1e-6)
    return settling_time(sol.t, sol.y[0]).time_s


def row(label: str, values: dict[Model, float]) -> None:
    cells = " | ".join(f"{values[m]:.2f}" for m in Model)
    print(f"| {label} | {cells} |")


def main() -> None:
    print("| case | free (s) | TMD (s) | ETMD (s) |")
    print("|---|---|---|---|")
    row("paper, Table 2, simulated", PAPER)
    row("this project, band 5 %", {m: simulated_settling_time(m).time_s for m in Model})
    row("this project, band 2 %", {m: simulated_settling_time(m, band=0.02).time_s for m in Model})
    for v_eps in (1e-3, 1e-2):
        row(f"regularised tanh friction, v_eps = {v_eps:g} m/s, band 5 %", {
            m: simulate(m, friction=Friction.REGULARISED, friction_velocity=v_eps,
                        stop_band=0.05).settling().time_s for m in Model})
    print(f"free model, RK45 at ode45 default tolerances, band 5 %: "
          f"{free_model_ode45_defaults(P):.2f} s")
    section_43 = P.replace(b_a=0.105, mu=0.105)
    row("frictions read as b_a = mu = 0.105 (sec. 4.3), band 5 %",
        {m: simulated_settling_time(m, section_43).time_s for m in Model})
    print("sensitivity of the 5 % settling time to +1 % in one parameter (s):")
    base = {m: simulated_settling_time(m).time_s for m in Model}
    for name in ("m_e", "b_f", "b_c", "l_o", "f_pt", "T_w", "k_c", "mu", "b_a"):
        changed = P.replace(**{name: getattr(P, name) * 1.01})
        shifts = {m: simulated_settling_time(m, changed).time_s - base[m] for m in Model}
        print(f"  {name:5s} " + "  ".join(f"{m.value} {shifts[m]:+7.2f}" for m in Model))


if __name__ == "__main__":
    main()
