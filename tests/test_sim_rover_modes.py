"""The rover's mode/arming table: every (state, input) pair checked against
rules written independently of the table's construction."""

from __future__ import annotations

import pytest

from protocols.profile import MavResult, RoverMode
from sim.rover_modes import NO_ACK, SAFE_STATE, STATES, TABLE, Action, Input, transition

MODE_OF = {
    Input.MODE_MANUAL: RoverMode.MANUAL,
    Input.MODE_HOLD: RoverMode.HOLD,
    Input.MODE_GUIDED: RoverMode.GUIDED,
    Input.MODE_AUTO: RoverMode.AUTO,
    Input.MODE_RTL: RoverMode.RTL,
}


def expected(mode: RoverMode, armed: bool, inp: Input):
    s = (mode, armed)
    simulated = mode in (RoverMode.MANUAL, RoverMode.HOLD, RoverMode.GUIDED)
    if inp is Input.ARM:
        if armed:
            return MavResult.ACCEPTED, s, Action.NONE
        return (MavResult.ACCEPTED, (mode, True), Action.NONE) if simulated else (MavResult.FAILED, s, Action.NONE)
    if inp is Input.ARM_CHECKS_FAIL:
        return (MavResult.ACCEPTED if armed else MavResult.FAILED), s, Action.NONE
    if inp is Input.DISARM:
        return MavResult.ACCEPTED, (mode, False), (Action.STOP if armed else Action.NONE)
    if inp in MODE_OF:
        target = MODE_OF[inp]
        if target == mode:
            return MavResult.ACCEPTED, s, Action.NONE
        if target in (RoverMode.AUTO, RoverMode.RTL):
            return MavResult.FAILED, s, Action.NONE
        return MavResult.ACCEPTED, (target, armed), Action.STOP
    if inp is Input.MODE_GUIDED_NO_POSITION:  # ArduPilot checks the position only when armed
        if armed and mode != RoverMode.GUIDED:
            return MavResult.FAILED, s, Action.NONE
        return expected(mode, armed, Input.MODE_GUIDED)
    if inp is Input.MODE_UNKNOWN:
        return MavResult.FAILED, s, Action.NONE
    if inp is Input.MODE_NOT_CUSTOM:
        return MavResult.DENIED, s, Action.NONE
    if inp is Input.SETPOINT:
        return NO_ACK, s, (Action.TAKE_SETPOINT if (mode == RoverMode.GUIDED and armed) else Action.NONE)
    if inp is Input.SETPOINT_TIMEOUT:
        return NO_ACK, s, Action.STOP
    raise AssertionError(f"no rule for {inp}")


ALL_PAIRS = [(s, i) for s in STATES for i in Input]


def test_table_covers_every_pair_and_nothing_else():
    assert set(TABLE) == set(ALL_PAIRS)
    assert len(STATES) == 2 * len(RoverMode)


@pytest.mark.parametrize("state, inp", ALL_PAIRS, ids=[f"{s[0].name}-{'armed' if s[1] else 'disarmed'}-{i.name}"
                                                        for s, i in ALL_PAIRS])
def test_every_pair(state, inp):
    assert transition(state, inp) == expected(*state, inp)


def test_only_guided_armed_drives():
    takers = [s for s in STATES if transition(s, Input.SETPOINT)[2] is Action.TAKE_SETPOINT]
    assert takers == [(RoverMode.GUIDED, True)]


def test_anything_outside_the_table_goes_to_a_safe_state():
    assert SAFE_STATE == (RoverMode.HOLD, False)
    assert transition(("bogus", True), Input.ARM) == (MavResult.FAILED, SAFE_STATE, Action.STOP)
    assert transition((RoverMode.GUIDED, True), "not an input") == (MavResult.FAILED, SAFE_STATE, Action.STOP)
