"""Formation controllers on one interface: the paper's fuzzy pair and a classical baseline.

Both take poses of shape (B, R) — B independent formations (B = 1 normally,
B = population size when tuning) of R robots, robot 0 being the leader — plus
the leader's reference point (B,), and return limited (v, omega) setpoints of
shape (B, R). Pure: time and state are parameters, nothing is read or kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .actuator import ActuatorModel
from .angles import wrap_angle
from .follower import FollowerState, RejoinParams, feed_forward, follower_step, formation_errors
from .fuzzy import MamdaniEngine, SurfaceTable, load_rulebase
from .gains import DEFAULT_GAINS, Gains
from .leader import LeaderState, heading_error, leader_step

RULES_DIR = Path(__file__).resolve().parent / "rules"


@dataclass(frozen=True)
class Formation:
    offsets_x: np.ndarray  # (R,), offsets_x[0] == 0 (leader)
    offsets_y: np.ndarray
    v_d: float
    actuator: ActuatorModel


@dataclass(frozen=True)
class FormationState:
    leader: object
    follower: object


def _engines(leader_rules=None, follower_rules=None):
    lr = load_rulebase(leader_rules or RULES_DIR / "leader.toml")
    fr = load_rulebase(follower_rules or RULES_DIR / "follower.toml")
    return MamdaniEngine(lr), MamdaniEngine(fr)


class FuzzyFormationController:
    name = "fuzzy"

    def __init__(self, formation: Formation, gains: Gains = DEFAULT_GAINS, leader_rules=None, follower_rules=None,
                 surface: bool = False, rejoin: RejoinParams | None = RejoinParams()):
        self.rejoin = rejoin
        self.formation = formation
        self.gains = gains
        self.leader_engine, self.follower_engine = _engines(leader_rules, follower_rules)
        self._lev = self._fev = None
        if surface:
            self._lev = SurfaceTable(self.leader_engine, 361).evaluate
            self._fev = SurfaceTable(self.follower_engine, 61).evaluate

    def initial_state(self, batch: int) -> FormationState:
        r = len(self.formation.offsets_x)
        return FormationState(LeaderState.initial((batch, 1)), FollowerState.initial((batch, r - 1)))

    def step(self, now_s, x, y, th, ref_x, ref_y, v_prev, state: FormationState, dt_s: float, ref_curvature=None):
        f = self.formation
        act = f.actuator
        g = self.gains
        lg = _slice_gains(g)
        delta1, ls = leader_step(x[:, :1], y[:, :1], th[:, :1], ref_x[:, None], ref_y[:, None], state.leader,
                                 lg, self.leader_engine, self._lev,
                                 0.0 if ref_curvature is None else ref_curvature[:, None], act.wheelbase)
        v1 = np.full_like(delta1, f.v_d)
        w1 = act.turn_rate(v1, delta1)
        v1, w1 = act.limit(v1, w1, v_prev[:, :1], dt_s)
        if x.shape[1] == 1:
            return v1, w1, FormationState(ls, state.follower)
        v2, delta2, wff, fs = follower_step(
            (x[:, :1], y[:, :1], th[:, :1]), (v1, w1), (x[:, 1:], y[:, 1:], th[:, 1:]),
            (f.offsets_x[None, 1:], f.offsets_y[None, 1:]), state.follower, lg, self.follower_engine, f.v_d,
            self._fev, self.rejoin,
        )
        w2 = wff + act.turn_rate(np.clip(v2, act.min_speed, act.max_speed), delta2)
        v2, w2 = act.limit(v2, w2, v_prev[:, 1:], dt_s)
        return np.concatenate([v1, v2], axis=1), np.concatenate([w1, w2], axis=1), FormationState(ls, fs)


def _slice_gains(g: Gains) -> Gains:
    """Gains as (B, 1) columns when they are per-formation arrays (tuning), else as is."""
    vals = {}
    for k, v in g.__dict__.items():
        v = np.asarray(v, dtype=float)
        vals[k] = v.reshape(-1, 1) if v.ndim == 1 else v
    return Gains(**vals)


@dataclass(frozen=True)
class BaselineParams:
    """Classical baseline. Leader: pure pursuit of the same reference point,
    omega = 2 v sin(alpha) / L_d. Followers: ArduPilot Rover Follow mode's
    proportional offset law, v_des = v_slot + FOLL_POS_P * (slot - position),
    steered by a proportional heading loop on the direction of v_des."""

    foll_pos_p: float = 0.1  # 1/s, ArduPilot FOLL_POS_P default
    heading_p: float = 1.0  # 1/s
    min_lookahead: float = 1.0  # units


class BaselineFormationController:
    name = "baseline"

    def __init__(self, formation: Formation, params: BaselineParams = BaselineParams()):
        self.formation = formation
        self.params = params

    def initial_state(self, batch: int):
        return None

    def step(self, now_s, x, y, th, ref_x, ref_y, v_prev, state, dt_s: float, ref_curvature=None):
        f, p, act = self.formation, self.params, self.formation.actuator
        alpha = heading_error(x[:, :1], y[:, :1], th[:, :1], ref_x[:, None], ref_y[:, None])
        ld = np.maximum(np.hypot(ref_x[:, None] - x[:, :1], ref_y[:, None] - y[:, :1]), p.min_lookahead)
        v1 = np.full_like(alpha, f.v_d)
        w1 = 2.0 * v1 * np.sin(alpha) / ld
        v1, w1 = act.limit(v1, w1, v_prev[:, :1], dt_s)
        if x.shape[1] == 1:
            return v1, w1, None
        dx, dy = f.offsets_x[None, 1:], f.offsets_y[None, 1:]
        x1, y1, th1 = x[:, :1], y[:, :1], th[:, :1]
        c, s = np.cos(th1), np.sin(th1)
        slot_x = x1 + dx * c - dy * s
        slot_y = y1 + dx * s + dy * c
        v_slot, dth = feed_forward(v1, w1, dx, dy)
        vx = v_slot * np.cos(th1 + dth) + p.foll_pos_p * (slot_x - x[:, 1:])
        vy = v_slot * np.sin(th1 + dth) + p.foll_pos_p * (slot_y - y[:, 1:])
        hd = np.arctan2(vy, vx)
        herr = wrap_angle(hd - th[:, 1:])
        v2 = np.hypot(vx, vy) * np.maximum(np.cos(herr), 0.0)
        w2 = w1 + p.heading_p * herr
        v2, w2 = act.limit(v2, w2, v_prev[:, 1:], dt_s)
        return np.concatenate([v1, v2], axis=1), np.concatenate([w1, w2], axis=1), None


__all__ = [
    "Formation", "FuzzyFormationController", "BaselineFormationController", "BaselineParams",
    "formation_errors",
]
