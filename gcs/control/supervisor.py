"""The detour / stall-escape supervisor of an exploring formation, as one state table.

Each formation is in a :class:`Mode`; once per step it gets one :class:`Event` and the table
:data:`TABLE` gives the :class:`Action` to take and the next mode::

    (mode, event) -> (action, next mode)

Anything not in the table sends the formation to ``Mode.HOLD`` with ``Action.STOP`` (the rovers
stop; nothing leaves HOLD).  Events are computed from arrays (B,) by the pure functions below,
in priority order: a stall (no progress along the main path for ``stall_s``) first, else a due
check of the path ahead against the map (the caller tests "blocked" with
:func:`gcs.control.detour.blocked` for the formations :func:`check_events` asks about).  After the
reference is followed, :func:`escape_end_events` ends an escape where its detour rejoins the path.
The actions are carried out by the caller with :func:`gcs.control.detour.plan_detour` (the planner).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

__all__ = ["Mode", "Event", "Action", "TABLE", "transition", "stall_events", "check_events",
           "escape_end_events", "obstacle_push_share", "escape_goal_heading", "ESCAPE_END_MARGIN_M",
           "ESCAPE_PUSH_SHARE"]

#: An escape ends this far before the end of its detour.
ESCAPE_END_MARGIN_M = 0.5
#: Share of the leader's obstacle push (rock, mine, sensor repulsion) kept while it follows a
#: stall-escape detour: planned with clearance on this very map, the detour is trusted, and the full
#: push would balance the pull along it (the trap it escapes from).
ESCAPE_PUSH_SHARE = 0.3


class Mode(IntEnum):
    FOLLOW = 0      # following the mission path (or a regular detour spliced into it)
    ESCAPE = 1      # following a stall-escape detour (obstacle push damped, heading goal on the detour)
    HOLD = 2        # safe state: stopped


class Event(IntEnum):
    NONE = 0            # nothing due this step
    CLEAR = 1           # the path ahead was checked (or is too short to check): no known obstacle on it
    BLOCKED = 2         # a known obstacle within the corridor of the path ahead
    STALLED = 3         # no progress for stall_s, room left for an escape detour
    STALLED_AT_END = 4  # no progress for stall_s, too close to the end of the path for an escape
    ESCAPE_DONE = 5     # the escape detour has been followed to its end


class Action(IntEnum):
    NONE = 0
    MARK_CHECKED = 1    # remember where the path ahead was checked
    PLAN_DETOUR = 2     # plan a detour over the path ahead, splice it into the current path
    PLAN_ESCAPE = 3     # plan a longer, wider detour from the leader back onto the main path
    STOP = 4            # stop the formation


A, E, M = Action, Event, Mode
TABLE: dict[tuple[Mode, Event], tuple[Action, Mode]] = {
    (M.FOLLOW, E.NONE): (A.NONE, M.FOLLOW),
    (M.FOLLOW, E.CLEAR): (A.MARK_CHECKED, M.FOLLOW),
    (M.FOLLOW, E.BLOCKED): (A.PLAN_DETOUR, M.FOLLOW),
    (M.FOLLOW, E.STALLED): (A.PLAN_ESCAPE, M.ESCAPE),
    (M.FOLLOW, E.STALLED_AT_END): (A.NONE, M.FOLLOW),
    (M.ESCAPE, E.NONE): (A.NONE, M.ESCAPE),
    (M.ESCAPE, E.CLEAR): (A.MARK_CHECKED, M.ESCAPE),
    (M.ESCAPE, E.BLOCKED): (A.PLAN_DETOUR, M.FOLLOW),     # a regular detour replaces the escape
    (M.ESCAPE, E.STALLED): (A.PLAN_ESCAPE, M.ESCAPE),
    (M.ESCAPE, E.STALLED_AT_END): (A.NONE, M.ESCAPE),
    (M.ESCAPE, E.ESCAPE_DONE): (A.NONE, M.FOLLOW),
}
del A, E, M

_ACTION = np.full((len(Mode), len(Event)), Action.STOP, dtype=np.int8)
_NEXT = np.full((len(Mode), len(Event)), Mode.HOLD, dtype=np.int8)
for (_m, _e), (_a, _n) in TABLE.items():
    _ACTION[_m, _e], _NEXT[_m, _e] = _a, _n


def transition(mode, event):
    """Vectorised table lookup: (action (B,), next mode (B,)) for modes and events (B,) (int codes);
    codes outside the enums count as not in the table."""
    mode = np.asarray(mode, dtype=np.intp)
    event = np.asarray(event, dtype=np.intp)
    ok = (mode >= 0) & (mode < len(Mode)) & (event >= 0) & (event < len(Event))
    m, e = np.where(ok, mode, 0), np.where(ok, event, 0)
    return (np.where(ok, _ACTION[m, e], Action.STOP).astype(np.int8),
            np.where(ok, _NEXT[m, e], Mode.HOLD).astype(np.int8))


def stall_events(s_main, progress_s, progress_t_s, now_s: float, finished, main_length_m, *, stall_s: float,
                 stall_progress_m: float, escape_horizon_m: float, escape: bool = True):
    """Stall watch on the leader's arc length along its main path s_main (B,).

    progress_s, progress_t_s (B,): where and when the leader last made stall_progress_m of progress.
    Returns (events (B,) NONE / STALLED / STALLED_AT_END, new progress_s, new progress_t_s): the marks
    move on progress, at the end of the mission (finished) and on a stall."""
    s_main = np.asarray(s_main, dtype=float)
    progressed = (s_main > progress_s + stall_progress_m) | np.asarray(finished, dtype=bool)
    stalled = ~progressed & bool(escape) & (now_s - np.asarray(progress_t_s) > stall_s)
    room = ~(s_main + 0.5 * escape_horizon_m >= main_length_m)
    events = np.where(stalled, np.where(room, Event.STALLED, Event.STALLED_AT_END), Event.NONE).astype(np.int8)
    reset = progressed | stalled
    return events, np.where(reset, s_main, progress_s), np.where(reset, now_s, progress_t_s)


def check_events(s, checked_at_s, path_length_m, *, check_every_m: float, horizon_m: float):
    """Check of the path ahead, due after the leader moved check_every_m along its current path since
    the last one. Returns (events (B,): CLEAR where due but the path left is shorter than the horizon,
    NONE elsewhere; look (B,) bool: due, and the caller must test the next horizon_m of path and set
    BLOCKED or CLEAR)."""
    s = np.asarray(s, dtype=float)
    due = ~(s - checked_at_s < check_every_m)
    look = due & ~(s + horizon_m >= path_length_m)
    return np.where(due & ~look, Event.CLEAR, Event.NONE).astype(np.int8), look


def escape_end_events(mode, s, escape_end_s):
    """ESCAPE_DONE (B,) where an escaping formation's leader reached the end of its escape detour
    (escape_end_s on its current path, less ESCAPE_END_MARGIN_M), NONE elsewhere."""
    done = (np.asarray(mode) == Mode.ESCAPE) & ~(np.asarray(s) < np.asarray(escape_end_s) - ESCAPE_END_MARGIN_M)
    return np.where(done, Event.ESCAPE_DONE, Event.NONE).astype(np.int8)


def obstacle_push_share(mode, n_rovers: int) -> np.ndarray:
    """(B, R) factor on each rover's obstacle repulsion: ESCAPE_PUSH_SHARE for the leader (rover 0) of
    an escaping formation, 1 elsewhere."""
    share = np.ones((len(mode), n_rovers))
    share[np.asarray(mode) == Mode.ESCAPE, 0] = ESCAPE_PUSH_SHARE
    return share


def escape_goal_heading(mode, x, y, ref_x, ref_y):
    """(B, R) heading (rad) the avoidance blend must keep for each rover: for the leader of an escaping
    formation, towards its reference point (ref_x, ref_y) (B,) on the escape detour; NaN (no goal)
    elsewhere. None if no formation escapes."""
    esc = np.asarray(mode) == Mode.ESCAPE
    if not esc.any():
        return None
    goal = np.full(np.shape(x), np.nan)
    goal[esc, 0] = np.arctan2(ref_y - y[:, 0], ref_x - x[:, 0])[esc]
    return goal
