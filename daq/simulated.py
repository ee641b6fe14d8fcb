"""The simulated bench: a backend whose samples come from the analysis models.

It behaves like the real bench: an operator holds the end effector (and the damper mass) at the
release displacement with a little hand tremor and lets go; the decay after the release is the
nonlinear model's; lasers add noise, a zero offset and 0.002 mm quantisation; load cells read the
model's corner tensions plus noise. Blocks are paced in real time, at any speed factor, or as fast
as possible; faults happen on request. Reproducible with a seed. With a ``BenchTruth``
(``daq.variability``) one repetition's operator, friction, pretension and sensor drifts differ
from the nominal ones as drawn, and the device info carries that truth into the recording.

One bench per run: the repetitions of a run share a ``BenchMotion``, so what one repetition
leaves (an end effector swinging after a fault or an abort mid-decay, or still held after a
release timeout, which the operator lets go when the recording ends) is what the next one finds;
between them the decay goes on at the bench's speed (no time passes at ``max``). The operator
calms a moving bench by hand at the start of a repetition (``Operator.calm_s``), or, hands off,
leaves it to come to rest by itself (tens of minutes after a 30 mm release).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from analysis import Model, Parameters, Trajectory, cables, simulate
from daq.backend import Block, DeviceInfo
from daq.channels import ChannelKind, ChannelMap
from daq.errors import (
    DAQMX_DEVICE_NOT_AVAILABLE,
    DAQMX_READ_TIMEOUT,
    DAQMX_SAMPLES_NO_LONGER_AVAILABLE,
    BufferOverflowError,
    ConfigurationError,
    DaqTimeoutError,
    DeviceLostError,
)
from daq.variability import BenchTruth

REALTIME = 1.0
AS_FAST_AS_POSSIBLE = math.inf


def parse_speed(text: str) -> float:
    """``realtime`` -> 1, ``max`` -> inf, or a positive factor such as ``20``."""
    if text == "realtime":
        return REALTIME
    if text == "max":
        return AS_FAST_AS_POSSIBLE
    try:
        factor = float(text)
    except ValueError:
        raise ValueError(f"speed {text!r}: expected realtime, max or a positive factor") from None
    if not math.isfinite(factor) or factor <= 0.0:
        raise ValueError(f"speed {text!r}: expected realtime, max or a positive factor")
    return factor


class FaultKind(enum.Enum):
    DEVICE_LOST = "device_lost"
    """The chassis stops answering at the given time."""
    STALL = "stall"
    """The reader stalls at the given time for longer than the driver buffer holds."""
    LASER_RANGE = "laser_range"
    """The z1 laser loses its target at the given time and reads beyond its range."""
    NO_RELEASE = "no_release"
    """The operator never lets go; the given time is the release timeout of the run."""


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    at_s: float

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND@SECONDS``, e.g. ``device_lost@12.5``."""
        kind, sep, seconds = text.partition("@")
        kinds = ", ".join(k.value for k in FaultKind)
        try:
            fault_kind = FaultKind(kind)
        except ValueError:
            raise ValueError(f"fault {text!r}: unknown kind {kind!r} (known: {kinds})") from None
        try:
            at = float(seconds) if sep else math.nan
        except ValueError:
            at = math.nan
        if not math.isfinite(at) or at < 0.0:
            raise ValueError(f"fault {text!r}: expected KIND@SECONDS with SECONDS >= 0")
        return cls(fault_kind, at)


@dataclass(frozen=True)
class Operator:
    """What the simulated operator does: calm a moving bench, rest, displace (smooth ramp), hold
    with tremor, release; when the recording ends before the release, let go.

    With ``release_after_hold`` false the operator holds until ``SimulatedBench.release()`` (a
    person at the bench, or a GUI's Release button); until then the bench runs in real time
    whatever its speed, since a person cannot be sped up, and at its speed from the release on.
    """

    displacement_m: float = 0.03
    rest_s: float = 3.0
    """Time the bench stays still before the operator displaces it: the acquisition first judges
    it at rest and zeroes (``operator_rest_s``: the default 2 s window, 0.5 s zero, 0.5 s)."""
    ramp_s: float = 1.0
    hold_s: float = 2.0
    tremor_m: float = 2e-5
    release_after_hold: bool = True
    calm_s: float | None = 4.0
    """A bench found moving at the start is brought to rest by hand over this time (the motion
    fades smoothly to nothing, with the hand's tremor on it); None: hands off, the operator
    waits for it to come to rest by itself and does not displace it while it moves."""

    @property
    def release_s(self) -> float:
        """When the operator lets go, s from the start of a still bench (rest, ramp, hold)."""
        return self.rest_s + self.ramp_s + self.hold_s


