"""Feasibility and speed planning along a path, for a rigid formation (pure, arrays in, arrays out).

A formation whose leader moves at speed v on a path of curvature k turns at omega = v * k; the slot at
(Dx, Dy) in the leader's body frame moves at

    v_slot = v * hypot(1 - k * Dy, k * Dx)          (= v * (R - Dy) / R on an arc of radius R when Dx = 0)

on a path of curvature k / hypot(1 - k Dy, k Dx). Along the path (sampled every ``step_m`` of the
leader's arc length) each slot is checked against the vehicle limits:

* speed: v_slot <= max_speed and v_slot >= min_speed, turn rate: v * |k| <= max_turn_rate -- these give
  a band [v_lo(s), v_hi(s)] for the formation speed v (v_hi keeps HEADROOM = 80 % of max_speed and
  max_turn_rate, so that a follower has speed left to correct its slot error);
* steering: the slot's path curvature needs atan(wheelbase * k_slot) <= max_steer -- no speed helps.

The planned speed is min(v_d, v_hi) lowered further so that it changes by at most the acceleration limit
(a forward and a backward pass of v^2 <= v_prev^2 + 2 a ds, with a = max_accel / the fastest slot's
factor, so that every slot keeps within max_accel) into and out of each slow stretch. Where the band is
empty, or the acceleration-limited speed falls below v_lo, or a slot cannot steer the curvature, the
path is refused: :class:`InfeasiblePath` names the segment and the slot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["InfeasiblePath", "SpeedPlan", "VehicleBounds", "plan_speed", "segment_name", "slot_factors"]

MAX_SAMPLES = 200_000   #: the path is sampled at most this often (the step grows on very long missions)
HEADROOM = 0.8          #: the plan keeps every slot within this share of max_speed and max_turn_rate: the
                        #: rest is the followers' authority to correct their slot error


class InfeasiblePath(ValueError):
    """No formation speed makes a slot feasible somewhere on the path; the message names segment and slot."""


@dataclass(frozen=True)
class VehicleBounds:
    """The limits the plan respects (units, units/s, rad/s, units/s^2, rad)."""

    min_speed: float
    max_speed: float
    max_turn_rate: float
    max_accel: float
    wheelbase: float
    max_steer_rad: float

    @classmethod
    def of(cls, actuator) -> "VehicleBounds":
        a = actuator
        return cls(a.min_speed, a.max_speed, a.max_turn_rate, a.max_accel, a.wheelbase, a.max_steer_rad)


@dataclass(frozen=True, eq=False)
class Stretch:
    """A stretch of the path where the formation slows down below v_d."""

    s_from: float
    s_to: float
    segment: str
    slot: str
    slot_speed_at_v_d: float     # what the limiting slot would need at v_d
    v_min: float                 # the lowest planned formation speed on the stretch

    def text(self, v_d: float) -> str:
        return (f"{self.segment}, s {self.s_from:.0f}..{self.s_to:.0f}: slot {self.slot} would need "
                f"{self.slot_speed_at_v_d:.3g} units/s at v_d {v_d:g}; formation slowed to {self.v_min:.3g}")

    def as_dict(self) -> dict:
        return {"segment": self.segment, "s_from": self.s_from, "s_to": self.s_to, "slot": self.slot,
                "slot_speed_at_v_d": self.slot_speed_at_v_d, "v_min": self.v_min}


@dataclass(frozen=True, eq=False)
class SpeedPlan:
    """The planned formation (leader) speed v over the leader's arc length s (a sampled profile)."""

    s: np.ndarray          # (M,) increasing
    v: np.ndarray          # (M,) > 0
    v_d: float
    stretches: tuple[Stretch, ...]

    @property
    def constant(self) -> bool:
        """True when the plan is v_d everywhere (the mission runs as without a plan)."""
        return not self.stretches

    def speed(self, s):
        """Planned speed at leader arc length s (held constant beyond the sampled range)."""
        return np.interp(s, self.s, self.v)

    def _time(self):
        ds = np.diff(self.s)
        return np.r_[0.0, np.cumsum(2.0 * ds / (self.v[1:] + self.v[:-1]))]

    def advance(self, s_start: float, t):
        """Leader arc length after time t (array) from s_start, moving at the planned speed."""
        tt = self._time()
        t = np.asarray(t, dtype=float)
        s0 = float(np.clip(s_start, self.s[0], self.s[-1]))
        before = float(s_start) - s0                      # start before the grid: at v[0] until it
        t_before = max(-before, 0.0) / self.v[0]
        t0 = float(np.interp(s0, self.s, tt)) - t_before
        q = t0 + t
        s = np.interp(q, tt, self.s)
        s = np.where(q < 0, self.s[0] + q * self.v[0], s)
        return np.where(q > tt[-1], self.s[-1] + (q - tt[-1]) * self.v[-1], s)

    def summary(self) -> dict:
        return {"v_d": self.v_d, "v_min": float(self.v.min()), "slowed": bool(self.stretches),
                "stretches": [st.as_dict() for st in self.stretches]}


