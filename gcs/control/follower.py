"""Fuzzy follower controller, paper eq. 7-9 (pure, vectorised over rovers).

Position errors in the leader's body frame X1Y1 (eq. 8):

    Ex2 =  (x2 - x1) cos th1 + (y2 - y1) sin th1 - Dx
    Ey2 = -(x2 - x1) sin th1 + (y2 - y1) cos th1 - Dy

Heading error theta_e2 = wrap(theta_ref - theta_2), where theta_ref is the
direction in which the slot moves: theta_1 + atan2(omega_1*Dx, v_1 - omega_1*Dy).
In straight motion (omega_1 = 0) this is the paper's theta_1 - theta_2.

Feed-forward (documented, allowed by the issue): the slot's own speed and the
leader's turn rate,

    v_ff = hypot(v_1 - omega_1*Dy, omega_1*Dx),   omega_ff = omega_1,

computed from the leader's commanded (v_1, omega_1) of the same tick. The
fuzzy part (Table II, eq. 9) corrects the errors:

    in_x = K_Ex*Ex2 + K_dEx*dEx2,  in_y = K_Ey*Ey2 + K_dEy*dEy2,  in_th = K_e*theta_e2
    u(in) = [F(in) - F(-in) + S F(M in) - S F(-M in)] / 4   (FOLLOWER_SYMMETRY, see below)
    delta_2 = K_delta*u_delta + K_ddelta*du_delta
    v_2     = v_ff + v_d*(K_v*u_v + K_dv*du_v)
    omega_2 = omega_ff + v_2*tan(delta_2)/wheelbase   (gcs.control.actuator)

Why the odd part: the printed Table II fires "delta2 = N, v2 = B" at zero
error (Ex2 = Ey2 = theta_e2 = Z), and its N and Z blocks are identical, so the
raw surface F has a bias and is flat on one side of every input: a follower on
that side gets no restoring action at all (it drifts or circles). The odd part
keeps every printed rule in play, is exactly 0 at zero error, and has the sign
of F's variation on both sides (F(+e) - F(-e)). The printed table is not
mirror-symmetric either (left and right of the slot, docs/symmetry.md), so the
map is also averaged over the mirror M (Ex2, Ey2, theta_e2) -> (Ex2, -Ey2,
-theta_e2), S = diag(-1, +1) on (delta2, v2): exactly odd and mirror-symmetric.
The raw engine F is the one checked against scikit-fuzzy; this module only
decides how its outputs are used. Errors are read in the paper's units
(``length_ratio``, gcs.control.scale).

Rejoin supervisor (optional, :class:`RejoinParams`): Table II was written for
a follower roughly aligned with the leader and near its slot. Far away, or
pointing more than ~70 degrees off, some printed rules cancel (e.g. behind,
left of the slot and pointing left gives delta2 = Z), and the follower can
drive away for good. Beyond ``radius_out`` or ``heading_out`` the follower
therefore steers along the line of sight to its slot (plus the feed-forward),
and hands back to the fuzzy law inside ``radius_in`` / ``heading_in``
(hysteresis). Formation metrics are taken over the second half of a run,
where the fuzzy law is in charge; the share of time spent rejoining is
reported by the closed-loop harness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .angles import to_body, wrap_angle
from .follower_columns import expand
from .fuzzy import MamdaniEngine
from .motion_frame import motion_errors
from .slot_frame import frame_step


#: The odd surface's inputs and outputs, in the order :func:`follower_step` passes them.
FOLLOWER_INPUTS = ("Ex2", "Ey2", "theta_e2")
FOLLOWER_OUTPUTS = ("delta2", "v2")

#: The symmetries of the follower's geometry, as (input signs in FOLLOWER_INPUTS order, output signs
#: in FOLLOWER_OUTPUTS order): g maps F to x -> s_out * F(s_in * x). The map the controller uses is
#: the average of F over the four (docs/symmetry.md): identity; the point reflection -I (the odd
#: part: zero at zero error); the mirror M, (Ex2, Ey2, theta_e2) -> (Ex2, -Ey2, -theta_e2) with the
#: steering flipped and the speed kept (left <-> right of the leader); and -M. Each element is an
#: involution and they form a group, so the average G is exactly invariant: G(-x) = -G(x) and
#: G(Mx) = (-G_delta(x), G_v(x)).
FOLLOWER_SYMMETRY = (
    ((1, 1, 1), (1, 1)),
    ((-1, -1, -1), (-1, -1)),
    ((1, -1, -1), (-1, 1)),
    ((-1, 1, 1), (1, -1)),
)


@dataclass(frozen=True)
class FollowerState:
    prev_ex: np.ndarray
    prev_ey: np.ndarray
    prev_u_delta: np.ndarray
    prev_u_v: np.ndarray
    started: bool  # False before the first step (all formations of a batch start together)
    rejoining: np.ndarray
    frame_th: np.ndarray | None = None  # the slot frames' headings (gcs.control.slot_frame), None without

    @classmethod
    def initial(cls, shape) -> "FollowerState":
        z = np.zeros(shape)
        return cls(z, z, z, z, False, np.zeros(shape, dtype=bool))


def formation_errors(x1, y1, th1, x2, y2, dx, dy):
    """Eq. 8: (Ex2, Ey2) of followers (x2, y2) w.r.t. their slots (dx, dy)."""
    bx, by = to_body(np.asarray(x2) - x1, np.asarray(y2) - y1, th1)
    return bx - dx, by - dy


def feed_forward(v1, omega1, dx, dy):
    """Slot speed and direction offset for a slot (dx, dy) of a leader moving at (v1, omega1)."""
    vx = v1 - omega1 * dy
    vy = omega1 * dx
    return np.hypot(vx, vy), np.arctan2(vy, vx)


def follower_step(leader_pose, leader_cmd, pose, offsets, state: FollowerState, gains, odd_fuzzy, v_d,
                  rejoin: "RejoinParams | None" = None, length_ratio: float = 1.0, derivative_scale: float = 1.0,
                  along_derivative_scale: float = 1.0, frame: "tuple[float, float] | None" = None,
                  motion_dth=None):
    """leader_pose = (x1, y1, th1), leader_cmd = (v1, omega1) broadcastable to the
    followers' shape; pose = (x2, y2, th2); offsets = (Dx, Dy); gains floats or (B, 1) columns.
    ``odd_fuzzy(Ex2, Ey2, theta_e2) -> [u_delta, u_v]``: the Table II surface averaged over
    FOLLOWER_SYMMETRY (odd and mirror-symmetric; a SurfaceTable.group_average()'s interpolate, or
    gcs.control.formation.group_function of the exact engine).
    ``length_ratio``: the formation's length scale over the paper's (gcs.control.scale); the errors
    enter the fuzzy inputs divided by it (1.0: the paper's units, exactly as before).
    ``derivative_scale`` (>= 1) multiplies the lateral K_dEy term: 1 + damping_horizon_s / dt_s,
    damping for a vehicle whose speed and steering loops lag (gcs.control.scale; 1.0: as printed);
    ``along_derivative_scale`` the same for the along-track K_dEx term (1 + along_damping_horizon_s / dt_s).
    ``frame`` (max_speed, dt_s): read each slot in its slot frame (gcs.control.slot_frame: the leader's
    heading, turning no faster than the slot can be followed at max_speed); None: the leader's body frame
    (eq. 8 as printed).
    ``motion_dth``: the errors enter the fuzzy law along and across the slot's direction of motion on the path,
    eq. 8's errors turned by this angle from the leader's heading (gcs.control.motion_frame.path_motion_offset);
    None: as printed. 0 on a straight path.
    Returns (v_2, delta_2, omega_ff, new_state); omega_ff may be the leader's (B, 1) column."""
    x1, y1, th1 = leader_pose
    v1, w1 = leader_cmd
    x2, y2, th2 = pose
    dx, dy = offsets
    frame_th = None
    if frame is None:
        v_ff, dth = feed_forward(v1, w1, dx, dy)
    else:
        frame_th, w1, v_ff, dth = frame_step(leader_pose, leader_cmd, offsets, state.frame_th,
                                             state.started and state.frame_th is not None, *frame)
        th1 = frame_th  # the slots are read in their frames; w1 is now the frames' turn rate (omega_ff)
    c, sn = np.cos(th1), np.sin(th1)  # once, for eq. 8 and the rejoin supervisor
    c, sn = expand(c, np.shape(x2)), expand(sn, np.shape(x2))  # same-shape products (gcs.control.follower_columns)
    rel_x, rel_y = x2 - x1, y2 - y1
    ex, ey = rel_x * c + rel_y * sn - dx, rel_y * c - rel_x * sn - dy  # formation_errors, eq. 8 ((-a) + b == b - a)
    th_ref = th1 + dth
    the = wrap_angle(th_ref - th2)
    ex_b, ey_b = ex, ey  # eq. 8 (the rejoin supervisor's line of sight)
    if motion_dth is not None:
        ex, ey = motion_errors(ex, ey, motion_dth)
    inv = 1.0 / length_ratio  # errors in the paper's units (exactly 1.0 there)
    if state.started:
        # lateral damping, along-track damping (the speed loop's lag); x * 1.0 == x: skipped at the printed 1.0
        kdy = gains.K_dEy if derivative_scale == 1.0 else gains.K_dEy * derivative_scale
        kdx = gains.K_dEx if along_derivative_scale == 1.0 else gains.K_dEx * along_derivative_scale
        u_d, u_v = odd_fuzzy((gains.K_Ex * ex + kdx * (ex - state.prev_ex)) * inv,
                             (gains.K_Ey * ey + kdy * (ey - state.prev_ey)) * inv, gains.K_e * the)
        delta = gains.K_delta * u_d + gains.K_ddelta * (u_d - state.prev_u_delta)
        v2 = v_ff + v_d * (gains.K_v * u_v + gains.K_dv * (u_v - state.prev_u_v))
    else:  # first step: no changes yet
        u_d, u_v = odd_fuzzy(gains.K_Ex * ex * inv, gains.K_Ey * ey * inv, gains.K_e * the)
        delta = gains.K_delta * u_d
        v2 = v_ff + v_d * (gains.K_v * u_v)
    rejoining = state.rejoining
    w_out = w1  # omega_ff: the leader's turn rate, broadcastable to the followers' shape
    if rejoin is not None:
        v2, delta, w_out, rejoining = _rejoin(rejoin, (c, sn, th2, th_ref, the), (ex_b, ey_b), v_ff, v_d,
                                              state.rejoining, (v2, delta, w_out))
    return v2, delta, w_out, FollowerState(ex, ey, u_d, u_v, True, rejoining, frame_th)


def _rejoin(p: "RejoinParams", angles, errors, v_ff, v_d, was_rejoining, fuzzy_cmd):
    """Rejoin supervisor (hysteresis): far from the slot or badly misaligned, steer
    along the line of sight to the slot; near it, the fuzzy law's (v2, delta, omega)."""
    c, sn, th2, th_ref, the = angles  # c, sn: cos and sin of the leader's heading
    ex, ey = errors
    v2, delta, w_out = fuzzy_cmd
    # world vector follower -> slot: (wx, -wy_neg); the negation is folded into the uses below, bit for bit
    # (hypot ignores signs, a + (-b) == a - b, p * (-q) == -(p * q))
    wx, wy_neg = ey * sn - ex * c, ex * sn + ey * c
    d = np.hypot(wx, wy_neg)
    abs_the = np.abs(the)
    enter = (d > p.radius_out) | (abs_the > p.heading_out_rad)
    leave = (d < p.radius_in) & (abs_the < p.heading_in_rad)
    rejoining = np.where(was_rejoining, ~leave, enter)
    fx, fy = v_ff * np.cos(th_ref), v_ff * np.sin(th_ref)  # the slot's velocity
    d_safe = np.maximum(d, 1e-9)
    if p.max_speed is None:
        v_pull = v_d
    else:  # the closing speed that makes |slot velocity + pull| = max_speed (at least v_d) ...
        along = (fx * wx - fy * wy_neg) / d_safe
        spare = np.sqrt(np.maximum(along ** 2 - v_ff ** 2 + p.max_speed ** 2, 0.0)) - along
        # ... only towards a slot abeam or ahead: a follower ahead of its slot must not turn round and
        # drive back to it, so from abeam to straight behind the closing speed fades back to v_d (as before)
        cos_ls = along / np.maximum(v_ff, 1e-9)  # cos(slot velocity, line of sight to the slot)
        v_pull = v_d + np.maximum(spare - v_d, 0.0) * np.minimum(np.maximum(1.0 + cos_ls, 0.0), 1.0)  # == np.clip
    pull = v_pull * np.minimum(d / p.radius_in, 1.0) / d_safe
    ax = fx + pull * wx
    ay = fy - pull * wy_neg
    herr = wrap_angle(np.arctan2(ay, ax) - th2)
    v_rj = np.hypot(ax, ay) * np.maximum(np.cos(herr), 0.1)
    return (np.where(rejoining, v_rj, v2), np.where(rejoining, 0.0, delta),
            np.where(rejoining, w_out + p.heading_gain * herr, w_out), rejoining)


@dataclass(frozen=True)
class RejoinParams:
    """Rejoin supervisor of the follower (not part of the paper; see module doc).

    A follower farther than radius_out from its slot, or with |theta_e2| above
    heading_out, rejoins along the line of sight; it hands back to the fuzzy law
    once within radius_in and heading_in. Units: world units, radians, 1/s. The radii left at None
    are the paper's 150 / 100 units times the formation's length ratio (gcs.control.scale).

    ``max_speed``: far from the slot the follower closes at the vehicle's spare speed (the closing speed
    that, added to the slot's velocity, gives max_speed; at least v_d), instead of v_d alone: at v_d = 2.2 a
    follower 700 units out closed at ~2.2 units/s and never rejoined within 200 s (docs/generalisation.md,
    "Why fuzzy lost").
    None: v_d (as before); FuzzyFormationController fills it from its actuator unless ``spare_speed`` is
    False (exploration keeps closing at v_d: with the spare speed one more mined-field avoidance of
    tests/test_explore.py never brought the leader back to its path, 2 instead of 1 of 55)."""

    radius_out: float | None = None
    radius_in: float | None = None
    heading_out_rad: float = 1.2
    heading_in_rad: float = 0.6
    heading_gain: float = 0.5
    max_speed: float | None = None
    spare_speed: bool = True

    def scaled(self, length_ratio: float, max_speed: float | None = None) -> "RejoinParams":
        """These parameters with the default radii resolved for a formation of ``length_ratio``
        (and ``max_speed``, when given and not set here, the vehicle's)."""
        out = 150.0 * length_ratio if self.radius_out is None else self.radius_out
        rin = 100.0 * length_ratio if self.radius_in is None else self.radius_in
        vmax = (max_speed if self.spare_speed else None) if self.max_speed is None else self.max_speed
        return RejoinParams(out, rin, self.heading_out_rad, self.heading_in_rad, self.heading_gain, vmax,
                            self.spare_speed)