def operator_rest_s(at_rest_window_s: float) -> float:
    """The simulated operator's rest for an at-rest window: the window, the 0.5 s zero after it
    and 0.5 s to read the display's instruction to displace."""
    return at_rest_window_s + 1.0


STILL_M = 1e-6
"""A bench whose true motion stays within this over a second is still (half the lasers'
resolution); any larger motion the operator calms (or, hands off, waits out)."""
EXTEND_S = 600.0
"""A swing that outlasts its simulation is simulated on by this much at a time."""
MAX_SWING_S = 3600.0
"""A swing this old is taken as rest: from 30 mm the free decay is then within a few µm, and
simulating it on for a bench left alone for hours would cost more than it shows."""


class _Swing:
    """The free motion of the bench from some state on (the model's decay), sampled at the
    acquisition rate, simulated further on demand; samples before the earliest one asked for
    are dropped (time only goes forward)."""

    def __init__(self, model: Model, parameters: Parameters, rate: float, z1: np.ndarray,
                 v1: np.ndarray, z2: np.ndarray, v2: np.ndarray):
        self.model, self.parameters, self.rate = model, parameters, rate
        self._z1, self._v1, self._z2, self._v2 = z1, v1, z2, v2
        self._base = 0
        """The swing's sample held at ``_z1[0]``."""

    @classmethod
    def of(cls, trajectory: Trajectory) -> _Swing:
        z2 = trajectory.z2 if trajectory.z2 is not None else trajectory.z1
        v2 = trajectory.v2 if trajectory.v2 is not None else trajectory.v1
        return cls(trajectory.model, trajectory.parameters, trajectory.rate, trajectory.z1,
                   trajectory.v1, z2, v2)

    @classmethod
    def from_state(cls, model: Model, parameters: Parameters, rate: float,
                   state: tuple[float, float, float, float]) -> _Swing:
        z1, v1, z2, v2 = state
        return cls.of(simulate(model, parameters, z1_0=z1, z2_0=z2, v1_0=v1, v2_0=v2,
                               duration=EXTEND_S, rate=rate))

    def sample(self, index: np.ndarray) -> tuple[np.ndarray, ...]:
        """z1, v1, z2, v2 at the swing's samples ``index`` (none before an earlier call's)."""
        if not index.size:
            return tuple(np.zeros(0) for _ in range(4))
        drop = int(index.min()) - self._base
        if drop > 0:
            self._z1, self._v1, self._z2, self._v2 = (
                a[drop:] for a in (self._z1, self._v1, self._z2, self._v2))
            self._base += drop
        while int(index.max()) - self._base >= self._z1.size:
            more = _Swing.from_state(self.model, self.parameters, self.rate, self._last())
            self._z1, self._v1, self._z2, self._v2 = (
                np.concatenate([a, b[1:]]) for a, b in zip(
                    (self._z1, self._v1, self._z2, self._v2),
                    (more._z1, more._v1, more._z2, more._v2), strict=True))
        i = index - self._base
        return self._z1[i], self._v1[i], self._z2[i], self._v2[i]

    def state(self, i: int) -> tuple[float, float, float, float]:
        """z1, v1, z2, v2 at the swing's sample ``i``."""
        return tuple(float(a[0]) for a in self.sample(np.array([i])))

    def _last(self) -> tuple[float, float, float, float]:
        return (float(self._z1[-1]), float(self._v1[-1]), float(self._z2[-1]),
                float(self._v2[-1]))

    def still(self, first: int, n: int) -> bool:
        z1, _, z2, _ = self.sample(np.arange(first, first + n))
        return bool(max(np.max(np.abs(z1)), np.max(np.abs(z2))) < STILL_M)


