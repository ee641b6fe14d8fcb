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
from app.outputs import create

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
    return _save(fig, path, dpi=110)


def _save(fig, path: Path, dpi: int) -> Path:
    """Write ``fig`` to a new file (format from the extension, never overwriting) and close it."""
    path = Path(path)
    try:
        with create(path) as f:
            fig.savefig(f, format=path.suffix.lstrip(".").lower(), dpi=dpi)
    finally:
        plt.close(fig)
    return path


def bounds(t: np.ndarray, z: np.ndarray, bins: int = 3000) -> tuple[np.ndarray, ...]:
    """(bin start times, min per bin, max per bin) of a long record."""
    bins = max(1, min(bins, z.size))
    edges = np.linspace(0, z.size, bins + 1).astype(int)[:-1]
    return t[edges], np.minimum.reduceat(z, edges), np.maximum.reduceat(z, edges)


def envelope(t: np.ndarray, z: np.ndarray, bins: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """Min/max per bin, interleaved: draws like the full curve with a few thousand points."""
    if z.size <= 2 * bins:
        return t, z
    tb, lo, hi = bounds(t, z, bins)
    zz = np.empty(2 * tb.size)
    zz[0::2], zz[1::2] = lo, hi
    return np.repeat(tb, 2), zz


@dataclass(frozen=True)
class RepetitionCurves:
    """One recorded decay beside its simulation (t from the release, z about equilibrium, m)."""

    label: str
    t: np.ndarray
    z1: np.ndarray
    z2: np.ndarray | None
    simulated_z1: np.ndarray | None
    band_m: float


def plot_repetitions(path: Path, title: str, rows: list[RepetitionCurves]) -> Path:
    """One row per repetition: measured z1 (z2) with the simulation dashed, whole record and
    the first 3.5 s (like the paper's Figures 12 and 14)."""
    fig, axes = plt.subplots(len(rows), 2, figsize=(12, 2.6 * len(rows) + 0.6), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1]}, constrained_layout=True)
    for (full, detail), row in zip(axes, rows, strict=True):
        detail_part = row.t <= DETAIL_SECONDS

        def first_seconds(t, z, part=detail_part):
            return t[part[: t.size]], z[part[: t.size]]

        for axis in (full, detail):
            pick = first_seconds if axis is detail else envelope
            if row.z2 is not None:
                axis.plot(*pick(row.t, row.z2 * MM), lw=0.6, color="C1", label="z2 measured")
            axis.plot(*pick(row.t, row.z1 * MM), lw=0.6, color="C0", label="z1 measured")
            if row.simulated_z1 is not None:
                n = min(row.t.size, row.simulated_z1.size)
                t, z = row.t[:n], row.simulated_z1[:n] * MM
                if axis is detail:
                    axis.plot(*first_seconds(t, z), lw=0.8, ls="--", color="k",
                              label="z1 simulated")
                else:  # the simulated envelope as two lines over the measured band
                    tb, lo, hi = bounds(t, z, 600)
                    axis.plot(tb, hi, lw=0.8, color="k", label="z1 simulated (envelope)")
                    axis.plot(tb, lo, lw=0.8, color="k")
            for sign in (1, -1):
                axis.axhline(sign * row.band_m * MM, color="0.4", lw=0.7, ls=":")
            axis.grid(alpha=0.3)
            axis.set_ylabel("displacement (mm)")
        full.set_title(row.label, loc="left", fontsize=10)
    axes[-1][0].set_xlabel("time after release (s)")
    axes[-1][1].set_xlabel("time after release (s)")
    axes[0][0].legend(loc="upper right", fontsize=8)
    axes[0][1].set_title(f"first {DETAIL_SECONDS} s", fontsize=10)
    fig.suptitle(title)
    return _save(fig, path, dpi=100)


def plot_settling_comparison(path: Path, names: list[str], simulated: list[float | None],
                             measured: list[list[float | None]]) -> Path:
    """Settling times per configuration: simulated bar and one bar per test (paper Figure 15)."""
    fig, axis = plt.subplots(figsize=(1.6 + 1.8 * len(names), 4), constrained_layout=True)
    width = 0.8 / (1 + max((len(m) for m in measured), default=0))
    for i in range(len(names)):
        values = [simulated[i], *measured[i]]
        for j, value in enumerate(values):
            if value is None:
                continue
            colour = "0.3" if j == 0 else f"C{j - 1}"
            axis.bar(i + (j - (len(values) - 1) / 2) * width, value, width * 0.9, color=colour,
                     label=("simulated" if j == 0 else f"test {j}") if i == 0 else None)
    axis.set_xticks(range(len(names)), names)
    axis.set_ylabel("settling time (s)")
    axis.grid(axis="y", alpha=0.3)
    if axis.get_legend_handles_labels()[0]:  # nothing settled: nothing to label
        axis.legend(fontsize=8)
    axis.set_title("settling times")
    return _save(fig, path, dpi=100)


def plot_decay_character(path: Path, title: str, measured_envelope, simulated_envelope,
                         measured_backbone, simulated_backbone) -> Path:
    """Amplitude envelope against time (log scale) and the backbone (frequency against
    amplitude), measured beside simulated."""
    fig, (env, bone) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    env.semilogy(measured_envelope.t, measured_envelope.amplitude * MM, ".", ms=1.5,
                 label="measured")
    env.semilogy(simulated_envelope.t, simulated_envelope.amplitude * MM, lw=0.8, color="k",
                 label="simulated")
    env.set_xlabel("time after release (s)")
    env.set_ylabel("amplitude (mm)")
    bone.plot(measured_backbone.amplitude * MM, measured_backbone.frequency, ".", ms=2,
              label="measured")
    bone.plot(simulated_backbone.amplitude * MM, simulated_backbone.frequency, lw=0.8,
              color="k", label="simulated")
    bone.set_xscale("log")
    bone.set_xlabel("amplitude (mm)")
    bone.set_ylabel("frequency (Hz)")
    for axis in (env, bone):
        axis.grid(alpha=0.3, which="both")
        if axis.get_legend_handles_labels()[0]:
            axis.legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path, dpi=100)
