"""The exploration mission of `gcs run` (mission kind "explore"): sweep an area in formation on the
live map built from the rovers' MAVLink sensor reports. Pure: no I/O, no clock, world units,
vectorised over the R rovers (arrays (1, R): one formation, as the controls of gcs.control take them).

The seam is :class:`gcs.fleet.core.FormationMission`'s: ``start_s``, ``duration_s`` and
``step(now_s, x, y, th, v_prev, commandable) -> MissionStep | None``; besides,
:meth:`ExploreMission.observe_fan` takes every decoded OBSTACLE_DISTANCE of a rover (the station
hands them over) and :meth:`ExploreMission.use_map` the live map's OccupancyMap.

When every rover is commandable the mission plans its sweep path from the leader's pose
(:func:`gcs.control.lawnmower.sweep_path` over the area, lanes one formation swath apart: the
followers' lateral offsets and the detector radius). Each step, in this order (the order of
``gcs.lab.explore.ExploreLoop.step``, the in-process harness, with its plant and sensors replaced by
the poses and the reports that came over the wire):

1. the leader's progress along its current path and its main (sweep) path; the detour / stall-escape
   supervisor (:mod:`gcs.control.supervisor`) with the GA detour planner on the live map
   (:mod:`gcs.control.detour`); the reference point ``lookahead_m`` ahead on the path;
2. the speed governor (:mod:`gcs.control.governor`: live fan + map obstacles, turns ahead, slot errors)
   and the one formation step (``FuzzyFormationController.step``) with the governed leader speed;
3. avoidance (:func:`gcs.control.avoidance.repulsion_components`: map field + the latest fan ranges of
   each rover), the obstacle push damped by the supervisor's mode, blended into the commands;
4. the stopping-distance brakes (:mod:`gcs.control.brakes`) towards the other rovers and the nearest
   rock / mine cell of the map, then the actuator limits;
5. done once the live map's swept share of the area reaches ``coverage_target`` or the leader is at
   the end of its path: the rovers are commanded to stop and ``MissionStep.done`` is set.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np

from gcs.control.avoidance import AvoidanceParams, blend, build_field, repulsion_components
from gcs.control.brakes import nearest_obstacle_cells, obstacle_brake_cap, rover_brake_cap
from gcs.control.detour import DetourParams, local_obstacle_distance, path_blocked, plan_detour
from gcs.control.explore_config import EXPLORE_AVOIDANCE, ExploreConfig
from gcs.control.governor import (GovernorParams, known_obstacle_distance, path_turning, sensed_obstacle_distance,
                                  slot_errors, speed_scale)
from gcs.control.lawnmower import formation_swath, sweep_path
from gcs.control.polyline import Polyline, points_at, project_each, splice
from gcs.control.supervisor import (Action, Event, Mode, check_events, escape_end_events, escape_goal_heading,
                                    obstacle_push_share, stall_events, transition)

from .core import MissionStep

__all__ = ["ExploreMission", "FAN_FRAME_BODY_FRD"]

log = logging.getLogger("gcs.fleet.explore")

#: MAV_FRAME_BODY_FRD: the only OBSTACLE_DISTANCE frame the mission uses (as the map adapter)
FAN_FRAME_BODY_FRD = 12


class _Fans:
    """The latest distance-fan scan of every rover, world units: ranges and beam angles (R, W), NaN
    padded (W grows with the widest scan seen), and the fleet time each arrived."""

    def __init__(self, n_rovers: int, max_age_s: float) -> None:
        self.max_age_s = float(max_age_s)
        self.ranges = np.full((n_rovers, 1), np.nan)
        self.angles = np.zeros((n_rovers, 1))
        self.max_range = np.full(n_rovers, np.inf)
        self.t_s = np.full(n_rovers, -np.inf)
        self.scans = 0
        self.ignored = 0

    def put(self, slot: int, ranges, angles, max_range: float, now_s: float) -> None:
        n = len(ranges)
        if n > self.ranges.shape[1]:
            pad = n - self.ranges.shape[1]
            self.ranges = np.pad(self.ranges, ((0, 0), (0, pad)), constant_values=np.nan)
            self.angles = np.pad(self.angles, ((0, 0), (0, pad)))
        self.ranges[slot] = np.nan
        self.ranges[slot, :n] = ranges
        self.angles[slot, :n] = angles
        self.max_range[slot] = max_range
        self.t_s[slot] = now_s
        self.scans += 1

    def fresh(self, now_s: float) -> np.ndarray:
        """(R, W) ranges; a rover whose last scan is older than max_age_s has none (NaN)."""
        old = ~(now_s - self.t_s <= self.max_age_s)
        return np.where(old[:, None], np.nan, self.ranges)

    def same_beams(self) -> bool:
        return bool(np.all(self.angles == self.angles[:1]))


class ExploreMission:
    """The exploration mission (see the module doc). ``controller``: a
    gcs.control.formation.FuzzyFormationController of the formation; ``cfg``: the scenario's
    [world.explore] / [world.sensors]; ``area`` (x0, y0, x1, y1) world units; ``metres_per_unit``:
    the fan's ranges arrive in metres. ``use_map(omap)`` must come before the start."""

    kind = "explore"

    def __init__(self, *, controller, cfg: ExploreConfig, area, duration_s: float | None = None,
                 nominal_dt_s: float = 0.1, metres_per_unit: float = 1.0, avoid: AvoidanceParams = EXPLORE_AVOIDANCE,
                 detour: DetourParams | None = None, fan_max_age_s: float = 1.0, field_period_s: float = 0.75,
                 swept_period_s: float = 5.0) -> None:
        self.ctrl, self.cfg, self.area = controller, cfg, tuple(float(a) for a in area)
        self.duration_s, self.nominal_dt_s = duration_s, float(nominal_dt_s)
        self.mpu, self.avoid = float(metres_per_unit), avoid
        self.detour_params = (detour or DetourParams()) if cfg.detour else None
        self.field_period_s, self.swept_period_s = float(field_period_s), float(swept_period_s)
        f = controller.formation
        self.R = len(f.offsets_x)
        self.act = f.actuator
        self._off = np.stack([f.offsets_x, f.offsets_y])
        self.governor = GovernorParams(slow_speed_m_s=cfg.slow_speed_m_s, slow_near_m=cfg.slow_near_m,
                                       slow_far_m=cfg.slow_far_m, turn_speed_m_s=cfg.turn_speed_m_s,
                                       wait_slot_error_m=cfg.wait_slot_error_m)
        self.fans = _Fans(self.R, fan_max_age_s)
        self.omap = None
        self.start_s: float | None = None
        self.path = self.main_path = None
        self.state = controller.initial_state(1)
        self.mode = np.full(1, Mode.FOLLOW, dtype=np.int8)
        self.field = None
        self.detours, self.escapes = [], []    # (mission time, waypoints) of every plan
        self.coverage = 0.0
        self.v_scale = 1.0
        self.done = False
        self._last_s: float | None = None

    # ------------------------------------------------------------------ inputs

    def use_map(self, omap) -> None:
        """The live map (an OccupancyMap the station keeps up to date): field, coverage, detours."""
        self.omap = omap
        g = omap.grid
        n = g.shape
        cy = g.origin_y_m + (np.arange(n[0]) + 0.5) * g.cell_size_m
        cx = g.origin_x_m + (np.arange(n[1]) + 0.5) * g.cell_size_m
        x0, y0, x1, y1 = self.area
        self._aoi = ((cy[:, None] >= y0) & (cy[:, None] < y1)) & ((cx[None, :] >= x0) & (cx[None, :] < x1))
        self._aoi_cells = max(1, int(self._aoi.sum()))

    def observe_fan(self, slot: int, ev, now_s: float) -> None:
        """One decoded OBSTACLE_DISTANCE (protocols.codec.ObstacleDistance) of the rover in ``slot``,
        arrived at fleet time ``now_s``: its body-frame ranges become that rover's live fan."""
        known = ~np.isnan(ev.ranges_m)
        if ev.frame != FAN_FRAME_BODY_FRD or not known.any() or not (math.isfinite(ev.max_distance_m)
                                                                     and ev.max_distance_m > 0):
            self.fans.ignored += 1
            return
        max_u = ev.max_distance_m / self.mpu
        r = np.where(np.isposinf(ev.ranges_m[known]), max_u, ev.ranges_m[known] / self.mpu)
        self.fans.put(slot, r, ev.beam_angles_rad[known], max_u, now_s)

    # ------------------------------------------------------------------ the step

    def step(self, now_s: float, x, y, th, v_prev, commandable) -> MissionStep | None:
        if self.start_s is None and np.all(commandable):
            self._start(now_s, float(x[0]), float(y[0]))
        if self.start_s is None:
            return None
        t = now_s - self.start_s
        dt = self.nominal_dt_s if self._last_s is None else min(max(now_s - self._last_s, 1e-3), 1.0)
        self._last_s = now_s
        X, Y, TH, VP = (np.asarray(a, dtype=float)[None, :] for a in (x, y, th, v_prev))
        self._refresh_field(now_s)
        self._coverage_and_done(X)
        rx, ry = self._reference(t, X, Y)
        ranges = self.fans.fresh(now_s)
        cells = self._nearest_cells(X, Y) if (self.cfg.obstacle_brake or self.governor.slow_speed_m_s > 0) else {}
        v_lead = None
        if self.governor.active:
            self.v_scale = float(self._speed_scale(X, Y, TH, ranges, cells)[0])
            v_lead = self.ctrl.formation.v_d * np.array([self.v_scale])
        # the one formation step (gcs.control.formation), the leader at the governed speed
        v, w, self.state = self.ctrl.step(t, X, Y, TH, rx, ry, VP, self.state, dt, v_lead=v_lead)
        rep, _ = self._repulsion(X, Y, TH, ranges)
        _, self.mode = transition(self.mode, escape_end_events(self.mode, self._s, self._escape_end))
        goal = escape_goal_heading(self.mode, X, Y, rx, ry)
        vb, wb = blend(v.ravel(), w.ravel(), TH.ravel(), rep, self.avoid, None if goal is None else goal.ravel())
        vb = self._brake(X, Y, TH, VP, vb[None, :], cells, dt)
        vb, wb = self.act.limit(vb, wb[None, :], VP, dt)
        vb, wb = np.array(vb[0], dtype=float), np.array(wb[0], dtype=float)
        stop = self.done or self.mode[0] == Mode.HOLD or not commandable[0]
        if stop:       # finished, held, or no leader: the formation stops where it is
            vb[:], wb[:] = 0.0, 0.0
        over = self.done or (self.duration_s is not None and t >= self.duration_s)
        return MissionStep(t, vb, wb, (float(rx[0]), float(ry[0])), bool(over))

    def _start(self, now_s: float, lx: float, ly: float) -> None:
        if self.omap is None:
            raise RuntimeError("ExploreMission: use_map() before the start (the mission needs the live map)")
        cfg = self.cfg
        ox, oy = self._off
        swath = formation_swath(oy, cfg.sensors.detector_radius_m)
        margin = float(np.max(np.abs(ox))) + 2 * cfg.lookahead_m
        if cfg.perimeter:      # the lap sweeps the border band: lanes run to one turn radius inside it
            margin = max(cfg.corner_radius_m, swath * (1 - cfg.lane_overlap) / 2)
        self.main_path = Polyline(sweep_path(self.area, swath, cfg.lane_overlap, margin, (lx, ly),
                                             perimeter=cfg.perimeter, corner_radius_m=cfg.corner_radius_m))
        self.path, self.swath_m = self.main_path, swath
        s, _ = project_each([self.path], np.array([lx]), np.array([ly]), np.zeros(1), np.full(1, 1e9))
        self._s, self._s_main = s, s.copy()
        self._checked_at = np.full(1, -np.inf)
        self._escape_end = np.full(1, np.inf)
        self._prog_s = self._prog_t = None
        self.start_s = now_s
        self._field_seq, self._field_hard, self._next_hard_s, self._next_swept_s = -1, None, -np.inf, -np.inf
        self._refresh_field(now_s, force=True)
        log.info("exploration starts: %d rovers, sweep path %.0f units (swath %.1f), area %s, target %.2f",
                 self.R, self.main_path.length, swath, list(self.area), cfg.coverage_target)

    # ------------------------------------------------------------------ stages

    def _refresh_field(self, now_s: float, force: bool = False) -> None:
        """The avoidance field of the live map: rebuilt when rock / mine cells changed (at most every
        field_period_s) or only swept cells (every swept_period_s)."""
        m = self.omap
        if m is None or (m.seq == self._field_seq and not force):
            return
        hard = (int(np.count_nonzero(m.rock)), int(np.count_nonzero(m.mine)))
        due = now_s >= (self._next_hard_s if hard != self._field_hard else self._next_swept_s)
        if not (due or force):
            return
        g = m.grid
        self.field = build_field(m.rock, m.mine, m.swept, g.cell_size_m, (g.origin_x_m, g.origin_y_m), g.area_size_m)
        self._field_seq, self._field_hard = m.seq, hard
        self._next_hard_s, self._next_swept_s = now_s + self.field_period_s, now_s + self.swept_period_s

    def _coverage_and_done(self, X) -> None:
        self.coverage = float(np.count_nonzero(self.omap.swept[self._aoi])) / self._aoi_cells
        at_end = self._s[0] >= self.path.length - 0.5
        if not self.done and (self.coverage >= self.cfg.coverage_target or at_end):
            self.done = True
            log.info("exploration done: coverage %.3f (target %.2f)%s", self.coverage, self.cfg.coverage_target,
                     ", end of the path" if at_end else "")

    def _reference(self, t: float, X, Y):
        """Leader progress along its path and main path; the supervisor; the reference point (1,) x 2."""
        la = self.cfg.lookahead_m
        s, _ = project_each([self.path], X[:, 0], Y[:, 0], self._s - 1.0, self._s + 3 * la)
        self._s = np.maximum(self._s, s)
        sm, _ = project_each([self.main_path], X[:, 0], Y[:, 0], self._s_main - 1.0, self._s_main + 3 * la + 40.0)
        self._s_main = np.maximum(self._s_main, sm)
        if self.detour_params is not None:
            self._supervise(t, X, Y)
        return points_at([self.path], self._s + la)

    def _speed_scale(self, X, Y, TH, ranges, cells) -> np.ndarray:
        """Speed governor inputs (map + live fan, turns ahead, slot errors) -> v_d share (1,)."""
        gp, g = self.governor, self.omap.grid
        obstacle = turning = slot = None
        if gp.slow_speed_m_s > 0:
            sensed = np.full(1, np.inf)
            rows = [np.arange(self.R)] if self.fans.same_beams() else [np.array([i]) for i in range(self.R)]
            for k in rows:   # one call for the usual fleet of identical fans
                usable = float(np.min(self.fans.max_range[k])) - self.avoid.sensor_max_range_margin_m
                d = sensed_obstacle_distance(X[:, k], Y[:, k], TH[:, k], ranges[None, k], self.fans.angles[k[0]],
                                             usable, np.array([[g.origin_x_m, g.origin_y_m]]), g.area_size_m)
                sensed = np.minimum(sensed, d)
            known = known_obstacle_distance(X, Y, cells, self.cfg.cell_size_m)
            obstacle = np.minimum(sensed, known.min(axis=1))
        if gp.turn_speed_m_s > 0:
            behind = float(np.max(np.abs(self._off[0]))) + 2.0
            turning = path_turning([self.path], self._s, behind, self.cfg.slow_far_m)
        if gp.wait_slot_error_m > 0:
            slot = slot_errors(X, Y, TH, *self._off)[:, 1:].max(axis=1) if self.R > 1 else np.zeros(1)
        return speed_scale(float(self.ctrl.formation.v_d), gp, obstacle_m=obstacle, turning=turning,
                           slot_error_m=slot)

    def _repulsion(self, X, Y, TH, ranges):
        """Avoidance (R, 2) from the map field and the live fans, capped, the obstacle push scaled by
        the supervisor's share for its mode; and the size of its hard part (rock + mine + sensor) (R,)."""
        comps = repulsion_components(self.field, X[0], Y[0], TH[0], self.avoid, beam_ranges_m=ranges,
                                     beam_angles_rad=self.fans.angles, beam_max_range_m=self.fans.max_range)
        share = obstacle_push_share(self.mode, self.R)[0]
        if np.any(share != 1.0):
            for k in ("rock", "mine", "sensor"):
                comps[k] = comps[k] * share[:, None]
        tot = sum(comps.values())
        n = np.hypot(tot[:, 0], tot[:, 1])
        cap = self.avoid.max_repulsion_m_s
        rep = tot * np.where(n > cap, cap / np.maximum(n, 1e-12), 1.0)[:, None]
        h = comps["rock"] + comps["mine"] + comps["sensor"]
        return rep, np.hypot(h[:, 0], h[:, 1])

    def _nearest_cells(self, X, Y) -> dict:
        """Nearest rock / mine cell centres of the map to every rover: kind -> (cx, cy) (1, R)."""
        if self.field is None:
            return {}
        return {k: (cx[None, :], cy[None, :]) for k, (cx, cy) in nearest_obstacle_cells(self.field, X[0], Y[0]).items()}

    def _brake(self, X, Y, TH, VP, vb, cells, dt: float):
        """Stopping-distance caps (1, R) towards the other rovers and the nearest rock / mine cell."""
        cfg, rr = self.cfg, self.cfg.rover_radius_m
        kw = dict(max_accel_m_s2=self.act.max_accel, dt_s=dt)
        if cfg.rover_brake and self.R > 1:
            vb = np.minimum(vb, rover_brake_cap(X, Y, TH, VP, rover_radius_m=rr, gap_m=cfg.rover_brake_gap_m, **kw))
        if cfg.obstacle_brake:
            stop = {"rock": 0.5 * cfg.cell_size_m + rr + cfg.obstacle_brake_gap_m, "mine": rr + cfg.obstacle_brake_gap_m}
            for k, (cx, cy) in cells.items():
                vb = np.minimum(vb, obstacle_brake_cap(X, Y, TH, cx, cy, stop_m=stop[k], **kw))
        return vb

    # ------------------------------------------------------------------ detour / stall escape

    def _local_distance(self, X, Y, p: DetourParams):
        """Map distance around the leader (map-local coordinates), as far as a detour with p can reach."""
        m, g = self.omap, self.omap.grid
        start = (X[0, 0] - g.origin_x_m, Y[0, 0] - g.origin_y_m)
        return local_obstacle_distance(m.rock, m.mine, g.cell_size_m, start, p.horizon_m + p.max_offset_m + 10.0,
                                       p.mine_extra_m)

    def _local_point(self, path: Polyline):
        g = self.omap.grid

        def point(s):
            px, py = path.point(s)
            return px - g.origin_x_m, py - g.origin_y_m
        return point

    def _events(self, t: float, X, Y):
        """This step's supervisor event (1,) and the map distance if the path ahead is blocked."""
        p = self.detour_params
        if self._prog_s is None:
            self._prog_s, self._prog_t = self._s_main.copy(), np.full(1, t)
        ev, self._prog_s, self._prog_t = stall_events(
            self._s_main, self._prog_s, self._prog_t, t, np.array([self.done]), [self.main_path.length],
            stall_s=p.stall_s, stall_progress_m=p.stall_progress_m, escape_horizon_m=p.escape_horizon_m,
            escape=self.cfg.stall_escape)
        chk, look = check_events(self._s, self._checked_at, [self.path.length], check_every_m=p.check_every_m,
                                 horizon_m=p.horizon_m)
        look &= ev == Event.NONE                 # a stall comes first: no check in the same step
        ev = np.where(ev == Event.NONE, chk, ev)
        dist = None
        if look[0]:
            dist = self._local_distance(X, Y, p)
            blocked = path_blocked(dist, self._local_point(self.path), self._s[0], p.horizon_m,
                                   0.5 * self.cfg.cell_size_m, p.corridor_m)
            ev[0] = Event.BLOCKED if blocked else Event.CLEAR
        return ev, dist

    def _supervise(self, t: float, X, Y) -> None:
        ev, dist = self._events(t, X, Y)
        action, self.mode = transition(self.mode, ev)
        a = action[0]
        if a == Action.MARK_CHECKED:
            self._checked_at[0] = self._s[0]
        elif a == Action.PLAN_DETOUR:
            self._replan(t, X, Y, self.path, float(self._s[0]), self.detour_params, dist, escape=False)
        elif a == Action.PLAN_ESCAPE:
            p = self.detour_params
            p = replace(p, horizon_m=p.escape_horizon_m, max_offset_m=p.escape_offset_m)
            s0 = float(self._s_main[0])
            p = replace(p, horizon_m=min(p.horizon_m, self.main_path.length - s0 - 1.0))
            self._replan(t, X, Y, self.main_path, s0, p, None, escape=True)

    def _replan(self, t: float, X, Y, path: Polyline, s0: float, p: DetourParams, dist, *, escape: bool) -> None:
        """Plan a GA detour from the leader rejoining ``path`` at s0 + horizon; follow it, then the rest."""
        g = self.omap.grid
        if dist is None:
            dist = self._local_distance(X, Y, p)
        start = (X[0, 0] - g.origin_x_m, Y[0, 0] - g.origin_y_m)
        n_plans = len(self.detours) + len(self.escapes)
        seed = self.cfg.detour_seed + n_plans + (1000 if escape else 0)
        wps, _cost, _straight = plan_detour(start, self._local_point(path), s0, dist, p, seed)
        wps = np.asarray(wps, dtype=float) + [g.origin_x_m, g.origin_y_m]
        (self.escapes if escape else self.detours).append((t, wps))
        self.path = splice(wps, path, s0 + p.horizon_m)
        self._s[0] = 0.0
        self._checked_at[0] = p.horizon_m * 0.5
        if escape:
            self._escape_end[0] = Polyline(wps).length
        log.info("t = %.1f s: %s detour planned (%d waypoints)", t, "escape" if escape else "GA", len(wps))
