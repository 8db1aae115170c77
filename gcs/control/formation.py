"""Formation controllers on one interface: the paper's fuzzy pair and a classical baseline.

Both take poses of shape (B, R) — B independent formations (B = 1 normally,
B = population size when tuning) of R robots, robot 0 being the leader — plus
the leader's reference point (B,) and optionally the leader's speed per
formation (B,) (default the formation's v_d: a speed governor passes its own),
and return limited (v, omega) setpoints of shape (B, R). Pure: time and state
are parameters, nothing is read or kept.

:meth:`FuzzyFormationController.step` is the one fuzzy formation step: the
fleet's tick, the in-process closed loop, the GA's fitness and the exploration
loop all call it. What makes it cheap is done once, not per step: gains sliced
to (B, 1) columns when they are set, the surface tables (and the follower's
odd-part table) built at construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .actuator import ActuatorModel
from .angles import wrap_angle
from .follower import (FOLLOWER_INPUTS, FOLLOWER_OUTPUTS, FOLLOWER_SYMMETRY, FollowerState, RejoinParams, feed_forward, follower_step,
                       formation_errors)
from .fuzzy import MamdaniEngine, RuleFileError, SurfaceTable, load_rulebase
from .gains import DEFAULT_GAINS, Gains
from .follower_columns import expand, expand_gains, expand_rejoin
from .follower_table import FOLLOWER_TABLE_POINTS, load_or_build
from .leader_table import load_or_build as leader_table
from .scale import formation_length_scale, length_ratio
from .leader_sweep import limit_turn_rate
from .motion_frame import path_motion_offset
from .leader import LEADER_INPUTS, LEADER_OUTPUTS, LeaderState, heading_error, leader_step

RULES_DIR = Path(__file__).resolve().parent / "rules"


@dataclass(frozen=True)
class Formation:
    offsets_x: np.ndarray  # (R,), offsets_x[0] == 0 (leader); or (B, R): one formation per batch row
    offsets_y: np.ndarray
    v_d: float  # or a (B, 1) column: one speed per batch row
    actuator: ActuatorModel
    length_scale: float | None = None  # units; None: the nearest slot's distance (gcs.control.scale)
    damping_horizon_s: float = 0.0  # the follower's K_dEy term looks this far ahead (gcs.control.scale)
    along_damping_horizon_s: float = 0.0  # and its K_dEx term (along track)
    slot_frame: bool = False  # slots read in frames that turn no faster than they can be followed (slot_frame.py)
    leader_sweep: float | None = None  # the leader turns no faster than its slots can follow (leader_sweep.py)
    motion_frame: bool = False  # the follower's errors along / across its slot's motion (motion_frame.py)

    @property
    def length_ratio(self) -> float:
        """The formation's length scale over the paper's (1.0 at the paper's scale)."""
        ls = self.length_scale if self.length_scale is not None else formation_length_scale(self.offsets_x,
                                                                                              self.offsets_y)
        return length_ratio(ls)

    @property
    def frames_name(self) -> str:
        """In which frame the followers read their errors (what `gcs simulate` and `gcs run` print)."""
        name = ("errors along / across the slot's motion (motion frame; eq. 8 on a straight path)"
                if self.motion_frame else "eq. 8's errors in the leader's body frame (the paper's)")
        if self.slot_frame:
            name += ", slot frames"
        if self.leader_sweep is not None:
            name += f", leader sweep limit {self.leader_sweep:g}"
        return name


@dataclass(frozen=True)
class FormationState:
    leader: LeaderState
    follower: FollowerState


def _engines(leader_rules=None, follower_rules=None):
    lr = load_rulebase(leader_rules or RULES_DIR / "leader.toml")
    fr = load_rulebase(follower_rules or RULES_DIR / "follower.toml")
    return MamdaniEngine(lr), MamdaniEngine(fr)


def fuzzy_function(evaluate, inputs: tuple[str, ...], outputs: tuple[str, ...]):
    """A dict -> dict evaluator on (N,) arrays (MamdaniEngine.evaluate, the scikit-fuzzy
    reference) as the positional function the controllers call: (in_1, ...) in the
    order ``inputs``, arrays of one shape -> [out_1, ...] in the order ``outputs``."""

    def fuzzy(*xs):
        shape = np.shape(xs[0])
        r = evaluate({n: np.ravel(x) for n, x in zip(inputs, xs)})
        return [r[k].reshape(shape) for k in outputs]

    return fuzzy


def odd_function(fuzzy):
    """The odd part (F(in) - F(-in)) / 2 of a positional fuzzy function, in one call of F on [in, -in]."""

    def odd(*xs):
        shape = np.shape(xs[0])
        n = int(np.prod(shape))
        both = fuzzy(*(np.concatenate([np.ravel(x), -np.ravel(x)]) for x in xs))
        return [(0.5 * (b[:n] - b[n:])).reshape(shape) for b in both]

    return odd


def group_function(fuzzy, group):
    """The average over ``group`` of a positional fuzzy function, in one call of F on all the
    transformed inputs: G(in) = mean_g s_out(g) * F(s_in(g) * in); ``group`` as
    gcs.control.follower.FOLLOWER_SYMMETRY (signs in the function's input and output orders)."""
    group = tuple(group)

    def averaged(*xs):
        shape = np.shape(xs[0])
        n = int(np.prod(shape))
        flat = [np.ravel(x) for x in xs]
        outs = fuzzy(*(np.concatenate([s[i] * f for s, _ in group]) for i, f in enumerate(flat)))
        res = []
        for o, y in enumerate(outs):
            acc = group[0][1][o] * y[:n]
            for j in range(1, len(group)):
                acc = acc + group[j][1][o] * y[j * n:(j + 1) * n]
            res.append((acc / len(group)).reshape(shape))
        return res

    return averaged


def _table_function(table: SurfaceTable, inputs: tuple[str, ...], outputs: tuple[str, ...]):
    """``table.interpolate`` taking ``inputs`` and returning ``outputs`` in the given orders."""
    names, outs = table.names, tuple(table.tables)
    if (names, outs) == (inputs, outputs):
        return table.interpolate
    perm, opos = [inputs.index(n) for n in names], [outs.index(k) for k in outputs]
    return lambda *xs: (lambda r: [r[j] for j in opos])(table.interpolate(*(xs[p] for p in perm)))




def follower_table(engine: MamdaniEngine, points: int = FOLLOWER_TABLE_POINTS) -> SurfaceTable:
    """The follower's symmetrised surface table (FOLLOWER_SYMMETRY average of the Table II surface):
    the shipped one when it fits the rule base (gcs.control.follower_table), else built here."""
    return load_or_build(engine, points)


def _check_variables(rb, inputs, outputs, role: str) -> None:
    if sorted(rb.input_names) != sorted(inputs) or not set(outputs) <= set(rb.output_names):
        raise RuleFileError(f"{rb.source}: a {role} rule base needs inputs {list(inputs)} and outputs "
                            f"{list(outputs)}, it has {list(rb.input_names)} -> {list(rb.output_names)}")


class FuzzyFormationController:
    """The paper's fuzzy leader (Table I) and followers (Table II), one step for B formations.

    ``surface=True``: the rule bases are read from tables built once (leader 361^2,
    follower's odd part 61^3, gcs.control.fuzzy.SurfaceTable); otherwise the exact
    Mamdani engine. The fuzzy functions are the attributes ``leader_fuzzy`` and
    ``follower_odd`` (positional, see :func:`fuzzy_function`); a caller may replace
    them (bench/tuning.py puts scikit-fuzzy there). ``gains`` may be set at any
    time: per-formation arrays (B,) are sliced to (B, 1) columns once, when set."""

    def __init__(self, formation: Formation, gains: Gains = DEFAULT_GAINS, leader_rules=None, follower_rules=None,
                 surface: bool = False, rejoin: RejoinParams | None = RejoinParams()):
        self.rejoin = rejoin
        self.formation = formation
        self.gains = gains
        self.leader_engine, self.follower_engine = _engines(leader_rules, follower_rules)
        _check_variables(self.leader_engine.rulebase, LEADER_INPUTS, LEADER_OUTPUTS, "leader")
        _check_variables(self.follower_engine.rulebase, FOLLOWER_INPUTS, FOLLOWER_OUTPUTS, "follower")
        if surface:
            self.leader_fuzzy = _table_function(leader_table(self.leader_engine, 361), LEADER_INPUTS, LEADER_OUTPUTS)
            self.follower_odd = _table_function(follower_table(self.follower_engine), FOLLOWER_INPUTS,
                                                FOLLOWER_OUTPUTS)
        else:
            self.leader_fuzzy = fuzzy_function(self.leader_engine.evaluate, LEADER_INPUTS, LEADER_OUTPUTS)
            self.follower_odd = group_function(
                fuzzy_function(self.follower_engine.evaluate, FOLLOWER_INPUTS, FOLLOWER_OUTPUTS), FOLLOWER_SYMMETRY)
        self.engine_name = (f"surface tables (leader 361^2, follower {FOLLOWER_TABLE_POINTS}^3)" if surface
                            else "exact Mamdani engine")

    @property
    def formation(self) -> Formation:
        return self._formation

    @formation.setter
    def formation(self, f: Formation) -> None:
        self._formation = f
        # the followers' slots, (1, F) each, or (B, F) when the offsets are per formation (B, R)
        self._slots = (np.atleast_2d(f.offsets_x)[:, 1:], np.atleast_2d(f.offsets_y)[:, 1:])
        self._ratio = f.length_ratio
        self._rejoin_scaled = None if self._rejoin is None else self._rejoin.scaled(self._ratio, f.actuator.max_speed)
        self._expanded = None

    @property
    def rejoin(self) -> RejoinParams | None:
        """The rejoin supervisor's parameters as used, default radii resolved for this formation."""
        return self._rejoin_scaled

    @rejoin.setter
    def rejoin(self, p: RejoinParams | None) -> None:
        self._rejoin = p
        if hasattr(self, "_ratio"):
            self._rejoin_scaled = None if p is None else p.scaled(self._ratio, self._formation.actuator.max_speed)
            self._expanded = None

    @property
    def gains(self) -> Gains:
        return self._gains

    @gains.setter
    def gains(self, g: Gains) -> None:
        self._gains = g
        self._columns = _slice_gains(g)
        self._expanded = None

    def _follower_columns(self, shape):
        """The follower law's gains, v_d, rejoin parameters and length ratio with their (B, 1) columns expanded to
        the followers' ``shape`` (gcs.control.follower_columns), kept until the gains, formation or rejoin change."""
        if self._expanded is None or self._expanded[0] != shape:
            self._expanded = (shape, (expand_gains(self._columns, shape), expand(self._formation.v_d, shape),
                                      expand_rejoin(self._rejoin_scaled, shape), expand(self._ratio, shape)))
        return self._expanded[1]

    def initial_state(self, batch: int) -> FormationState:
        r = np.shape(self.formation.offsets_x)[-1]
        return FormationState(LeaderState.initial((batch, 1)), FollowerState.initial((batch, r - 1)))

    def step(self, now_s, x, y, th, ref_x, ref_y, v_prev, state: FormationState, dt_s: float, ref_curvature=None,
             v_lead=None):
        """One control step of B formations: poses and v_prev (B, R), reference point (B,),
        ``ref_curvature`` (B,) or None (straight), ``v_lead`` the leader's speed per formation
        (B,) or (B, 1), default the formation's v_d (a speed governor passes its own; the
        followers keep the full v_d authority of their fuzzy speed correction).
        Returns limited (v, omega) of shape (B, R) and the new state."""
        f = self.formation
        act = f.actuator
        g = self._columns
        b = x.shape[0]
        x1, y1, th1 = x[:, :1], y[:, :1], th[:, :1]
        delta1, ls = leader_step(x1, y1, th1, ref_x[:, None], ref_y[:, None], state.leader, g, self.leader_fuzzy,
                                 None if ref_curvature is None else ref_curvature[:, None], act.wheelbase)
        if v_lead is None:
            v1 = np.full((b, 1), f.v_d)
        else:
            v1 = np.broadcast_to(np.reshape(np.asarray(v_lead, dtype=float), (-1, 1)), (b, 1))
        w1 = act.turn_rate(v1, delta1)
        if f.leader_sweep is not None and x.shape[1] > 1:  # the leader waits for its followers (leader_sweep.py)
            rate = v1 * (0.0 if ref_curvature is None else np.reshape(ref_curvature, (-1, 1)))
            w1 = limit_turn_rate(w1, v1, rate, *self._slots, f.leader_sweep * act.max_speed)
        v1, w1 = act.limit(v1, w1, v_prev[:, :1], dt_s)
        if x.shape[1] == 1:
            return v1, w1, FormationState(ls, state.follower)
        gf, v_d, rejoin, ratio = self._follower_columns((b, x.shape[1] - 1))
        v2, delta2, wff, fs = follower_step(
            (x1, y1, th1), (v1, w1), (x[:, 1:], y[:, 1:], th[:, 1:]), self._slots, state.follower, gf,
            self.follower_odd, v_d, rejoin, ratio,
            1.0 + f.damping_horizon_s / dt_s if f.damping_horizon_s else 1.0,
            1.0 + f.along_damping_horizon_s / dt_s if f.along_damping_horizon_s else 1.0,
            (act.max_speed, dt_s) if f.slot_frame else None,
            None if not f.motion_frame else path_motion_offset(v1, ref_curvature, *self._slots),
        )
        w2 = wff + act.turn_rate(np.minimum(np.maximum(v2, act.min_speed), act.max_speed), delta2)  # == np.clip
        v2, w2 = act.limit(v2, w2, v_prev[:, 1:], dt_s)
        return np.concatenate([v1, v2], axis=1), np.concatenate([w1, w2], axis=1), FormationState(ls, fs)


def _slice_gains(g: Gains) -> Gains:
    """Gains as (B, 1) columns when they are per-formation arrays (tuning), else as is."""
    vals = {}
    for k, v in g.__dict__.items():
        v = np.asarray(v, dtype=float)
        vals[k] = np.ascontiguousarray(v.reshape(-1, 1)) if v.ndim == 1 else v
    return Gains(**vals)


@dataclass(frozen=True)
class BaselineParams:
    """Classical baseline. Leader: pure pursuit of the same reference point,
    omega = 2 v sin(alpha) / L_d. Followers: ArduPilot Rover Follow mode's
    proportional offset law, v_des = v_slot + FOLL_POS_P * (slot - position),
    steered by a proportional heading loop on the direction of v_des."""

    foll_pos_p: float = 0.1  # 1/s, ArduPilot FOLL_POS_P default
    heading_p: float = 1.0  # 1/s
    min_lookahead: float = 1.0  # units at the paper's scale (times the formation's length ratio)


class BaselineFormationController:
    name = "baseline"

    def __init__(self, formation: Formation, params: BaselineParams = BaselineParams()):
        self.formation = formation
        self.params = params

    def initial_state(self, batch: int):
        return None

    def step(self, now_s, x, y, th, ref_x, ref_y, v_prev, state, dt_s: float, ref_curvature=None, v_lead=None):
        """The same interface as FuzzyFormationController.step (ref_curvature unused)."""
        f, p, act = self.formation, self.params, self.formation.actuator
        alpha = heading_error(x[:, :1], y[:, :1], th[:, :1], ref_x[:, None], ref_y[:, None])
        ld = np.maximum(np.hypot(ref_x[:, None] - x[:, :1], ref_y[:, None] - y[:, :1]),
                        p.min_lookahead * f.length_ratio)
        if v_lead is None:
            v1 = np.full_like(alpha, f.v_d)
        else:
            v1 = np.broadcast_to(np.reshape(np.asarray(v_lead, dtype=float), (-1, 1)), alpha.shape)
        w1 = 2.0 * v1 * np.sin(alpha) / ld
        v1, w1 = act.limit(v1, w1, v_prev[:, :1], dt_s)
        if x.shape[1] == 1:
            return v1, w1, None
        dx, dy = np.atleast_2d(f.offsets_x)[:, 1:], np.atleast_2d(f.offsets_y)[:, 1:]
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
    "formation_errors", "fuzzy_function", "group_function", "odd_function",
]
