"""The followers' slot frame: it turns no faster than its slot can be followed (pure, vectorised).

The paper defines a follower's slot (Dx, Dy) in the leader's body frame (eq. 8), so every slot
turns with the leader's heading at once. A slot at distance |D| then sweeps sideways at
omega_1 * |D|: at the start of a run, when the leader turns at up to its max turn rate towards
its path, a slot 2400 units behind moves at hundreds of units/s for a few seconds. No vehicle can
follow it; the followers saturate, end up hundreds of units out and spend the rest of the run
closing that gap at their spare speed (docs/generalisation.md, "What the 12 misses were").

With a slot frame, each follower reads its slot in a frame of its own, heading theta_f: the
leader's heading whenever the leader turns at a rate the slot can follow, else the leader's
heading approached at the fastest such rate. "Can follow" is a sweep-speed bound: the slot
(Dx, Dy) of a frame turning at omega sweeps round the leader at |omega| * |D|, kept at most
max_speed (:func:`sweep_bounds`, |omega| <= max_speed / |D|: 0.0042 rad/s for a slot 2400 units
out at max speed 10, 0.017 rad/s for the paper's 583). On a feasible arc the slot's own turn rate
v_d / R is below that bound, so in steady state the frame IS the leader's body frame; only the
leader's fast transients are smoothed out for the far slots. Exactly the paper's eq. 8 while the
leader turns within the bound (theta_f = theta_1 and omega_f = omega_1, bit for bit). The bound
is symmetric, so the mirror symmetry of the follower (docs/symmetry.md) is kept.

The price: a frame that lags the leader (after a turn beyond the bound) catches up no faster than
the bound minus the path's turn rate, slow near the feasibility limit. On the scenario grid this
fixes the far-slot misses at low speed and costs cases near the speed limit
(docs/generalisation.md, "Slot frame"), so it is an option, not the default.

Off by default (gcs.control.formation.Formation.slot_frame): the paper's runs are reproduced as
printed; ``[scenario] slot_frame = true`` in a scenario file; ``bench/scenario_grid.py --slot-frame`` for the
grid (gcs.tuning.cases.SLOT_FRAME).
"""

from __future__ import annotations

import numpy as np

from .angles import wrap_angle


def sweep_bounds(dx, dy, max_speed: float):
    """[-max_speed / |D|, max_speed / |D|]: the frame turn rates at which slot (dx, dy) sweeps round the
    leader no faster than max_speed (+-inf for a slot at the leader's position)."""
    d = np.hypot(dx, dy)
    with np.errstate(divide="ignore"):
        hi = np.where(d > 0, max_speed / np.where(d > 0, d, 1.0), np.inf)
    return -hi, hi


def frame_step(leader_pose, leader_cmd, offsets, prev_th, started: bool, max_speed: float, dt_s: float):
    """One step of the slot frames: (theta_f, omega_f, v_slot, dth) of shape (B, F).

    ``leader_pose`` (x1, y1, th1) and ``leader_cmd`` (v1, omega1) (B, 1); ``offsets`` (Dx, Dy) (1 or B, F);
    ``prev_th`` the frames' previous headings (B, F) (ignored before the first step: the frames start at
    the leader's heading). theta_f moves towards th1 by at most [w_lo, w_hi] * dt_s; omega_f is the frame's
    turn rate for this tick (omega1 when it is within the bounds, else the bound towards th1); v_slot and
    dth (relative to theta_f) are the speed and direction of the slot's motion, as
    gcs.control.follower.feed_forward but with the leader's velocity at its own heading in the frame."""
    _, _, th1 = leader_pose
    v1, w1 = leader_cmd
    dx, dy = offsets
    lo, hi = sweep_bounds(dx, dy, max_speed)
    th1b = np.broadcast_to(th1, np.broadcast_shapes(np.shape(th1), np.shape(dx)))
    if started:
        step = wrap_angle(th1b - prev_th)
        free = (step >= lo * dt_s) & (step <= hi * dt_s)
        th_f = np.where(free, th1b, wrap_angle(prev_th + np.clip(step, lo * dt_s, hi * dt_s)))
    else:
        th_f = np.array(th1b, dtype=float)
    phi = wrap_angle(th1b - th_f)  # the leader's heading in the frame (0 unless the frame lags)
    w_f = np.clip(w1 + phi / dt_s, lo, hi)
    vx = v1 * np.cos(phi) - w_f * dy
    vy = v1 * np.sin(phi) + w_f * dx
    return th_f, w_f, np.hypot(vx, vy), np.arctan2(vy, vx)
