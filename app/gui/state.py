"""The window's run state and which controls each state enables (no Qt)."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class RunState(enum.Enum):
    IDLE = "idle"
    """No backend connected."""
    CONNECTED = "connected"
    """The idle monitor reads the bench; nothing is recorded."""
    ARMED = "armed"
    """A run started: zeroing, waiting for the displacement, holding before the release."""
    RECORDING = "recording"
    """Released: the free decay is being recorded."""
    ANALYSING = "analysing"
    DONE = "done"
    ABORTED = "aborted"
    FAILED = "failed"

    @property
    def running(self) -> bool:
        return self in (RunState.ARMED, RunState.RECORDING, RunState.ANALYSING)

    @property
    def connected(self) -> bool:
        return self is not RunState.IDLE


@dataclass(frozen=True)
class Controls:
    """Which controls are enabled."""

    choose_work: bool
    connect: bool
    disconnect: bool
    zero: bool
    calibrate: bool
    start: bool
    release: bool
    abort: bool
    open_recording: bool


def controls(state: RunState, *, manual_release: bool, holding: bool,
             protocol_ok: bool) -> Controls:
    """The enabled controls in ``state``; ``holding``: the end effector is displaced and held
    (the Release button's moment), ``protocol_ok``: the chosen work is valid."""
    idle_connected = state.connected and not state.running
    return Controls(
        choose_work=not state.running,
        connect=state is RunState.IDLE,
        disconnect=idle_connected,
        zero=idle_connected,
        calibrate=idle_connected,
        start=idle_connected and protocol_ok,
        release=state is RunState.ARMED and manual_release and holding,
        abort=state.running,
        open_recording=not state.running,
    )
