"""The leader waits for its followers: its turn rate kept to what every slot can follow (pure, vectorised).

In the leader's body frame (eq. 8) a slot (Dx, Dy) of a leader moving at (v_1, omega_1) moves at

    v_slot = hypot(v_1 - omega_1 Dy, omega_1 Dx).

On the path the mission planner keeps that within 80 % of max speed (gcs.control.speed_plan). Off the path
(the start, a disturbance) the fuzzy leader turns towards its reference point at up to its max turn rate, and
a slot 2400 units behind then sweeps sideways at hundreds of units/s: no follower can keep up, and the far
followers spend minutes closing a gap of hundreds of units that the leader's transient made for nothing
(docs/generalisation.md, "The leader waits"). Slot frames (gcs.control.slot_frame) only bound the speed of
that sweep on the follower's side; the leader still ends up turned, so the gap in its body frame is the
same, it only opens more slowly.

Here the leader itself turns no faster than its formation can follow: its turn rate is clipped to the
window of omega in which every slot's speed stays within ``v_lim`` (a quadratic in omega per slot,
:func:`turn_rate_window`) and every slot keeps at least FORWARD_FRACTION of the leader's speed along the
leader's heading (:func:`forward_window`: a car-like follower cannot follow a slot that moves backwards,
beyond the leader's centre of rotation; without it, inner followers stopped and lost all steering), each
widened to contain the path's own turn rate v_1 * kappa (a leader on the path always follows it).

Mirror-symmetric (the window of the mirrored formation is the negated window) and scale-invariant in the
sense of gcs.control.scale (omega * |D| is a speed). Off by default (``Formation.leader_sweep`` None: eq. 2-5
as printed, the paper's runs unchanged); ``[scenario] leader_sweep = 1.0`` (v_lim as a fraction of max speed),
``bench/scenario_grid.py --leader-sweep 1.0``, ``bench/generalisation.py --leader-sweep 1.0``.

Measured (docs/generalisation.md, "Errors in the slot's direction of motion, and the leader's start transient"):
with ``leader_sweep = 1`` it keeps the far followers on their slots (held-out 24 -> 30 / 32 cases under 2 %, grid
180 -> 186 / 189), but the clipped leader turns bang-bang, overshoots its path and, where the window is narrow
(slots near the speed cap), drifts away from it for minutes (up to 265 units at 200 s on the grid). That is why
it is an option and not the default.
"""

from __future__ import annotations

import numpy as np

#: A slot keeps at least this fraction of the leader's speed along the leader's heading (forward_window).
FORWARD_FRACTION = 0.8


def turn_rate_window(v1, dx, dy, v_lim):
    """(lo, hi), each (B, 1): the leader turn rates omega at which every slot (dx, dy) ((1 or B, F)) of a
    leader at speed v1 ((B, 1)) moves no faster than v_lim (a float or per slot, broadcastable to (B, F)):
    hypot(v1 - omega dy, omega dx) <= v_lim. Empty (lo > hi) when a slot cannot be held at any omega
    (v1 |dx| / |D| > v_lim)."""
    v1 = np.asarray(v1, dtype=float)
    d2 = dx * dx + dy * dy
    disc = d2 * v_lim * v_lim - (v1 * dx) ** 2
    root = np.sqrt(np.maximum(disc, 0.0))
    safe = np.where(d2 > 0, d2, 1.0)
    lo = np.where(d2 > 0, (v1 * dy - root) / safe, -np.inf)
    hi = np.where(d2 > 0, (v1 * dy + root) / safe, np.inf)
    lo = np.where(disc < 0, np.inf, lo)  # no omega holds this slot: an empty window
    hi = np.where(disc < 0, -np.inf, hi)
    return lo.max(axis=-1, keepdims=True), hi.min(axis=-1, keepdims=True)


def forward_window(v1, dy, v_min):
    """(lo, hi), each (B, 1): the leader turn rates omega at which every slot's velocity along the leader's
    heading, v1 - omega dy, stays at least v_min (broadcastable to (B, F)): a car-like follower cannot follow
    a slot that moves backwards (beyond the leader's instantaneous centre of rotation)."""
    v1 = np.asarray(v1, dtype=float)
    safe = np.where(dy != 0, dy, 1.0)
    bound = (v1 - v_min) / safe
    lo = np.where(dy < 0, bound, -np.inf)
    hi = np.where(dy > 0, bound, np.inf)
    return lo.max(axis=-1, keepdims=True), hi.min(axis=-1, keepdims=True)


def limit_turn_rate(w1, v1, path_rate, dx, dy, v_lim: float, forward_fraction: float | None = None):
    """The leader's turn rate w1 (B, 1) clipped to the window in which every slot moves no faster than
    v_lim and keeps at least ``forward_fraction`` of v1 along the leader's heading, or what it has at the
    path's own turn rate ``path_rate`` (B, 1) (v1 * the path's curvature; 0 on a straight line) where that
    is beyond those limits: the window always contains ``path_rate``."""
    ff = FORWARD_FRACTION if forward_fraction is None else forward_fraction
    v_path = np.hypot(v1 - path_rate * dy, path_rate * dx)
    lo, hi = turn_rate_window(v1, dx, dy, np.maximum(v_lim, v_path))
    flo, fhi = forward_window(v1, dy, np.minimum(ff * v1, v1 - path_rate * dy))
    lo, hi = np.maximum(lo, flo), np.minimum(hi, fhi)
    return np.clip(w1, np.minimum(lo, path_rate), np.maximum(hi, path_rate))
