"""The simulated rover's mode/arming state machine, as ONE table (h2 style).

State = (mode, armed). Input = what arrived (a command, a setpoint, a timeout),
already classified by the endpoint. ``transition(state, input)`` looks the pair
up in ``TABLE`` and returns ``(result, next_state, action)``; a pair that is
not in the table goes to ``SAFE_STATE`` (HOLD, disarmed) with action STOP and
result FAILED. ``tests/test_sim_rover_modes.py`` checks every pair.

Behaviour modelled on ArduPilot Rover (see protocols/profile.py for sources):

- arming is allowed in MANUAL, HOLD and GUIDED (ACCEPTED, or FAILED when the
  pre-arm checks fail); arming when armed and disarming when disarmed are
  ACCEPTED no-ops;
- MANUAL, HOLD and GUIDED can be entered from anywhere, armed or not; AUTO and
  RTL are refused with FAILED (the simulator has no mission and no RTL path);
  an unknown mode number is FAILED, a mode request without the custom-mode
  flag DENIED (ArduPilot's _set_mode_common);
- a speed/turn-rate setpoint is taken only in GUIDED while armed, otherwise
  ignored (setpoints are never acknowledged);
- requesting the current mode is an ACCEPTED no-op (Rover::set_mode returns
  early), so a GCS may repeat GUIDED without losing its target;
- leaving GUIDED, disarming and the 3 s setpoint timeout drop the target (STOP);
- without a position estimate (the endpoint's ``position_ok`` knob: ArduPilot's EKF still
  settling) GUIDED is FAILED while armed (Rover's Mode::enter checks the position only when
  armed) and taken while disarmed; arming in GUIDED then fails its pre-arm checks
  (ARM_CHECKS_FAIL, "PreArm: Need Position Estimate").
"""

from __future__ import annotations

import enum
from itertools import product

from protocols.profile import MavResult, RoverMode


class Input(enum.Enum):
    ARM = "arm"
    ARM_CHECKS_FAIL = "arm (pre-arm checks failing)"
    DISARM = "disarm"
    MODE_MANUAL = "mode MANUAL"
    MODE_HOLD = "mode HOLD"
    MODE_GUIDED = "mode GUIDED"
    MODE_GUIDED_NO_POSITION = "mode GUIDED without a position estimate"
    MODE_AUTO = "mode AUTO"
    MODE_RTL = "mode RTL"
    MODE_UNKNOWN = "unknown mode number"
    MODE_NOT_CUSTOM = "mode request without custom-mode flag"
    SETPOINT = "speed/turn-rate setpoint"
    SETPOINT_TIMEOUT = "3 s without setpoint"


class Action(enum.Enum):
    NONE = "none"
    STOP = "drop the target: v = 0, omega = 0"
    TAKE_SETPOINT = "take the setpoint as the new target"


#: Result for inputs that are never acknowledged (setpoints, timeouts).
NO_ACK = None

State = tuple[RoverMode, bool]
STATES: tuple[State, ...] = tuple(product(RoverMode, (False, True)))
SAFE_STATE: State = (RoverMode.HOLD, False)

MODE_INPUTS = {
    Input.MODE_MANUAL: RoverMode.MANUAL,
    Input.MODE_HOLD: RoverMode.HOLD,
    Input.MODE_GUIDED: RoverMode.GUIDED,
    Input.MODE_AUTO: RoverMode.AUTO,
    Input.MODE_RTL: RoverMode.RTL,
}
_ENTERABLE = {RoverMode.MANUAL, RoverMode.HOLD, RoverMode.GUIDED}
_ARMABLE = {RoverMode.MANUAL, RoverMode.HOLD, RoverMode.GUIDED}


def _build() -> dict[tuple[State, Input], tuple[MavResult | None, State, Action]]:
    t: dict[tuple[State, Input], tuple[MavResult | None, State, Action]] = {}
    for mode, armed in STATES:
        s = (mode, armed)
        # arming
        if armed:
            t[s, Input.ARM] = (MavResult.ACCEPTED, s, Action.NONE)
            t[s, Input.ARM_CHECKS_FAIL] = (MavResult.ACCEPTED, s, Action.NONE)  # already armed
            t[s, Input.DISARM] = (MavResult.ACCEPTED, (mode, False), Action.STOP)
        else:
            ok = mode in _ARMABLE
            t[s, Input.ARM] = (MavResult.ACCEPTED, (mode, True), Action.NONE) if ok else (MavResult.FAILED, s, Action.NONE)
            t[s, Input.ARM_CHECKS_FAIL] = (MavResult.FAILED, s, Action.NONE)
            t[s, Input.DISARM] = (MavResult.ACCEPTED, s, Action.NONE)
        # modes
        for inp, target in MODE_INPUTS.items():
            if target == mode:
                # Rover::set_mode returns early for the current mode: no re-entry.
                t[s, inp] = (MavResult.ACCEPTED, s, Action.NONE)
            elif target in _ENTERABLE:
                # A mode change drops the target (GUIDED enters with none).
                t[s, inp] = (MavResult.ACCEPTED, (target, armed), Action.STOP)
            else:
                t[s, inp] = (MavResult.FAILED, s, Action.NONE)
        if armed and mode != RoverMode.GUIDED:  # Mode::enter: position required only when armed
            t[s, Input.MODE_GUIDED_NO_POSITION] = (MavResult.FAILED, s, Action.NONE)
        else:
            t[s, Input.MODE_GUIDED_NO_POSITION] = t[s, Input.MODE_GUIDED]
        t[s, Input.MODE_UNKNOWN] = (MavResult.FAILED, s, Action.NONE)
        t[s, Input.MODE_NOT_CUSTOM] = (MavResult.DENIED, s, Action.NONE)
        # setpoints
        if mode == RoverMode.GUIDED and armed:
            t[s, Input.SETPOINT] = (NO_ACK, s, Action.TAKE_SETPOINT)
        else:
            t[s, Input.SETPOINT] = (NO_ACK, s, Action.NONE)
        t[s, Input.SETPOINT_TIMEOUT] = (NO_ACK, s, Action.STOP)
    return t


#: (state, input) -> (COMMAND_ACK result or None, next state, action)
TABLE = _build()


def transition(state: State, inp: Input) -> tuple[MavResult | None, State, Action]:
    """Look up one transition; anything not in the table goes to SAFE_STATE."""
    try:
        return TABLE[state, inp]
    except KeyError:
        return MavResult.FAILED, SAFE_STATE, Action.STOP