def slot_factors(kappa, offsets_x, offsets_y):
    """hypot(1 - k Dy, k Dx): slot speed / formation speed, (M,) curvatures x (R,) slots -> (M, R)."""
    k = np.asarray(kappa, dtype=float)[:, None]
    return np.hypot(1.0 - k * np.asarray(offsets_y, dtype=float)[None, :], k * np.asarray(offsets_x, dtype=float)[None, :])


def segment_name(path, s: float) -> str:
    """A name for the part of ``path`` at arc length s, for messages."""
    names = getattr(path, "names", None)
    if names:
        return names[int(path.segment_index(s))]
    r = getattr(path, "radius", None)
    return f"the arc (r={r:g})" if r is not None else "the line"


def _bands(kappa, offsets_x, offsets_y, v_d: float, lim: VehicleBounds, headroom: float = 1.0):
    """(f (U, R), inv (M,), v_lo (M,), v_hi (M,), steering-infeasible (U, R)); v_hi keeps ``headroom`` of the
    limits. Computed once per distinct curvature (U of them; a path of lines and arcs has a handful): row
    ``inv[i]`` of ``f`` and of the steering mask is sample i's (the (M, R) matrices of every sample and
    slot cost ~9 s at 1000 slots on a one-hour line)."""
    ku, inv = np.unique(np.asarray(kappa, dtype=float), return_inverse=True)
    f = slot_factors(ku, offsets_x, offsets_y)
    k = np.abs(ku)
    with np.errstate(divide="ignore", invalid="ignore"):
        k_slot = np.where(f > 0, k[:, None] / f, np.inf)
        hi = np.min(np.where(f > 0, lim.max_speed / f, np.inf), axis=1)
        hi = np.minimum(hi, np.where(k > 0, lim.max_turn_rate / k, np.inf))
        hi = np.minimum(v_d, headroom * hi)
        lo = np.max(np.where(f > 0, lim.min_speed / f, np.where(lim.min_speed > 0, np.inf, 0.0)), axis=1)
    steer_bad = np.arctan(lim.wheelbase * k_slot) > lim.max_steer_rad + 1e-12
    inv = inv.reshape(-1)
    return f, inv, lo[inv], hi[inv], steer_bad


def _accel_limit(v, ds: float, a: float):
    """Forward and backward passes of v_i^2 <= v_{i-1}^2 + 2 a ds (a Python loop over samples: only when
    the profile has a slow stretch; vectorised it would be a running min of a non-linear recurrence)."""
    v = v.copy()
    step = 2.0 * a * ds
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + step))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + step))
    return v


def plan_span(path, s0: float, ref_lead: float, v_d: float, duration_s: float) -> tuple[float, float]:
    """The leader arc lengths [s_from, s_to] a mission's speed plan covers: from ``ref_lead`` behind ``s0``
    (the leader's projection at the start) to where the reference is after ``duration_s`` at ``v_d``; a
    path with an end (a SegmentPath) all of it as well (a mission may run longer)."""
    from .path import SegmentPath

    s_from, s_to = s0 - ref_lead, s0 + v_d * duration_s + ref_lead
    if isinstance(path, SegmentPath):
        s_from, s_to = min(s_from, 0.0), max(s_to, path.length + ref_lead)
    return s_from, s_to


