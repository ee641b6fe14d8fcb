"""Is the bench at rest? The judgement the acquisition makes before it zeroes the lasers.

Over a sliding window of ``window_s`` of raw samples (before any zero) every laser's standard
deviation and drift (the slope of a straight line fitted by least squares) and every load cell's
standard deviation must lie within their limits. The window slides sample by sample, so the
moment the bench is found at rest does not depend on how the backend cuts its blocks. The
defaults come from the sensors (docs/protocols.md, "[at_rest]"): at rest the lasers read 2 µm
of noise quantised to 2 µm (a standard deviation of 2.1 µm), the load cells 0.01 N.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from daq.channels import ChannelKind, ChannelMap

BOUNDS: dict[str, tuple[float, float]] = {
    "window_s": (1.0, 30.0),
    "max_sd_m": (3e-6, 1e-3),
    "max_drift_m_per_s": (1e-6, 1e-3),
    "max_tension_sd_n": (0.02, 5.0),
    "max_wait_s": (1.0, 3600.0),
}
"""Inclusive bounds of each limit. The lower ones keep a limit above what the sensors read at
rest (a laser's 2.1 µm SD, the 0.3 µm/s SD of the drift fitted over the shortest window, a load
cell's 0.01 N), so that a bench at rest can pass; ``max_wait_s`` is also at least ``window_s``."""


@dataclass(frozen=True)
class AtRestLimits:
    """When the bench counts as at rest (SI), and how long to wait for it."""

    window_s: float = 2.0
    """The judged window: about four swings of the end effector (period about 0.45 s)."""
    max_sd_m: float = 5e-6
    """Largest standard deviation of z1 and z2 over the window."""
    max_drift_m_per_s: float = 1e-6
    """Largest |slope| of z1 and z2 over the window."""
    max_tension_sd_n: float = 0.05
    """Largest standard deviation of each load cell over the window."""
    max_wait_s: float | None = 120.0
    """From the start of the acquisition; None: wait until at rest or stopped (a display
    where an operator watches the reason and can abort)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.name == "max_wait_s":
                continue
            low, high = BOUNDS[f.name]
            if not (isinstance(value, float | int) and math.isfinite(value)
                    and low <= value <= high):
                raise ValueError(f"at-rest limit {f.name} = {value!r}: must be in "
                                 f"[{low:g}, {high:g}]")
        if self.max_wait_s is not None and self.max_wait_s < self.window_s:
            raise ValueError(f"at-rest limit max_wait_s = {self.max_wait_s:g}: shorter than "
                             f"window_s = {self.window_s:g}, no window could ever be judged")

    def as_dict(self) -> dict[str, float | None]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Unsteadiness:
    """One signal beyond its limit over the judged window."""

    channel: str
    measure: str
    """``SD`` or ``drift``."""
    value: float
    limit: float
    """SI: m, m/s or N."""

    def describe(self) -> str:
        """e.g. ``z1 SD 14.2 µm (at most 5 µm)``."""
        if self.measure == "drift":
            return (f"{self.channel} drift {self.value * 1e6:+.2f} µm/s (at most "
                    f"{self.limit * 1e6:g} µm/s)")
        if self.channel.startswith("tension"):
            return f"{self.channel} SD {self.value:.3f} N (at most {self.limit:g} N)"
        return f"{self.channel} SD {self.value * 1e6:.1f} µm (at most {self.limit * 1e6:g} µm)"


@dataclass(frozen=True)
class RestCheck:
    """The latest judgement while the acquisition waits for the bench to come to rest."""

    judged_s: float
    """How much of the window the samples so far fill (``window_s`` once full)."""
    window_s: float
    waited_s: float
    """Acquisition time since the start, s."""
    max_wait_s: float | None
    unsteady: tuple[Unsteadiness, ...]
    """Every signal beyond its limit over the latest window, the farthest (value / limit)
    first; empty when at rest or while the window fills."""

    @property
    def window_full(self) -> bool:
        return self.judged_s >= self.window_s

    @property
    def at_rest(self) -> bool:
        return self.window_full and not self.unsteady

    def describe(self) -> str:
        """Why the acquisition waits, in a display's words."""
        if not self.window_full:
            return f"judging the bench at rest ({self.judged_s:.1f} s of {self.window_s:g} s)"
        if not self.unsteady:
            return "at rest"
        bound = ("" if self.max_wait_s is None
                 else f" of at most {self.max_wait_s:g} s")
        return f"not at rest: {self.reasons()} (waited {self.waited_s:.0f} s{bound})"

    def reasons(self, most: int = 3) -> str:
        """The ``most`` farthest signals beyond their limits, and how many more there are."""
        said = "; ".join(u.describe() for u in self.unsteady[:most])
        more = len(self.unsteady) - most
        return said + (f"; {more} more" if more > 0 else "")


class RestJudge:
    """The sliding-window judgement, fed block by block with raw samples from sample 0."""

    def __init__(self, channels: ChannelMap, limits: AtRestLimits):
        self.limits = limits
        self.rate = channels.rate_hz
        self.window = max(2, round(limits.window_s * self.rate))
        rows, names, kinds = [], [], []
        for row, spec in enumerate(channels.channels):
            if spec.kind in (ChannelKind.LASER, ChannelKind.LOAD_CELL):
                rows.append(row)
                names.append(spec.name)
                kinds.append(spec.kind)
        self._rows = np.array(rows, dtype=int)
        self._names = tuple(names)
        laser = np.array([k is ChannelKind.LASER for k in kinds])
        self._laser = laser
        self._max_sd = np.where(laser, limits.max_sd_m, limits.max_tension_sd_n)
        self._buffer = np.zeros((len(rows), 0))
        self._origin = 0
        """Absolute index of the buffer's first column."""
        self._end = 0
        self._latest: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        """The windows the latest block completed: their ends, SDs and drifts."""

    def feed(self, first: int, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add the samples ``first...`` (every channel, raw). Returns the windows this block
        completes: their ends ``e`` (exclusive: the window is ``[e - window, e)``), consecutive,
        and whether each is at rest."""
        if first != self._end:
            raise ValueError(f"samples from {first}, expected {self._end}")
        self._buffer = np.concatenate([self._buffer, data[self._rows]], axis=1)
        self._end = first + data.shape[1]
        sd, drift = self._windows()
        ends = self._origin + self.window + np.arange(sd.shape[1])
        calm = ((sd <= self._max_sd[:, None])
                & (~self._laser[:, None]
                   | (np.abs(drift) <= self.limits.max_drift_m_per_s))).all(axis=0)
        keep = self.window - 1
        if self._buffer.shape[1] > keep:
            self._origin += self._buffer.shape[1] - keep
            self._buffer = self._buffer[:, -keep:]
        if ends.size:
            self._latest = (ends, sd, drift)
        return ends, calm

    def check(self, *, waited_s: float, at: int | None = None) -> RestCheck:
        """The judgement of the window ending at ``at`` (one the latest block completed;
        default: the newest), for progress reports and messages."""
        judged = min(self._end, self.window) / self.rate
        unsteady: list[Unsteadiness] = []
        window = self._window_at(at)
        if window is not None:
            sd, drift = window
            for name, laser, s, d, limit in zip(self._names, self._laser, sd, drift,
                                                self._max_sd, strict=True):
                if s > limit:
                    unsteady.append(Unsteadiness(name, "SD", float(s), float(limit)))
                if laser and abs(d) > self.limits.max_drift_m_per_s:
                    unsteady.append(Unsteadiness(name, "drift", float(d),
                                                 self.limits.max_drift_m_per_s))
        unsteady.sort(key=lambda u: -abs(u.value) / u.limit)
        return RestCheck(judged, self.limits.window_s, waited_s, self.limits.max_wait_s,
                         tuple(unsteady))

    def summary(self, *, at: int | None = None) -> str:
        """The lasers' SD and drift and the load cells' largest SD over the window ending at
        ``at`` (as ``check``), in one line for the recording's event."""
        window = self._window_at(at)
        if window is None:
            return ""
        sd, drift = window
        parts = [f"{n} SD {s * 1e6:.1f} µm, drift {d * 1e6:+.2f} µm/s"
                 for n, laser, s, d in zip(self._names, self._laser, sd, drift, strict=True)
                 if laser]
        cells = sd[~self._laser]
        if cells.size:
            parts.append(f"load cells SD at most {cells.max():.3f} N")
        return "; ".join(parts)

    def _window_at(self, at: int | None) -> tuple[np.ndarray, np.ndarray] | None:
        if self._latest is None:
            return None
        ends, sd, drift = self._latest
        j = ends.size - 1 if at is None else int(np.clip(at - ends[0], 0, ends.size - 1))
        return sd[:, j], drift[:, j]

    def _windows(self) -> tuple[np.ndarray, np.ndarray]:
        """Sample SD and least-squares slope (per s) of every full window in the buffer, shape
        (signals, windows); window j ends (exclusive) at ``origin + window + j``."""
        y = self._buffer
        w = self.window
        n = y.shape[1] - w + 1
        if n <= 0:
            empty = np.zeros((y.shape[0], 0))
            return empty, empty
        y = y - y[:, :1]  # small numbers: the running sums below keep their precision
        u = np.arange(y.shape[1], dtype=float)
        zero = np.zeros((y.shape[0], 1))
        c1 = np.concatenate([zero, np.cumsum(y, axis=1)], axis=1)
        c2 = np.concatenate([zero, np.cumsum(y * y, axis=1)], axis=1)
        cu = np.concatenate([zero, np.cumsum(y * u, axis=1)], axis=1)
        total = c1[:, w:w + n] - c1[:, :n]
        squares = c2[:, w:w + n] - c2[:, :n]
        start = np.arange(n, dtype=float)
        # sum over the window of (u - start) * y, u - start = 0 .. w - 1
        weighted = cu[:, w:w + n] - cu[:, :n] - start * total
        mean = total / w
        variance = np.maximum(squares / w - mean * mean, 0.0) * w / (w - 1)
        su = w * (w - 1) / 2.0
        suu = (w - 1) * w * (2 * w - 1) / 6.0
        slope = (w * weighted - su * total) / (w * suu - su * su)
        return np.sqrt(variance), slope * self.rate