class BenchMotion:
    """What the end effector (and the damper mass) do between the acquisitions of one run:
    each repetition's ``SimulatedBench`` takes it when it opens and leaves it when it closes."""

    def __init__(self) -> None:
        self.swing: _Swing | None = None
        """None: at rest."""
        self.offset = 0
        """The swing's sample at the end of the last acquisition."""
        self.left_at = 0.0
        """The bench's clock then (s)."""

    def take(self, rate: float, speed: float, now: float) -> tuple[_Swing | None, int]:
        """The swing (None: at rest) and its sample at ``now``: the decay went on at ``speed``
        since the last acquisition ended (no time passes at AS_FAST_AS_POSSIBLE)."""
        if self.swing is None:
            return None, 0
        elapsed = 0.0 if math.isinf(speed) else (now - self.left_at) * speed
        at = self.offset + math.floor(elapsed * rate)
        if at >= MAX_SWING_S * rate:
            return None, 0
        return self.swing, at

    def leave(self, swing: _Swing | None, offset: int, now: float) -> None:
        self.swing, self.offset, self.left_at = swing, offset, now


@dataclass(frozen=True)
class Sensors:
    """Imperfections of the simulated sensors (SI). Resolutions come from the channel map."""

    laser_noise_m: float = 2e-6
    laser_zero_offsets_m: tuple[float, float] = (3e-5, -2e-5)
    load_cell_noise_n: float = 0.01


TREMOR_HZ = (5.3, 7.9, 11.2)