def plan_speed(path, offsets_x, offsets_y, slot_names, v_d: float, lim: VehicleBounds, s_from: float,
               s_to: float, step_m: float = 1.0) -> SpeedPlan:
    """The speed plan for the leader's arc length in [s_from, s_to]; raises InfeasiblePath."""
    if not v_d <= lim.max_speed:
        raise InfeasiblePath(f"v_d {v_d:g} is above the vehicle max_speed {lim.max_speed:g}")
    span = max(float(s_to) - float(s_from), step_m)
    n = int(min(MAX_SAMPLES, math.ceil(span / step_m))) + 1
    s = np.linspace(float(s_from), float(s_from) + span, n)
    kappa = np.broadcast_to(np.asarray(path.curvature(s), dtype=float), s.shape)
    fu, inv, lo, hi, steer_u = _bands(kappa, offsets_x, offsets_y, v_d, lim, HEADROOM)
    f = _Rows(fu, inv)
    names = list(slot_names)
    if steer_u.any():
        i = int(np.argmax(steer_u.any(axis=1)[inv]))  # the first sample (then slot) that cannot steer
        j = int(np.argmax(steer_u[inv[i]]))
        raise InfeasiblePath(
            f"{segment_name(path, s[i])} at s = {s[i]:.0f}: slot {names[j]} ({offsets_x[j]:g}, {offsets_y[j]:g}) "
            f"would turn on a radius of {f[i][j] / abs(kappa[i]):.3g} units, tighter than its steering allows "
            f"({lim.wheelbase / math.tan(lim.max_steer_rad):.3g}); no speed helps")
    _check_band(path, s, lo, hi, f, names, offsets_x, offsets_y, kappa, lim, "")
    v = hi
    if np.any(hi < v_d):
        v = _accel_limit(hi, float(s[1] - s[0]), lim.max_accel / max(float(fu.max()), 1.0))
        _check_band(path, s, lo, v, f, names, offsets_x, offsets_y, kappa, lim, " once slowed within max_accel")
    return SpeedPlan(s, v, float(v_d), _stretches(path, s, v, v_d, f, names, hi < v_d - 1e-9))


class _Rows:
    """The slot factors of sample i as ``f[i]`` (R,), from the rows of the distinct curvatures."""

    def __init__(self, fu, inv) -> None:
        self.fu, self.inv = fu, inv

    def __getitem__(self, i):
        return self.fu[self.inv[i]]


def _check_band(path, s, lo, hi, f, names, dx, dy, kappa, lim, why: str) -> None:
    bad = lo > hi + 1e-9
    if not bad.any():
        return
    i = int(np.argmax(bad))
    j = int(np.argmax(np.where(f[i] > 0, lim.min_speed / np.maximum(f[i], 1e-300), np.inf)))
    turn = abs(kappa[i]) * lo[i]
    raise InfeasiblePath(
        f"{segment_name(path, s[i])} at s = {s[i]:.0f}: slot {names[j]} ({dx[j]:g}, {dy[j]:g}) cannot be held"
        f"{why}: it needs a formation speed >= {lo[i]:.3g} (its min_speed {lim.min_speed:g}) but the limits allow "
        f"<= {hi[i]:.3g} (max_speed {lim.max_speed:g}, turn rate {turn:.3g} vs max_turn_rate {lim.max_turn_rate:g})")


def _stretches(path, s, v, v_d: float, f, names, limited) -> tuple[Stretch, ...]:
    """The slow stretches (ramps included), each named by the segments that limit it (``limited``: where
    v_d itself does not fit) and the slot that needs the most speed there."""
    slow = v < v_d - 1e-9
    if not slow.any():
        return ()
    edges = np.flatnonzero(np.diff(np.r_[0, slow.astype(np.int8), 0]))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        i = a + int(np.argmin(v[a:b]))
        j = int(np.argmax(f[i]))
        idx = a + np.flatnonzero(limited[a:b])
        segs = list(dict.fromkeys(segment_name(path, s[k]) for k in (idx[::max(1, len(idx) // 50)] if len(idx) else [i])))
        if len(idx):
            last = segment_name(path, s[idx[-1]])
            segs += [] if last in segs else [last]
        seg = segs[0] if len(segs) == 1 else f"{segs[0]} to {segs[-1]}"
        out.append(Stretch(float(s[a]), float(s[b - 1]), seg, names[j], float(v_d * f[i][j]), float(v[i])))
    return tuple(out)


def min_feasible_radius(offsets_x, offsets_y, v_d: float, lim: VehicleBounds) -> float:
    """The smallest radius of an arc, turning either way, on which the plan keeps v_d (every slot within
    HEADROOM of the limits): the fillet radius a waypoint route gets by default. Bisection on a log scale."""
    def ok(r: float) -> bool:
        k = np.array([1.0 / r, -1.0 / r])
        _, _, lo, hi, steer_bad = _bands(k, offsets_x, offsets_y, v_d, lim, HEADROOM)
        return bool(not steer_bad.any() and np.all(hi >= v_d - 1e-12) and np.all(lo <= hi))

    lo_r, hi_r = 1e-3, 1e8
    if not ok(hi_r):
        raise InfeasiblePath(f"no turn radius up to {hi_r:g} keeps every slot within the limits at v_d {v_d:g}")
    for _ in range(80):
        mid = math.sqrt(lo_r * hi_r)
        lo_r, hi_r = (lo_r, mid) if ok(mid) else (mid, hi_r)
    return float(hi_r * (1 + 1e-9))
