"""The run state decides the controls: a hand-written table of what the operator may press."""

import pytest

from app.gui.presenter import RunState, controls

S = RunState
# state: (choose work, connect, disconnect, zero, start, release when holding, abort, repeat a
# test of the finished run)
TABLE = {
    S.IDLE: (1, 1, 0, 0, 0, 0, 0, 0),
    S.CONNECTED: (1, 0, 1, 1, 1, 0, 0, 1),
    S.ARMED: (0, 0, 0, 0, 0, 1, 1, 0),
    S.RECORDING: (0, 0, 0, 0, 0, 0, 1, 0),
    S.ANALYSING: (0, 0, 0, 0, 0, 0, 1, 0),
    S.ASKING: (0, 0, 0, 0, 0, 0, 1, 0),
    S.DONE: (1, 0, 1, 1, 1, 0, 0, 1),
    S.ABORTED: (1, 0, 1, 1, 1, 0, 0, 1),
    S.FAILED: (1, 0, 1, 1, 1, 0, 0, 1),
}


@pytest.mark.parametrize("state", list(RunState))
def test_controls_of_each_state(state):
    c = controls(state, manual_release=True, holding=True, protocol_ok=True, backend=True,
                 calibrating=False, aborting=False, repeatable=True)
    got = (c.choose_work, c.connect, c.disconnect, c.zero, c.start, c.release, c.abort,
           c.repeat)
    assert got == tuple(bool(v) for v in TABLE[state])
    assert c.open_recording and c.calibrate == c.zero  # a review is read-only: in every state


def test_release_only_while_held_by_hand_and_start_only_with_a_valid_protocol():
    free = {"backend": True, "calibrating": False, "aborting": False, "repeatable": False}
    assert not controls(S.ARMED, manual_release=False, holding=True, protocol_ok=True,
                        **free).release
    assert not controls(S.ARMED, manual_release=True, holding=False, protocol_ok=True,
                        **free).release
    assert not controls(S.CONNECTED, manual_release=True, holding=False, protocol_ok=False,
                        **free).start
