"""A planned approach: the leader's start joins its path on a curve every slot can follow (pure, vectorised).

At mission start the leader may be off its path and turned (the held-out starts: up to 40 units off,
+-15 deg). Steering straight at the path with the fuzzy law turns it at up to its max turn rate, and a
slot 2800 units away sweeps out by hundreds of units (docs/generalisation.md, "The leader's start
transient"); clipping that turn (gcs.control.leader_sweep) keeps the slots but the clipped leader
overshoots and drifts off its path. Here the mission plans instead: from the leader's start pose an
approach curve, written as a lateral offset e(sigma) from the mission path over its next D units,

    e(sigma) = e0 h0(u) + m0 D h1(u),   u = sigma / D,

(quintic Hermite: e = e0 and de/dsigma = m0 = tan(heading error) at the start, e = e' = e'' = 0 at the
join: position, heading and curvature continuous onto the path), so that its curvature stays within the
band [lo, hi] / v of gcs.control.leader_sweep's turn-rate window round the path's own turn rate (every
slot within ``v_lim``, keeping 80 % of the leader's speed forward). D is the shortest whose curvature
deviation |e''| stays within SAFETY x that band (a geometric set, then bisection; a cap of MAX_APPROACH_S x v). The
reference point runs along the approach by its true arc length (sampled, progress continuous), then on
along the mission path; the leader tracks it with its lean and feed-forward (the chord curvature of
gcs.control.path.reference_curvature, on the combined path).

On by default, planned only where approach_needed says an unplanned start would sweep the slots out
(``[scenario] approach = false`` turns it off; ``bench/generalisation.py --no-approach``,
``bench/scenario_grid.py --no-approach``). Applied by the in-process harness (gcs.lab.closedloop) and by
`gcs run` (gcs.fleet.core.FormationMission, plan_start_approach) at the start of runs without a speed plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .leader_sweep import FORWARD_FRACTION, forward_window, turn_rate_window

#: The approach's curvature deviation keeps within this fraction of the sweep window.
SAFETY = 0.9
#: A side of the band narrower than this fraction of the other is widened to it (else no profile fits).
MIN_SIDE = 0.2
#: The longest approach, in seconds at the formation's speed.
MAX_APPROACH_S = 600.0
#: Largest heading error the lateral profile starts with (beyond it the leader's own law turns it).
MAX_SLOPE = np.tan(np.radians(60.0))
_U = np.linspace(0.0, 1.0, 65)
_SAMPLES = 257


def curvature_band(v, dx, dy, v_lim: float, path_kappa=0.0, forward_fraction: float = FORWARD_FRACTION):
    """(lo, hi), each (B,): the curvatures the leader may fly at speed v (B,) so that every slot (dx, dy)
    ((1 or B, F)) moves within v_lim (or its speed on the path, if more) and keeps forward_fraction of
    its forward speed on the path (path_kappa (B,)) and of v; always contains path_kappa."""
    v = np.reshape(np.asarray(v, dtype=float), (-1, 1))
    k = np.reshape(np.broadcast_to(np.asarray(path_kappa, dtype=float), v[:, 0].shape), (-1, 1))
    rate = v * k
    v_path = np.hypot(v - rate * dy, rate * dx)
    lo, hi = turn_rate_window(v, dx, dy, np.maximum(v_lim, v_path))
    flo, fhi = forward_window(v, dy, forward_fraction * np.minimum(v, v - rate * dy))
    vs = np.maximum(v[:, 0], 1e-9)
    return (np.minimum(np.maximum(lo, flo)[:, 0] / vs, k[:, 0]), np.maximum(np.minimum(hi, fhi)[:, 0] / vs, k[:, 0]))


def _profile(u):
    """h0, h1 and their second derivatives (by u) at u."""
    u2, u3 = u * u, u * u * u
    h0 = 1 - 10 * u3 + 15 * u2 * u2 - 6 * u2 * u3
    h1 = u - 6 * u3 + 8 * u2 * u2 - 3 * u2 * u3
    return h0, h1, -60 * u + 180 * u2 - 120 * u3, -36 * u + 96 * u2 - 60 * u3


def _within_band(e0, m0, d, dk_lo, dk_hi):
    """(K, B) bool: the quintic of length d ((K, B)) keeps its curvature deviation e'' within [-dk_lo, dk_hi]."""
    _, _, a, b = _profile(_U)
    dev = (e0[None, None, :] * a[None, :, None] + (m0 * d)[:, None, :] * b[None, :, None]) / (d * d)[:, None, :]
    return (dev.max(axis=1) <= dk_hi[None, :]) & (dev.min(axis=1) >= -dk_lo[None, :])


#: Bisection steps refining join_distance's D between two neighbours of its geometric set (0: the set's D).
BISECT_STEPS = 10


def join_distance(e0, m0, dk_lo, dk_hi, d_min, d_max):
    """(B,) the shortest D from d_min to d_max (B,) whose profile keeps its curvature deviation e'' within
    [-dk_lo, dk_hi] (B,) (the longest, d_max, where none does): the first of a geometric set that does, then
    refined by bisection (BISECT_STEPS) between it and the set's previous D on the same band test."""
    f = np.geomspace(1.0, 1e3, 61)[:, None]  # (K, 1)
    d = np.minimum(np.minimum(d_min, d_max)[None, :] * f, d_max[None, :])  # (K, B)
    ok = _within_band(e0, m0, d, dk_lo, dk_hi)  # (K, B)
    first = np.where(ok.any(axis=0), np.argmax(ok, axis=0), len(f) - 1)
    cols = np.arange(d.shape[1])
    hi = d[first, cols]
    lo = np.where(ok[first, cols] & (first > 0), d[np.maximum(first - 1, 0), cols], hi)  # the last D that fails
    for _ in range(BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        good = _within_band(e0, m0, mid[None, :], dk_lo, dk_hi)[0]
        hi, lo = np.where(good, mid, hi), np.where(good, lo, mid)
    return hi


#: The "needed" predicate (approach_needed): the settling window the followers have to close the sweep an
#: unplanned start causes, and the fraction of the 2 % tolerance the residual may reach.
SETTLE_WINDOW_S = 60.0
TOLERANCE_PCT = 2.0
NEED_FRACTION = 0.5
#: The pulse profile: ramp length of each pulse as a fraction of its width; split points tried.
RAMP = 0.3
_SPLITS = np.linspace(0.25, 0.75, 11)
_D_STEPS = np.geomspace(1.0, 1e3, 241)
#: The approach keeps every slot moving forward at this fraction of its on-path speed (curvature_band).
APPROACH_FORWARD = 0.5
#: plan_approach's default profile: "pulses" (two trapezoid pulses of e'') or "quintic" (the first version).
PROFILE = "quintic"


def unplanned_sweep_pct(path, x, y, th, v, dx, dy, v_lim: float, lead, v_min: float = 0.0):
    """(B,) the slot error an unplanned start would leave after SETTLE_WINDOW_S, % of slot (worst slot).

    A leader at (x, y, th) (B,) off its path by e0, heading error psi0, steering at the point ``lead`` ahead turns
    first to the intercept heading -atan(e0 / lead), then onto the path: its heading moves by up to
    dpsi = max(|psi_i - psi0|, |psi0|), and each slot D ((1 or B, F)) sweeps by dpsi |D| (dpsi |Dy| along the
    path, dpsi |Dx| across it). Its follower closes that at most within v_lim (behind the slot: along-track
    v_slot + a / t and lateral c / t within v_lim) or, ahead of it, by slowing from v_slot to v_min (a / t <=
    v_slot - v_min): whichever side is slower. The residual after the window, dpsi (1 - W / t_close)+, is a
    fraction of the slot (a rotation by dpsi moves a slot by dpsi |D|)."""
    x, y, th = (np.asarray(a, dtype=float) for a in (x, y, th))
    v = np.broadcast_to(np.asarray(v, dtype=float).reshape(-1), x.shape)
    s0 = path.project(x, y)
    e0 = path.cross_track(x, y)
    psi0 = np.angle(np.exp(1j * (th - path.heading(s0))))
    psi_i = -np.arctan2(e0, np.broadcast_to(lead, x.shape))
    dpsi = np.maximum(np.abs(psi_i - psi0), np.abs(psi0))[:, None]
    rate = (v * path.curvature(s0))[:, None]
    v_slot = np.hypot(v[:, None] - rate * dy, rate * dx)
    a, c = dpsi * np.abs(dy), dpsi * np.abs(dx)
    q = np.maximum(a * a + c * c, 1e-12)
    p = (-v_slot * a + np.sqrt(np.maximum((v_slot * a) ** 2 - q * (v_slot ** 2 - v_lim ** 2), 0.0))) / q
    t_close = np.maximum(1.0 / np.maximum(p, 1e-12), a / np.maximum(v_slot - v_min, 1e-9))
    left = dpsi * np.maximum(0.0, 1.0 - SETTLE_WINDOW_S / t_close)
    return 100.0 * np.where(np.hypot(dx, dy) > 0, left, 0.0).max(axis=1)


def approach_needed(path, x, y, th, v, dx, dy, v_lim: float, lead):
    """(B,) bool: plan the approach where the unplanned start's residual sweep (unplanned_sweep_pct) would
    exceed NEED_FRACTION of the 2 % tolerance; elsewhere the start is as without it."""
    return unplanned_sweep_pct(path, x, y, th, v, dx, dy, v_lim, lead) > NEED_FRACTION * TOLERANCE_PCT


def _ramp3(u):
    return np.maximum(u, 0.0) ** 3 / 6.0


def _pulse(s, s0, s1, order: int):
    """A unit trapezoid on [s0, s1] (ramps RAMP x its width at either end) at s, integrated ``order`` (0 or 2)
    times from s0 (exact: the trapezoid is four ramps)."""
    r = RAMP * (s1 - s0)
    f = (lambda u: np.clip(u, 0.0, None)) if order == 0 else _ramp3
    return (f(s - s0) - f(s - s0 - r) - f(s - s1 + r) + f(s - s1)) / r


def _pulse_amplitudes(e0, m0, d, tau):
    """(A, B) of the two pulses on [0, tau d] and [tau d, d] (arrays broadcast) that bring e = e0, e' = m0
    to e = e' = 0 at d: A a1 + B a2 = -m0, A a1 (d - c1) + B a2 (d - c2) = -(e0 + m0 d)."""
    w1, w2 = tau * d, (1.0 - tau) * d
    a1, a2 = (1.0 - RAMP) * w1, (1.0 - RAMP) * w2
    m1, m2 = a1 * (d - 0.5 * w1), a2 * (0.5 * w2)
    det = a1 * m2 - a2 * m1
    rhs2 = -(e0 + m0 * d)
    return (-m0 * m2 - a2 * rhs2) / det, (a1 * rhs2 + m0 * m1) / det


def pulse_join(e0, m0, dk_lo, dk_hi, d_min, d_max):
    """(D, tau), each (B,): the shortest D (from d_min, a geometric set to d_max) and a split tau for which the
    two-pulse curvature deviation e'' stays within [-dk_lo, dk_hi] (d_max and the best tau where none does)."""
    d = np.minimum(np.minimum(d_min, d_max)[None, :] * _D_STEPS[:, None], d_max[None, :])[:, None, :]  # (K, 1, B)
    tau = _SPLITS[None, :, None]
    amp_a, amp_b = _pulse_amplitudes(e0[None, None, :], m0[None, None, :], d, tau)
    hi, lo = dk_hi[None, None, :], dk_lo[None, None, :]
    over = np.maximum.reduce([amp_a / np.maximum(hi, 1e-15), amp_b / np.maximum(hi, 1e-15),
                              -amp_a / np.maximum(lo, 1e-15), -amp_b / np.maximum(lo, 1e-15)])  # (K, J, B)
    ok = (over <= 1.0).any(axis=1)  # (K, B)
    k = np.where(ok.any(axis=0), np.argmax(ok, axis=0), len(_D_STEPS) - 1)
    cols = np.arange(len(e0))
    return d[k, 0, cols], _SPLITS[np.argmin(over[k, :, cols], axis=1)]


def pulse_offset(sig, e0, m0, d, tau):
    """e(sigma) of the two-pulse profile (sig (N, B); the rest (B,))."""
    amp_a, amp_b = _pulse_amplitudes(e0, m0, d, tau)
    return e0 + m0 * sig + amp_a * _pulse(sig, 0.0, tau * d, 2) + amp_b * _pulse(sig, tau * d, d, 2)

@dataclass(frozen=True)
class Approach:
    """Per row (B,): the approach sampled at its true arc length, then the mission path from ``s_join``."""

    s: np.ndarray  # (N, B) arc length along the approach at the samples
    x: np.ndarray  # (N, B)
    y: np.ndarray
    h: np.ndarray  # (N, B) heading, unwrapped
    s_join: np.ndarray  # (B,) the mission path's arc length where the approach joins it
    path: object

    @property
    def length(self) -> np.ndarray:
        return self.s[-1]

    def pose(self, s):
        """(x, y, heading) at arc lengths s ((T, B)) of the combined path."""
        s = np.asarray(s, dtype=float)
        sp = self.s_join + (s - self.length)
        px, py = self.path.point(sp)
        x, y = np.array(np.broadcast_to(px, s.shape)), np.array(np.broadcast_to(py, s.shape))
        h = np.array(np.broadcast_to(self.path.heading(sp), s.shape))
        for b in range(s.shape[-1]):
            on = s[..., b] < self.length[b]
            if on.any():
                q = s[..., b][on]
                x[..., b][on] = np.interp(q, self.s[:, b], self.x[:, b])
                y[..., b][on] = np.interp(q, self.s[:, b], self.y[:, b])
                h[..., b][on] = np.interp(q, self.s[:, b], self.h[:, b])
        return x, y, h

    def reference(self, s_ref, window_m):
        """(rx, ry, kappa) at reference arc lengths s_ref ((T, B)): kappa the chord curvature from the
        nominal leader place s_ref - window_m (gcs.control.path.reference_curvature)."""
        ax, ay, _ = self.pose(s_ref)
        bx, by, bh = self.pose(s_ref - window_m)
        lean = np.angle(np.exp(1j * (np.arctan2(ay - by, ax - bx) - bh)))
        return ax, ay, 2.0 * np.sin(lean) / np.maximum(np.hypot(ax - bx, ay - by), 1e-9)


def plan_approach(path, x, y, th, v, dx, dy, v_lim: float, d_min, profile: str | None = None) -> Approach:
    """The approach of leaders at (x, y, th) (B,) moving at v (B,) onto ``path`` (its point / heading /
    curvature / project / cross_track take arrays whose last axis is B), slots (dx, dy) ((1 or B, F))
    within v_lim; no shorter than d_min (B,) (the leader's look-ahead). ``profile``: "pulses" (two trapezoid
    pulses of e'') or "quintic" (the first version, kept for the comparison); None: PROFILE."""
    x, y, th = (np.asarray(a, dtype=float) for a in (x, y, th))
    v = np.broadcast_to(np.asarray(v, dtype=float).reshape(-1), x.shape)
    s0 = path.project(x, y)
    k0 = path.curvature(s0)
    lo, hi = curvature_band(v, dx, dy, v_lim, k0, APPROACH_FORWARD)
    up, down = np.maximum(hi - k0, 0.0), np.maximum(k0 - lo, 0.0)
    floor = MIN_SIDE * np.maximum(up, down)  # a side pinned at the path's curvature (a slot at its limit there)
    dk_lo, dk_hi = SAFETY * np.maximum(down, floor), SAFETY * np.maximum(up, floor)
    e0 = path.cross_track(x, y)
    m0 = np.clip(np.tan(np.angle(np.exp(1j * (th - path.heading(s0))))), -MAX_SLOPE, MAX_SLOPE)
    d_lo = np.broadcast_to(d_min, x.shape).astype(float)
    sig = np.linspace(0.0, 1.0, _SAMPLES)[:, None]
    if (PROFILE if profile is None else profile) == "quintic":
        d = join_distance(e0, m0, dk_lo, dk_hi, d_lo, MAX_APPROACH_S * v)
        h0, h1, _, _ = _profile(sig)
        e = e0 * h0 + m0 * d * h1
    else:
        d, tau = pulse_join(e0, m0, dk_lo, dk_hi, d_lo, MAX_APPROACH_S * v)
        e = pulse_offset(sig * d, e0, m0, d, tau)
    sig = sig * d[None, :]  # (N, B)
    px, py = path.point(s0 + sig)
    ph = path.heading(s0 + sig)
    ax, ay = px - e * np.sin(ph), py + e * np.cos(ph)
    seg = np.hypot(np.diff(ax, axis=0), np.diff(ay, axis=0))
    s = np.concatenate([np.zeros((1, len(x))), np.cumsum(seg, axis=0)])
    first = np.arctan2(ay[1] - ay[0], ax[1] - ax[0])[None, :]
    hd = np.unwrap(np.concatenate([first, _mid_headings(ax, ay), ph[-1:]]), axis=0)
    return Approach(s, ax, ay, hd, s0 + d, path)


def _mid_headings(ax, ay):
    """Headings at the inner samples: the direction of the chord between each sample's neighbours."""
    return np.arctan2(ay[2:] - ay[:-2], ax[2:] - ax[:-2])


@dataclass(frozen=True)
class StartApproach:
    """The live mission's approach (gcs.fleet.core.FormationMission, `gcs run`): planned once from the leader's
    pose at mission start, as the in-process harness plans it; the reference's arc length s runs along the
    approach, then on along the path (``path_s``); ``joined`` once the leader's nominal place s - ref_lead is
    past the join."""

    plan: Approach
    ref_lead: float

    @property
    def join_s(self) -> float:
        """Length of the approach (units)."""
        return float(self.plan.length[0])

    def joined(self, s: float) -> bool:
        return s - self.ref_lead >= self.join_s

    def path_s(self, s: float) -> float:
        """The mission path's arc length of the combined path's s (past the join; before it, the place on the
        path the approach offsets)."""
        return float(self.plan.s_join[0]) + float(s) - self.join_s

    def reference(self, s_ref):
        """(rx, ry, kappa), each (1,), at the reference's arc length s_ref (1,)."""
        rx, ry, k = self.plan.reference(np.reshape(np.asarray(s_ref, dtype=float), (1, 1)), np.array([[self.ref_lead]]))
        return rx[0], ry[0], k[0]


def plan_start_approach(path, x: float, y: float, th: float, v_d: float, offsets_x, offsets_y, v_lim: float,
                        ref_lead: float):
    """(StartApproach or None, a one-line statement): the approach of a leader at (x, y, th) whose followers'
    slots are offsets_x / offsets_y ((R,), the leader's first) where approach_needed says so, else None."""
    one = (np.array([float(x)]), np.array([float(y)]), np.array([float(th)]), np.array([float(v_d)]))
    dx, dy = np.asarray(offsets_x, dtype=float)[None, 1:], np.asarray(offsets_y, dtype=float)[None, 1:]
    lead = np.array([float(ref_lead)])
    left = float(unplanned_sweep_pct(path, *one, dx, dy, v_lim, lead)[0])
    if left <= NEED_FRACTION * TOLERANCE_PCT:
        return None, (f"start approach not needed (predicted slot sweep after {SETTLE_WINDOW_S:g} s: {left:.2f} % "
                      f"of slot <= {NEED_FRACTION * TOLERANCE_PCT:g})")
    ap = StartApproach(plan_approach(path, *one, dx, dy, v_lim, lead), float(ref_lead))
    return ap, (f"start approach planned (predicted slot sweep {left:.2f} % of slot): joins the path after "
                f"{ap.join_s:.0f} units ({ap.join_s / max(float(v_d), 1e-9):.0f} s)")