class SimulatedBench:
    """Backend driven by the models of ``analysis`` (see module docstring)."""

    def __init__(
        self,
        model: Model,
        parameters: Parameters | None = None,
        *,
        operator: Operator | None = None,
        sensors: Sensors | None = None,
        faults: Sequence[Fault] = (),
        speed: float = REALTIME,
        block_size: int = 50,
        buffer_s: float = 10.0,
        decay_s: float = 1800.0,
        seed: int | None = None,
        truth: BenchTruth | None = None,
        motion: BenchMotion | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not speed > 0.0:
            raise ConfigurationError(f"speed {speed!r}: must be > 0")
        if block_size < 1:
            raise ConfigurationError(f"block_size {block_size!r}: must be >= 1")
        self.model = model
        self.parameters = parameters if parameters is not None else Parameters()
        self.operator = operator if operator is not None else Operator()
        if truth is not None:  # this repetition's operator, friction, pretension and drifts
            self.parameters = truth.apply(self.parameters)
            self.operator = dataclasses.replace(
                self.operator, displacement_m=truth.release_displacement_m, hold_s=truth.hold_s)
        self.truth = truth
        self.sensors = sensors if sensors is not None else Sensors()
        self.faults = tuple(faults)
        self.speed = speed
        self.block_size = block_size
        self.buffer_s = buffer_s
        self.decay_s = decay_s
        self.seed = seed
        self._clock = clock
        self._sleep = sleep
        self._rng = np.random.default_rng(seed)
        phases = self._rng.uniform(0.0, 2 * np.pi, size=len(TREMOR_HZ))
        self._tremor_phases = phases
        self._channels: ChannelMap | None = None
        self._started_at: float | None = None
        self._pace_origin = (0.0, 0)  # (clock, samples acquired) where the current pace began
        self._next = 0
        self._lag = 0  # samples the hardware ran ahead because of an injected stall
        self._release_lock = threading.Lock()
        self._release_index: int | None = None
        self._trajectory: Trajectory | None = None
        self._stalled = False
        self.motion = motion if motion is not None else BenchMotion()
        """Shared by the repetitions of one run (a fresh one: the bench starts at rest)."""
        self._swing: _Swing | None = None
        self._swing_from = 0
        """The swing's sample at this acquisition's sample 0."""
        self._still: int | None = 0
        """The sample from which the bench is still (after the operator's calming); None: it
        moves on, the operator keeps his hands off."""
        self._calm_end = 0
        self._started = False

    # -- Backend interface ----------------------------------------------------------------------

    def open(self, channels: ChannelMap) -> DeviceInfo:
        if "z2" in channels and not self.model.has_damper:
            raise ConfigurationError(
                f"model {self.model.value!r} has no damper mass: remove channel z2 from the map"
            )
        self._channels = channels
        self.rate = channels.rate_hz
        # The driver buffer holds buffer_s of wall-clock time at the bench's pace.
        pace = 1.0 if math.isinf(self.speed) else self.speed
        self._capacity = int(self.buffer_s * self.rate * pace)
        simulate(self.model, self.parameters, duration=0.01)  # compile / load the kernel now
        self._find_the_bench()
        if self.truth is not None and self.operator.release_after_hold and not self._moves_on:
            r = self._scripted_release_index()
            z = float(self._held_position(np.array([r / self.rate]))[0])
            self.truth = self.truth.with_release(r, z, z if self.model.has_damper else math.nan)
        devices = {}
        for spec in channels.channels:
            product = "PXIe-6363" if spec.kind is ChannelKind.LASER else "PXIe-4330"
            devices[spec.device] = f"{product} (simulated)"
        return DeviceInfo(
            backend="simulated",
            devices=devices,
            synchronisation="simulated bench: all channels on one sample clock",
            details={
                "model": self.model.value,
                "seed": "none" if self.seed is None else str(self.seed),
                "speed": "max" if math.isinf(self.speed) else f"{self.speed:g}",
                "faults": ",".join(f"{f.kind.value}@{f.at_s:g}" for f in self.faults) or "none",
                "variability": "none" if self.truth is None else self.truth.variability.name,
            },
            truth=self.truth,
        )

    def start(self) -> None:
        if self._channels is None:
            raise ConfigurationError("start() before open()")
        self._next = 0
        self._started = True
        if self.operator.release_after_hold:  # the decay is known in advance: compute it now
            self._release_if_due(self._scripted_release_index() + 1)
        self._started_at = self._clock()
        self._pace_origin = (self._started_at, 0)

    def read(self, timeout: float) -> Block:
        if self._channels is None or self._started_at is None:
            raise ConfigurationError("read() before start()")
        first = self._next
        n = self.block_size
        lost_at = self._fault_index(FaultKind.DEVICE_LOST)
        if lost_at is not None:
            if first >= lost_at:
                raise DeviceLostError(
                    "device PXI1Slot2 cannot be accessed: it was removed or lost power (simulated)",
                    code=DAQMX_DEVICE_NOT_AVAILABLE, sample_index=first,
                )
            n = min(n, lost_at - first)
        stall_at = self._fault_index(FaultKind.STALL)
        if stall_at is not None and not self._stalled:
            if first >= stall_at:
                self._stalled = True
                self._lag += self._capacity + self.block_size
            else:
                n = min(n, stall_at - first)
        self._wait_for(first + n, timeout)
        if self._acquired() - first > self._capacity:
            raise BufferOverflowError(
                "samples were overwritten before they were read: the reader fell more than "
                f"{self.buffer_s:g} s behind (simulated)",
                code=DAQMX_SAMPLES_NO_LONGER_AVAILABLE, sample_index=first,
            )
        self._next = first + n
        return Block(first, self._samples(first, first + n))

    def stop(self) -> None:
        self._started_at = None

    def close(self) -> None:
        """Close, leaving the bench's motion to the next repetition (``BenchMotion``)."""
        self._started_at = None
        if self._started:
            self._started = False
            self._leave_the_bench()
        self._channels = None

    # -- the operator -----------------------------------------------------------------------

    def release(self) -> None:
        """The operator lets go now (for ``release_after_hold = False``)."""
        with self._release_lock:
            if self._release_index is None and not self._never_releases:
                if self._started_at is not None:  # from now on at the bench's own speed
                    self._pace_origin = (self._clock(), self._acquired() - self._lag)
                self._release_index = max(self._next, self._earliest_release_index())

    @property
    def release_index(self) -> int | None:
        """Index of the first sample of the free decay (known from the start when scripted)."""
        return self._release_index

    # -- internals --------------------------------------------------------------------------

    @property
    def _never_releases(self) -> bool:
        return self._moves_on or any(f.kind is FaultKind.NO_RELEASE for f in self.faults)

    @property
    def _moves_on(self) -> bool:
        """The bench moves and the operator keeps his hands off: he never displaces it."""
        return self._still is None

    def _find_the_bench(self) -> None:
        """Take the motion the previous repetition left: a swing the operator calms (or waits
        out, hands off), or a bench at rest."""
        swing, at = self.motion.take(self.rate, self.speed, self._clock())
        self._swing, self._swing_from, self._still, self._calm_end = None, 0, 0, 0
        if swing is None or swing.rate != self.rate or swing.still(at, round(self.rate)):
            return
        self._swing, self._swing_from = swing, at
        calm = self.operator.calm_s
        self._still = None if calm is None else math.ceil(calm * self.rate)
        self._calm_end = 0 if calm is None else self._still

    def _leave_the_bench(self) -> None:
        """Hand the motion at the last sample read to the next repetition: the free decay goes
        on; an end effector held (or being calmed) is let go where it is."""
        end = self._next
        r = self._release_index
        if r is not None and r < end and self._trajectory is not None:
            swing, offset = _Swing.of(self._trajectory), end - r
        elif self._moves_on:
            swing, offset = self._swing, self._swing_from + end
        else:
            state = self._true_state(end)
            still = max(abs(state[0]), abs(state[2])) < STILL_M
            swing = None if still else _Swing.from_state(self.model, self.parameters,
                                                          self.rate, state)
            offset = 0
        self.motion.leave(swing, offset, self._clock())

    def _true_state(self, i: int) -> tuple[float, float, float, float]:
        """z1, v1, z2, v2 at sample ``i`` before any release: the hand's position (at rest in
        the hand), or the swing as the calming hand has damped it so far."""
        if self._swing is not None and (self._moves_on or i < self._calm_end):
            z1, v1, z2, v2 = self._swing.state(self._swing_from + i)
            fade = 1.0 if self._moves_on else float(self._fade(np.array([i]))[0])
            return z1 * fade, v1 * fade, z2 * fade, v2 * fade
        z = float(self._held_position(np.array([i / self.rate]))[0])
        return z, 0.0, z, 0.0

    def _fade(self, index: np.ndarray) -> np.ndarray:
        """What is left of the swing under the calming hand: 1 down to 0 over ``calm_s``."""
        if self._moves_on:
            return np.ones(index.shape)
        x = np.clip(index / max(self._calm_end, 1), 0.0, 1.0)
        return 0.5 * (1.0 + np.cos(np.pi * x))

    def _fault_index(self, kind: FaultKind) -> int | None:
        times = [f.at_s for f in self.faults if f.kind is kind]
        return math.ceil(min(times) * self.rate) if times else None

    @property
    def _still_s(self) -> float:
        return (self._still or 0) / self.rate

    def _earliest_release_index(self) -> int:
        o = self.operator
        return math.ceil((self._still_s + o.rest_s + o.ramp_s) * self.rate)

    def _scripted_release_index(self) -> int:
        return math.ceil((self._still_s + self.operator.release_s) * self.rate)

    @property
    def _pace(self) -> float:
        """Current speed: real time while a person holds the end effector, else ``speed``."""
        waiting = not self.operator.release_after_hold and self._release_index is None
        return REALTIME if waiting else self.speed

    def _acquired(self) -> int:
        """Samples the (simulated) hardware has acquired by now."""
        pace = self._pace
        if math.isinf(pace):
            return self._next + self.block_size + self._lag
        since, acquired = self._pace_origin
        elapsed = (self._clock() - since) * pace
        return acquired + math.floor(elapsed * self.rate + 1e-6) + self._lag

    def _wait_for(self, needed: int, timeout: float) -> None:
        missing = needed - self._acquired()
        if missing <= 0:
            return
        wait = missing / (self.rate * self._pace)
        if wait > timeout:
            self._sleep(timeout)
            raise DaqTimeoutError(
                f"no samples within {timeout:g} s (simulated)", code=DAQMX_READ_TIMEOUT,
                sample_index=self._next,
            )
        self._sleep(wait)

    def _held_position(self, t: np.ndarray) -> np.ndarray:
        """The hand's part of the position: the ramp and the hold from a still bench on, and
        the tremor while it holds or calms a swing (nothing while hands off)."""
        o = self.operator
        if self._moves_on:
            return np.zeros_like(t)
        still = self._still_s
        ramp = np.clip((t - still - o.rest_s) / o.ramp_s, 0.0, 1.0)
        position = o.displacement_m * 0.5 * (1.0 - np.cos(np.pi * ramp))
        phases = zip(TREMOR_HZ, self._tremor_phases, strict=True)
        tremor = sum(np.sin(2 * np.pi * f * t + p) for f, p in phases)
        hand = (t >= still + o.rest_s + o.ramp_s) | (t < self._calm_end / self.rate)
        return position + np.where(hand, o.tremor_m / math.sqrt(len(TREMOR_HZ)) * tremor, 0.0)

    def _release_if_due(self, end: int) -> None:
        with self._release_lock:
            if (self._release_index is None and self.operator.release_after_hold
                    and not self._never_releases):
                due = self._scripted_release_index()
                if due < end:
                    self._release_index = due
        if self._release_index is not None and self._trajectory is None:
            z0 = float(self._held_position(np.array([self._release_index / self.rate]))[0])
            self._trajectory = simulate(
                self.model, self.parameters, z1_0=z0, z2_0=z0, duration=self.decay_s,
                rate=self.rate,
            )

    def _motion(self, first: int, end: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True z1, v1 and z2 of samples [first, end)."""
        self._release_if_due(end)
        index = np.arange(first, end)
        z1 = self._held_position(index / self.rate)
        v1 = np.zeros_like(z1)
        z2 = z1.copy()
        if self._swing is not None:  # what is left of the previous repetition's motion
            moving = index if self._moves_on else index[index < self._calm_end]
            if moving.size:
                sz1, sv1, sz2, _ = self._swing.sample(self._swing_from + moving)
                fade = self._fade(moving)
                n = moving.size
                z1[:n] += sz1 * fade
                v1[:n] += sv1 * fade
                z2[:n] += sz2 * fade
        r = self._release_index
        if r is not None and end > r:
            traj = self._trajectory
            assert traj is not None
            after = index >= r
            k = np.minimum(index[after] - r, traj.t.size - 1)
            z1[after] = traj.z1[k]
            v1[after] = traj.v1[k]
            z2[after] = traj.z2[k] if traj.z2 is not None else traj.z1[k]
        return z1, v1, z2

    def _samples(self, first: int, end: int) -> np.ndarray:
        assert self._channels is not None
        z1, v1, z2 = self._motion(first, end)
        p = self.parameters
        tensions = cables.corner_tensions(z1, v1, p.k_c, p.b_c, p.T_w, p.l_o, p.f_pt)
        out = np.empty((len(self._channels.channels), end - first))
        range_lost = self._fault_index(FaultKind.LASER_RANGE)
        s = self.sensors
        t = np.arange(first, end) / self.rate
        laser_drift = self.truth.laser_drift_m_per_s if self.truth else (0.0, 0.0)
        cell_drift = self.truth.load_cell_drift_n_per_s if self.truth else (0.0,) * 4
        for row, spec in enumerate(self._channels.channels):
            if spec.kind is ChannelKind.LASER:
                laser = 0 if spec.name == "z1" else 1
                true_z = z1 if laser == 0 else z2
                value = true_z + s.laser_zero_offsets_m[laser] + laser_drift[laser] * t
                value = value + self._rng.normal(0.0, s.laser_noise_m, value.size)
                if spec.name == "z1" and range_lost is not None:
                    value = np.where(np.arange(first, end) >= range_lost,
                                     spec.maximum + 0.01, value)
            else:
                corner = int(spec.name.rsplit("_", 1)[1]) - 1
                value = (tensions[corner] + cell_drift[corner] * t
                         + self._rng.normal(0.0, s.load_cell_noise_n, end - first))
            out[row] = np.round(value / spec.resolution) * spec.resolution
        return out
