"""Static figures (PNG) for reports and the command line, drawn with matplotlib (Agg).

Displacements are shown in mm; everything passed in is SI.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from analysis import Settling

DETAIL_SECONDS = 3.5
MM = 1e3


@dataclass(frozen=True)
class DecayCurve:
    """One displacement record to draw: times (s), displacement (m) and its legend label."""

    t: np.ndarray
    z: np.ndarray
    label: str


def plot_decay(
    path: Path,
    curves: list[DecayCurve],
    settling: Settling,
    title: str,
) -> Path:
    """Draw decay curves with the settling band: whole record left, first 3.5 s right.

    Like the paper's Figures 9, 12 and 14. Returns ``path``.
    """
    fig, (full, detail) = plt.subplots(
        1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [2.2, 1]}, constrained_layout=True
    )
    for axis in (full, detail):
        for rank, curve in enumerate(curves):
            shown = curve.t <= DETAIL_SECONDS if axis is detail else slice(None)
            axis.plot(curve.t[shown], curve.z[shown] * MM, lw=0.8, label=curve.label,
                      zorder=len(curves) - rank + 2)  # the first curve (z1) on top
        for sign in (1, -1):
            axis.axhline(
                (settling.z_eq_m + sign * settling.threshold_m) * MM, color="0.35", lw=0.8, ls=":"
            )
        axis.set_xlabel("time (s)")
        axis.set_ylabel("displacement (mm)")
        axis.grid(alpha=0.3)
    if settling.settled:
        full.axvline(settling.time_s, color="C3", lw=1.0, ls="--")
        full.annotate(
            f"settled {settling.time_s:.2f} s",
            xy=(settling.time_s, settling.z_eq_m * MM),
            xytext=(6, 12), textcoords="offset points", color="C3",
        )
    full.set_title(f"{title}: band ±{settling.band:.0%} ({settling.threshold_m * MM:.2f} mm)")
    detail.set_title(f"first {DETAIL_SECONDS} s")
    full.legend(loc="upper right")
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
