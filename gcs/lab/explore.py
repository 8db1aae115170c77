"""In-process exploration closed loop (issue 4): sensors -> GCS map -> avoidance + fuzzy formation -> unicycles.

This harness is where the ground-station code (gcs.control, gcs.mapping) meets
the plant and the world (sim.*), as :mod:`gcs.lab.closedloop` does for formation
tracking; gcs.control / gcs.mapping never import sim.  The GCS side only ever
sees what a real GCS would: rover poses, distance-fan ranges and mine-detector
reports.  Ground truth (rocks, mines) is read only to *simulate* the sensors
and to *score* the run (clearances, contacts, map accuracy).

Batching: ``B`` worlds of the same size are laid out as tiles of one big sim
world and one big occupancy map (gaps between tiles wider than the fan range),
so one ``fan_scan`` / ``update_fan`` / ``update_detector`` call per step serves
every rover of every world.  Avoidance fields are built per tile (each with its
own border), and the formation controller runs on (B, R) arrays.

Leader reference: the point ``lookahead_m`` ahead of the leader's projection on
its desired path (a polyline: a straight crossing, or a lawnmower over the area
of interest).  After an avoidance, the projection is still on the path, so the
leader steers back to it (eq. 2 with that reference point); followers track
their slots relative to the leader as usual.  When map obstacles lie on the
path ahead, an optional GA detour (:mod:`gcs.control.detour`) replaces the
next stretch of path by planned waypoints.

The controls are pure functions of gcs.control that this harness only wires to the plant:
:mod:`~gcs.control.polyline` (path geometry), :mod:`~gcs.control.lawnmower` (sweep path),
:mod:`~gcs.control.governor` (speed governor), :mod:`~gcs.control.brakes` (stopping-distance caps),
:mod:`~gcs.control.supervisor` (the detour / stall-escape state table; :class:`GADetour` carries out
its actions with the planner :mod:`~gcs.control.detour`).  They see the GCS map (avoidance fields
built from the OccupancyMap layers), fan ranges and poses as arrays, never the true world.

Settings: the scenario's ``[world.explore]`` and ``[world.sensors]`` tables, whose keys, defaults
and ranges are the fields of :mod:`gcs.control.explore_config` (shared with the explore mission of
`gcs run`, gcs.fleet.explore). Everything else in ``[world]`` is the sim world (:func:`sim.world.world_from_toml`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from gcs.control.avoidance import AvoidanceParams, FieldStack, blend, build_field, repulsion_components_stacked
from gcs.control.brakes import obstacle_brake_cap, rover_brake_cap
from gcs.control.detour import DetourParams, local_obstacle_distance, path_blocked, plan_detour
from gcs.control.explore_config import EXPLORE_AVOIDANCE, ExploreConfig, SensorConfig, explore_settings
from gcs.control.follower import RejoinParams
from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import DEFAULT_GAINS
from gcs.control.governor import (GovernorParams, known_obstacle_distance, path_turning, sensed_obstacle_distance,
                                  slot_errors, speed_scale)
from gcs.control.lawnmower import fillet, formation_swath, lawnmower, sweep_path
from gcs.control.polyline import Polyline, PolylineStack, points_at, project_each, splice
from gcs.control.supervisor import (Action, Event, Mode, check_events, escape_end_events, escape_goal_heading,
                                    obstacle_push_share, stall_events, transition)
from gcs.mapping import GridSpec, MapParams, OccupancyMap
from gcs.scenario import Scenario, ScenarioError
from sim.kinematics import VehicleLimits, limit_command, unicycle_step
from sim.sensors import DistanceFan, MineDetector, detect_mines, fan_scan, nearest_mine_reports
from sim.world import World, WorldConfigError, signed_distance, world_from_toml

# Polyline, formation_swath, lawnmower, fillet and sweep_path live in gcs.control (re-exported here)
__all__ = ["ExploreConfig", "SensorConfig", "Polyline", "lawnmower", "formation_swath", "explore_config",
           "tile_worlds", "ExploreLoop", "BatchResult", "fillet", "sweep_path", "GADetour"]



# --------------------------------------------------------------------------- config


def fan(s: SensorConfig) -> DistanceFan:
    """The simulated distance fan of ``[world.sensors]``."""
    return DistanceFan(fov_rad=math.radians(s.fan_fov_deg), beam_count=s.fan_beams, max_range_m=s.fan_range_m,
                       noise_std_m=s.fan_noise_m, outlier_prob=s.fan_outlier_prob)


def detector(s: SensorConfig) -> MineDetector:
    """The simulated mine detector of ``[world.sensors]``."""
    return MineDetector(radius_m=s.detector_radius_m)


def explore_config(sc: Scenario, rng: np.random.Generator | None = None) -> tuple[World, ExploreConfig]:
    """Split the scenario's ``[world]`` into the sim world and the exploration config (validated)."""
    w = dict(sc.world)
    if "size" not in w:
        raise ScenarioError(f"{sc.source}: exploration needs a [world] section with 'size'")
    cfg = explore_settings(w, source=sc.source, error=ScenarioError)
    w.pop("explore", None)
    w.pop("sensors", None)
    try:
        fan(cfg.sensors), detector(cfg.sensors)
    except ValueError as e:
        raise ScenarioError(f"{sc.source}: [world.sensors]: {e}") from None
    try:
        world = world_from_toml(w, source=sc.source, rng=rng)
    except WorldConfigError as e:
        raise ScenarioError(str(e)) from None
    if cfg.area is not None:
        x0, y0, x1, y1 = cfg.area
        if x0 < 0 or y0 < 0 or x1 > world.size or y1 > world.size:
            raise ScenarioError(f"{sc.source}: key 'world.explore.area' {list(cfg.area)} is not inside the "
                                f"{world.size:g} m world")
    return world, cfg


# --------------------------------------------------------------------------- tiling


def tile_worlds(worlds: list[World], gap_m: float) -> tuple[World, np.ndarray, float]:
    """Lay B equal-size worlds out as tiles of one sim world. Returns (big world, tile origins (B, 2), side)."""
    size = worlds[0].size
    if any(w.size != size for w in worlds):
        raise ValueError("tile_worlds: all worlds must have the same size")
    B = len(worlds)
    if B == 1:
        return worlds[0], np.zeros((1, 2)), size
    cols = int(math.ceil(math.sqrt(B)))
    pitch = size + gap_m
    org = np.array([((b % cols) * pitch, (b // cols) * pitch) for b in range(B)], dtype=float)
    side = cols * pitch
    circles = np.vstack([w.circles + [o[0], o[1], 0.0] for w, o in zip(worlds, org)])
    polys = tuple(p + o for w, o in zip(worlds, org) for p in w.polygons)
    mines = np.vstack([w.mines + o for w, o in zip(worlds, org)])
    return World(size=side, circles=circles, polygons=polys, mines=mines), org, side


# --------------------------------------------------------------------------- the loop




@dataclass
class BatchResult:
    """Per-world scores of a run (arrays of shape (B,) unless noted)."""

    t_end_s: float
    min_rock_clearance_m: np.ndarray
    min_mine_distance_m: np.ndarray
    min_rover_distance_m: np.ndarray
    min_border_distance_m: np.ndarray
    rock_contacts: np.ndarray
    mine_contacts: np.ndarray
    rover_contacts: np.ndarray
    left_area: np.ndarray
    avoidances: list            # per world: list of (t_start, t_end, t_rejoined or nan, max cross-track)
    path_length_m: np.ndarray   # leader distance travelled
    progress: np.ndarray        # leader arc length along its path at the end / path length
    coverage: np.ndarray        # AoI swept share at the end
    coverage_t: np.ndarray      # (T,) times of coverage samples
    coverage_hist: np.ndarray   # (T, B)
    time_to_target_s: np.ndarray  # first time coverage >= target (nan if never)
    track: np.ndarray | None = None  # (T, B, R, 2) sampled positions (if recorded)


class ExploreScores:
    """Per-world scores of a run (B worlds of R rovers) against the true world: clearances and contacts
    (rocks, mines, other rovers, the area's border), mines passed within detector range, and the
    leader's avoidance episodes. The harness's only reader of the truth besides the simulated sensors;
    nothing here feeds back into the control."""

    def __init__(self, big: World, origin, size_m: float, rover_radius_m: float, B: int, R: int) -> None:
        self.big, self.origin, self.size, self.rr, self.B, self.R = big, origin, size_m, rover_radius_m, B, R
        self.min_rock = np.full(B, np.inf)
        self.min_mine = np.full(B, np.inf)
        self.min_rover = np.full(B, np.inf)
        self.min_border = np.full(B, np.inf)
        self.rock_contacts = np.zeros(B, dtype=int)
        self.mine_contacts = np.zeros(B, dtype=int)
        self.rover_contacts = np.zeros(B, dtype=int)
        self.left_area = np.zeros(B, dtype=bool)
        self.episodes: list[list] = [[] for _ in range(B)]   # [t_start, t_end, t_rejoined or nan, max cross]
        self._open: list = [None] * B
        self._mine_tree = cKDTree(big.mines) if len(big.mines) else None
        self.mines_passed = np.zeros(len(big.mines), dtype=bool)   # came within detector range of a rover

    def update(self, t_s: float, x, y, leader_avoiding, leader_cross_m, finished) -> None:
        """After a step: poses (B, R); leader_avoiding (B,) bool, its distance to its main path (B,),
        finished (B,) (a finished formation has stopped: no avoidance episode)."""
        self._clearances(x, y)
        self._episodes(t_s, leader_avoiding & ~finished, leader_cross_m)

    def _clearances(self, x, y) -> None:
        B, R, rr = self.B, self.R, self.rr
        X, Y = x.ravel(), y.ravel()
        dr = signed_distance(self.big, X, Y).reshape(B, R) - rr
        self.min_rock = np.minimum(self.min_rock, dr.min(axis=1))
        self.rock_contacts += (dr <= 0).any(axis=1)
        if self._mine_tree is not None:
            dm, _ = self._mine_tree.query(np.stack([X, Y], 1))
            dm = dm.reshape(B, R)
            self.min_mine = np.minimum(self.min_mine, dm.min(axis=1))
            self.mine_contacts += (dm <= rr).any(axis=1)
        lx, ly = x - self.origin[:, :1], y - self.origin[:, 1:]
        db = np.minimum(np.minimum(lx, self.size - lx), np.minimum(ly, self.size - ly))
        self.min_border = np.minimum(self.min_border, db.min(axis=1) - rr)
        self.left_area |= (db <= 0).any(axis=1)
        if R > 1:
            dx = x[:, :, None] - x[:, None, :]
            dy = y[:, :, None] - y[:, None, :]
            d = np.hypot(dx, dy) + np.eye(R)[None] * 1e9
            dmin = d.reshape(B, -1).min(axis=1)
            self.min_rover = np.minimum(self.min_rover, dmin - 2 * rr)
            self.rover_contacts += dmin <= 2 * rr

    def _episodes(self, t_s: float, on, lcross) -> None:
        """An episode opens when the leader's hard avoidance is on, ends when it is off, and counts as
        rejoined when the leader is back within 1 m of its main path."""
        for b in range(self.B):
            ep = self._open[b]
            if on[b]:
                if ep is None or (ep[2] is not None and not math.isnan(ep[2])):
                    ep = [t_s, t_s, math.nan, lcross[b]]
                    self._open[b] = ep
                    self.episodes[b].append(ep)
                ep[1] = t_s
                ep[2] = math.nan
                ep[3] = max(ep[3], lcross[b])
            elif ep is not None and math.isnan(ep[2]):
                ep[3] = max(ep[3], lcross[b])
                if lcross[b] <= 1.0:
                    ep[2] = t_s
                    self._open[b] = None


class MapTiles:
    """The GCS map of B worlds batched as tiles of one OccupancyMap, and its avoidance fields (one per
    tile, each with its own border): a tile's field is rebuilt when its rock / mine cells changed
    (every field_period steps at most) or its swept cells (every swept_period steps), and on big maps
    over a window (window_m) around the formation, moved when the formation leaves its middle."""

    def __init__(self, occupancy: OccupancyMap, origin, tile_size_m: float, cell_size_m: float, aoi, *,
                 window_m: float, field_period_steps: int, swept_period_steps: int) -> None:
        self.map, self.origin, self.size, self.c = occupancy, origin, tile_size_m, cell_size_m
        self.B = len(origin)
        self.n_tile = int(math.ceil(tile_size_m / cell_size_m))
        self.cell0 = np.rint(origin / cell_size_m).astype(int)   # (B, 2) col, row of each tile's first cell
        self.stack = FieldStack(self.B)          # the same fields with a world axis (one evaluation for all)
        self.fields = self.stack.fields
        self.dirty = np.ones(self.B, dtype=bool)
        self.swept_dirty = np.zeros(self.B, dtype=bool)
        self.last_build = np.full(self.B, -10 ** 9)
        self.window_cells = int(math.ceil(window_m / cell_size_m))
        self.windowed = self.n_tile > self.window_cells
        self.win_c = np.zeros((self.B, 2))
        self.field_period = field_period_steps
        self.swept_period = swept_period_steps
        z1 = np.zeros((1, 1), np.uint8)
        self.border_fields = [build_field(z1, z1, z1, tile_size_m, tuple(o), area_size_m=tile_size_m)
                              for o in origin]
        # area of interest per tile, as a cell mask
        cc = (np.arange(self.n_tile) + 0.5) * cell_size_m
        ax0, ay0, ax1, ay1 = aoi
        self.aoi_mask = ((cc[:, None] >= ay0) & (cc[:, None] < ay1)) & ((cc[None, :] >= ax0) & (cc[None, :] < ax1))
        self.aoi_cells = max(1, int(self.aoi_mask.sum()))

    def layers(self, b: int):
        """(rock, mine, swept) views of tile b."""
        c0, r0 = self.cell0[b]
        n = self.n_tile
        sl = (slice(r0, r0 + n), slice(c0, c0 + n))
        return self.map.rock[sl], self.map.mine[sl], self.map.swept[sl]

    def build(self, k: int, x, y, force: bool = False) -> None:
        """Rebuild the fields that are due at step k, formations at (x, y) (B, R)."""
        due = self.dirty & (k - self.last_build >= self.field_period)
        due |= self.swept_dirty & (k - self.last_build >= self.swept_period)
        if force:
            due[:] = True
        if self.windowed:
            # big maps: build the field over a window around the formation (EDT cost ~ window, not map)
            cx = (x.mean(axis=1) - self.origin[:, 0]) / self.c
            cy = (y.mean(axis=1) - self.origin[:, 1]) / self.c
            far = np.hypot(cx - self.win_c[:, 0], cy - self.win_c[:, 1]) > self.window_cells / 4
            due |= far
        for b in np.flatnonzero(due):
            rock, mine, swept = self.layers(b)
            org = tuple(self.origin[b])
            if self.windowed:
                w = self.window_cells
                c0 = int(np.clip(cx[b] - w / 2, 0, self.n_tile - w))
                r0 = int(np.clip(cy[b] - w / 2, 0, self.n_tile - w))
                self.win_c[b] = (c0 + w / 2, r0 + w / 2)
                sl = (slice(r0, r0 + w), slice(c0, c0 + w))
                rock, mine, swept = rock[sl], mine[sl], swept[sl]
                org = (org[0] + c0 * self.c, org[1] + r0 * self.c)
            self.stack.set(b, build_field(rock, mine, swept, self.c, org, area_size_m=self.size))
            self.last_build[b] = k
        self.dirty &= ~due
        self.swept_dirty &= ~due

    def mark_dirty(self, ch) -> None:
        """Note the tiles a map change touches (rock / mine changes and swept-only ones)."""
        if not len(ch):
            return
        n = self.n_tile
        pitch_cells = (self.cell0[1, 0] if self.B > 1 else n) or n
        cols = int(math.ceil(math.sqrt(self.B))) if self.B > 1 else 1
        tb = (ch.rows // pitch_cells) * cols + (ch.cols // pitch_cells)
        tb = np.clip(tb, 0, self.B - 1)
        hard = (ch.values & 0x03) != 0
        self.dirty[np.unique(tb[hard])] = True
        self.swept_dirty[np.unique(tb)] = True

    def coverage(self) -> np.ndarray:
        """Swept share of the area of interest per tile (B,)."""
        out = np.empty(self.B)
        for b in range(self.B):
            sw = self.layers(b)[2]
            out[b] = np.count_nonzero(sw[self.aoi_mask]) / self.aoi_cells
        return out


class ExploreLoop:
    """B worlds x R rovers, one step at a time. Pure apart from the passed rng; no clock."""

    def __init__(self, sc: Scenario, worlds: list[World], paths: list[Polyline], cfg: ExploreConfig,
                 rng: np.random.Generator, *, starts=None, gains=DEFAULT_GAINS,
                 avoid: AvoidanceParams | None = None, map_params: MapParams | None = None,
                 aoi=None, occupancy: OccupancyMap | None = None, detour=None, record_every: int = 10,
                 field_period_steps: int = 3, swept_period_steps: int = 20, sensor_faults=None,
                 window_m: float = 160.0) -> None:
        self.sc, self.cfg, self.rng = sc, cfg, rng
        self.B, self.R = len(worlds), len(sc.robots)
        self.size = worlds[0].size
        self.worlds = worlds
        self.fan = fan(cfg.sensors)
        self.det = detector(cfg.sensors)
        gap = 3 * self.fan.max_range_m + 10.0
        gap = math.ceil(gap / cfg.cell_size_m) * cfg.cell_size_m
        self.big, self.origin, side = tile_worlds(worlds, gap)
        self.map = occupancy or OccupancyMap(GridSpec(side, cfg.cell_size_m), map_params or MapParams())
        if self.map.grid.area_size_m != side:
            raise ValueError("occupancy map does not match the world size")
        self.paths = list(paths)
        self.main_paths = list(paths)
        self._stacks: dict = {}
        self.avoid = avoid or EXPLORE_AVOIDANCE
        self.limits = VehicleLimits(min_speed=sc.actuator.min_speed, max_speed=sc.actuator.max_speed,
                                    max_turn_rate=sc.actuator.max_turn_rate, max_accel=sc.actuator.max_accel)
        rejoin = RejoinParams(spare_speed=False)  # exploration closes at v_d (gcs.control.follower)
        if cfg.rejoin_out_m > 0:
            rejoin = replace(rejoin, radius_out=cfg.rejoin_out_m, radius_in=cfg.rejoin_in_m)
        self.ctrl = FuzzyFormationController(sc.formation(), gains, surface=True, rejoin=rejoin)
        self._formation0 = self.ctrl.formation
        self._off = np.stack([self._formation0.offsets_x, self._formation0.offsets_y])   # (2, R)
        self.governor = GovernorParams(slow_speed_m_s=cfg.slow_speed_m_s, slow_near_m=cfg.slow_near_m,
                                       slow_far_m=cfg.slow_far_m, turn_speed_m_s=cfg.turn_speed_m_s,
                                       wait_slot_error_m=cfg.wait_slot_error_m)
        self.governed = self.governor.active
        self.v_scale = np.ones(len(worlds))
        self.state = self.ctrl.initial_state(self.B)
        if starts is None:
            x0, y0, th0 = sc.start_poses()
            starts = (np.tile(x0, (self.B, 1)), np.tile(y0, (self.B, 1)), np.tile(th0, (self.B, 1)))
        lx, ly, lth = (np.array(a, dtype=float) for a in starts)
        self.x = lx + self.origin[:, :1]
        self.y = ly + self.origin[:, 1:]
        self.th = lth
        self.v = np.zeros((self.B, self.R))
        self.t = 0.0
        self.k = 0
        self.dt = sc.dt_s
        s, _ = self._project(np.zeros(self.B), np.full(self.B, 1e9))
        self.s = s
        self.s_main = s.copy()
        self.aoi = aoi if aoi is not None else (0.0, 0.0, self.size, self.size)
        self.tiles = MapTiles(self.map, self.origin, self.size, cfg.cell_size_m, self.aoi, window_m=window_m,
                              field_period_steps=field_period_steps, swept_period_steps=swept_period_steps)
        self.tiles.build(self.k, self.x, self.y, force=True)
        self.detour = detour
        self.detour_checked_at = np.full(self.B, -np.inf)
        self.detours_planned = 0
        self.mode = np.full(self.B, Mode.FOLLOW, dtype=np.int8)   # detour / stall-escape supervisor state
        self.escape_end = np.full(self.B, np.inf)       # arc length on paths[b] where that detour rejoins
        self._init_record(record_every)
        self.last_changes = []
        # fault knob: f(rng, ranges (N, beams), det (detected, fwd, right)) -> same, corrupted copies
        self.sensor_faults = sensor_faults

    # ------------------------------------------------------------------ helpers

    def _init_record(self, record_every: int) -> None:
        B = self.B
        self.scores = ExploreScores(self.big, self.origin, self.size, self.cfg.rover_radius_m, B, self.R)
        self.path_len = np.zeros(B)
        self.record_every = record_every
        self.cov_t, self.cov_hist, self.track = [], [], []
        self.time_to_target = np.full(B, np.nan)

    # the GCS map's tiles and fields (see MapTiles)
    @property
    def fields(self) -> list:
        return self.tiles.fields

    @property
    def n_tile(self) -> int:
        return self.tiles.n_tile

    @property
    def cell0(self) -> np.ndarray:
        return self.tiles.cell0

    def tile_layers(self, b: int):
        return self.tiles.layers(b)

    def coverage(self) -> np.ndarray:
        return self.tiles.coverage()

    @property
    def escaping(self) -> np.ndarray:
        """(B,) bool: following a stall-escape detour."""
        return self.mode == Mode.ESCAPE

    def _nearest_cells(self) -> dict:
        """Centres of the nearest rock / mine cell of the GCS map to every rover: kind -> (cx, cy) (B, R),
        NaN where the map holds none."""
        st = self.tiles.stack
        w = np.repeat(np.arange(self.B), self.R)
        row, col = st.cells(w, self.x.ravel(), self.y.ravel())
        out = {}
        for k in ("rock", "mine"):
            cx, cy = st.nearest(k, w, row, col)
            out[k] = (cx.reshape(self.B, self.R), cy.reshape(self.B, self.R))
        return out

    def slot_errors(self) -> np.ndarray:
        """(B, R) distance of every rover from its formation slot (0 for the leader)."""
        return slot_errors(self.x, self.y, self.th, *self._off)

    def _stacked(self, which: str) -> PolylineStack:
        """The current (``paths``) or main (``main_paths``) path of every formation as one
        :class:`PolylineStack`, rebuilt when a detour replaced one of them."""
        paths = getattr(self, which)
        st = self._stacks.get(which)
        if st is None or not st.holds(paths):
            st = self._stacks[which] = PolylineStack(paths)
        return st

    def _project(self, s_lo, s_hi):
        """Leader's projection on its current path within [s_lo, s_hi] (B,): (s, distance)."""
        return project_each(self._stacked("paths"), self.x[:, 0] - self.origin[:, 0], self.y[:, 0] - self.origin[:, 1], s_lo, s_hi)

    def _project_main(self):
        """Leader's projection on its main (mission) path, in a window from where it last was."""
        return project_each(self._stacked("main_paths"), self.x[:, 0] - self.origin[:, 0], self.y[:, 0] - self.origin[:, 1],
                            self.s_main - 1.0, self.s_main + 3 * self.cfg.lookahead_m + 40.0)

    def _speed_scale(self, ranges, cells) -> np.ndarray:
        """Speed governor inputs (map + live fan, turns ahead, slot errors) -> v_d share per world (B,)."""
        gp = self.governor
        obstacle = turning = slot = None
        if gp.slow_speed_m_s > 0:
            usable = self.fan.max_range_m - self.avoid.sensor_max_range_margin_m
            sensed = sensed_obstacle_distance(self.x, self.y, self.th, ranges, self.fan.beam_angles_rad, usable,
                                              self.origin, self.size)
            known = known_obstacle_distance(self.x, self.y, cells, self.cfg.cell_size_m)
            obstacle = np.minimum(sensed, known.min(axis=1))
        if gp.turn_speed_m_s > 0:
            behind = float(np.max(np.abs(self._off[0]))) + 2.0
            turning = path_turning(self.paths, self.s, behind, self.cfg.slow_far_m)
        if gp.wait_slot_error_m > 0:
            slot = self.slot_errors()[:, 1:].max(axis=1) if self.R > 1 else np.zeros(self.B)
        return speed_scale(float(np.max(self._formation0.v_d)), gp, obstacle_m=obstacle, turning=turning,
                           slot_error_m=slot)

    def _brake(self, vb: np.ndarray, cells) -> np.ndarray:
        """Stopping-distance caps (B, R) towards the other rovers and the nearest rock / mine cell of the map."""
        cfg, rr = self.cfg, self.cfg.rover_radius_m
        kw = dict(max_accel_m_s2=self.limits.max_accel, dt_s=self.dt)
        if cfg.rover_brake and self.R > 1:
            vb = np.minimum(vb, rover_brake_cap(self.x, self.y, self.th, self.v, rover_radius_m=rr,
                                                gap_m=cfg.rover_brake_gap_m, **kw))
        if cfg.obstacle_brake:
            g = cfg.obstacle_brake_gap_m
            # distance to a rock cell's edge, to a mine cell's centre
            stop = {"rock": 0.5 * cfg.cell_size_m + rr + g, "mine": rr + g}
            for k, (cx, cy) in cells.items():
                vb = np.minimum(vb, obstacle_brake_cap(self.x, self.y, self.th, cx, cy, stop_m=stop[k], **kw))
        return vb

    def local_distance(self, b: int, p: DetourParams):
        """Map distance of world b around its leader, as far as a detour with params p can reach."""
        rock, mine, _ = self.tile_layers(b)
        start = (self.x[b, 0] - self.origin[b, 0], self.y[b, 0] - self.origin[b, 1])
        return local_obstacle_distance(rock, mine, self.cfg.cell_size_m, start, p.horizon_m + p.max_offset_m + 10.0,
                                       p.mine_extra_m)

    # ------------------------------------------------------------------ one step
    def sense_and_map(self):
        """Simulated sensors -> GCS map. Returns (ranges (B, R, beams), list of non-empty CellChanges)."""
        X, Y, TH = self.x.ravel(), self.y.ravel(), self.th.ravel()
        r = fan_scan(self.big, self.fan, X, Y, TH, self.rng)
        dets = detect_mines(self.big, self.det, X, Y, TH, self.rng)
        if len(dets.mine):
            self.scores.mines_passed[dets.mine] = True
        d, f, rr = nearest_mine_reports(dets, X.size)
        r_map = r
        if self.sensor_faults is not None:
            r_map, (d, f, rr) = self.sensor_faults(self.rng, r.copy(), (d.copy(), f.copy(), rr.copy()))
        changes = []
        ch = self.map.update_fan(X, Y, TH, r_map, self.fan.beam_angles_rad, self.fan.max_range_m)
        if len(ch):
            changes.append(ch)
        ch2 = self.map.update_detector(X, Y, TH, d, f, rr, self.det.radius_m)
        if len(ch2):
            changes.append(ch2)
        # a rover may see several mines at once: report the others too (one report per mine)
        if len(dets.mine) > int(d.sum()):
            ch3 = self.map.update_detector(X[dets.rover], Y[dets.rover], TH[dets.rover],
                                           np.ones(len(dets.rover), np.uint8), dets.forward_m, dets.right_m,
                                           self.det.radius_m)
            if len(ch3):
                changes.append(ch3)
        for c in changes:
            self.tiles.mark_dirty(c)
        return r_map.reshape(self.B, self.R, -1), changes

    def _repulsion(self, ranges, mode):
        """Avoidance per tile (own map field and border): repulsion (B, R, 2) capped, and the size of its
        hard part (rock + mine + sensor) (B, R); the obstacle push is scaled by the supervisor's
        share for its mode (:func:`gcs.control.supervisor.obstacle_push_share`)."""
        B, R = self.B, self.R
        share = obstacle_push_share(mode, R)
        world = np.repeat(np.arange(B), R)
        border = (self.origin[:, 0], self.origin[:, 1]) if self.tiles.windowed else None
        comps = repulsion_components_stacked(self.tiles.stack, world, self.x, self.y, self.th, self.avoid,
                                             beam_ranges_m=ranges.reshape(B * R, -1),
                                             beam_angles_rad=self.fan.beam_angles_rad,
                                             beam_max_range_m=self.fan.max_range_m, border_origin=border)
        for k in ("rock", "mine", "sensor"):
            comps[k] = comps[k] * share.reshape(-1)[:, None]     # x 1.0 (exact) where the mode does not damp
        tot = sum(comps.values())
        n = np.hypot(tot[:, 0], tot[:, 1])
        capv = self.avoid.max_repulsion_m_s
        rep = tot * np.where(n > capv, capv / np.maximum(n, 1e-12), 1.0)[:, None]
        h = comps["rock"] + comps["mine"] + comps["sensor"]
        return rep.reshape(B, R, 2), np.hypot(h[:, 0], h[:, 1]).reshape(B, R)

    def _reference(self):
        """Leader progress along its path and main path; the supervisor; the reference point (B,) x 2."""
        la = self.cfg.lookahead_m
        s, _ = self._project(self.s - 1.0, self.s + 3 * la)
        self.s = np.maximum(self.s, s)
        sm, _ = self._project_main()
        self.s_main = np.maximum(self.s_main, sm)
        if self.detour is not None:
            self.detour.update(self)
        rx, ry = points_at(self._stacked("paths"), self.s + la)
        return rx + self.origin[:, 0], ry + self.origin[:, 1]

    def step(self):
        """Advance one dt. Returns the non-empty CellChanges of this step (in seq order)."""
        B, R = self.B, self.R
        ranges, changes = self.sense_and_map()
        self.tiles.build(self.k, self.x, self.y)
        rx, ry = self._reference()
        cells = self._nearest_cells() if (self.cfg.obstacle_brake or self.governor.slow_speed_m_s > 0) else {}
        if self.governed:
            self.v_scale = self._speed_scale(ranges, cells)
        # the one formation step, the leader at the governed speed (v_scale stays 1 when ungoverned)
        v, w, self.state = self.ctrl.step(self.t, self.x, self.y, self.th, rx, ry, self.v, self.state, self.dt,
                                          v_lead=self._formation0.v_d * self.v_scale)
        rep, hard = self._repulsion(ranges, self.mode)
        # the escape ends where its detour rejoins the main path (paths[b] is detour + rest of the mission)
        _, self.mode = transition(self.mode, escape_end_events(self.mode, self.s, self.escape_end))
        goal = escape_goal_heading(self.mode, self.x, self.y, rx, ry)
        goal = None if goal is None else goal.ravel()
        vb, wb = blend(v.ravel(), w.ravel(), self.th.ravel(), rep.reshape(-1, 2), self.avoid, goal)
        vb, wb = self._brake(vb.reshape(B, R), cells), wb.reshape(B, R)
        vb, wb = limit_command(vb, wb, self.v, self.limits, self.dt)
        stop = self.done() | (self.mode == Mode.HOLD)   # a finished (or held) formation stops where it is
        vb[stop], wb[stop] = 0.0, 0.0
        x0, y0 = self.x[:, 0].copy(), self.y[:, 0].copy()
        self.x, self.y, self.th = unicycle_step(self.x, self.y, self.th, vb, wb, self.dt)
        self.v = vb
        self.t += self.dt
        self.k += 1
        self.path_len += np.hypot(self.x[:, 0] - x0, self.y[:, 0] - y0)
        self._score(hard[:, 0])
        return changes

    def _score(self, leader_hard) -> None:
        lx, ly = self.x - self.origin[:, :1], self.y - self.origin[:, 1:]
        # leader avoidance episodes and rejoin (cross-track distance to its *main* path)
        lcross = self._stacked("main_paths").distance(lx[:, 0], ly[:, 0])
        self.scores.update(self.t, self.x, self.y, leader_hard > 0.05, lcross, self.done())
        if self.k % self.record_every == 0:
            cov = self.coverage()
            self.cov_t.append(self.t)
            self.cov_hist.append(cov)
            hit = np.isnan(self.time_to_target) & (cov >= self.cfg.coverage_target)
            self.time_to_target[hit] = self.t
            self.track.append(np.stack([lx, ly], axis=-1))

    def progress(self) -> np.ndarray:
        return np.array([s / p.length for s, p in zip(self.s_main, self.main_paths)])

    def done(self) -> np.ndarray:
        """Per world: mission complete (coverage target reached or leader at the end of its path)."""
        end = np.array([s >= p.length - 0.5 for s, p in zip(self.s, self.paths)])
        return end | ~np.isnan(self.time_to_target)

    @property
    def mines_passed(self) -> np.ndarray:
        return self.scores.mines_passed

    def result(self) -> BatchResult:
        cov = self.coverage()
        sc = self.scores
        return BatchResult(
            t_end_s=self.t, min_rock_clearance_m=sc.min_rock, min_mine_distance_m=sc.min_mine,
            min_rover_distance_m=sc.min_rover, min_border_distance_m=sc.min_border,
            rock_contacts=sc.rock_contacts, mine_contacts=sc.mine_contacts, rover_contacts=sc.rover_contacts,
            left_area=sc.left_area, avoidances=[[tuple(e) for e in eps] for eps in sc.episodes],
            path_length_m=self.path_len, progress=self.progress(), coverage=cov,
            coverage_t=np.array(self.cov_t), coverage_hist=np.array(self.cov_hist).reshape(-1, self.B),
            time_to_target_s=self.time_to_target,
            track=np.array(self.track) if self.track else None)

    def run(self, max_time_s: float, on_changes=None) -> BatchResult:
        n = int(round(max_time_s / self.dt))
        for _ in range(n):
            ch = self.step()
            if on_changes is not None and ch:
                on_changes(self, ch)
            if self.done().all():
                break
        return self.result()



class GADetour:
    """Carries out the supervisor's actions (:mod:`gcs.control.supervisor`) inside :class:`ExploreLoop`
    with the GA planner :func:`gcs.control.detour.plan_detour` (one formation at a time).

    Every ``check_every_m`` of leader progress, the next ``horizon_m`` of the current path is checked
    against the tile's known obstacles; if blocked, the path is replaced by the detour followed by the
    rest of the path; a stalled leader gets a longer, wider escape detour back onto its main path.
    Planned detours are kept in ``plans`` (world, time, waypoints, cost, straight cost).
    """

    def __init__(self, params=None, seed: int = 1, escape: bool = True) -> None:
        self.params = params or DetourParams()
        self.seed = seed
        self.escape = escape
        self.plans: list = []
        self.escapes: list = []          # (world, time) of every stall escape
        self._prog_s = self._prog_t = None

    def _plan(self, lp: "ExploreLoop", b: int, path: Polyline, s0: float, p: DetourParams, seed: int, dist=None):
        start = (lp.x[b, 0] - lp.origin[b, 0], lp.y[b, 0] - lp.origin[b, 1])
        if dist is None:
            dist = lp.local_distance(b, p)
        wps, cost, straight = plan_detour(start, path.point, s0, dist, p, seed)
        self.plans.append((b, lp.t, wps, cost, straight))
        lp.detours_planned += 1
        return wps

    def _escape(self, lp: "ExploreLoop", b: int) -> None:
        """Stalled (a potential-field trap): plan a longer, wider detour on the GCS map from where the
        leader is back onto its *main* path, and follow it."""
        p = replace(self.params, horizon_m=self.params.escape_horizon_m, max_offset_m=self.params.escape_offset_m)
        path = lp.main_paths[b]
        s0 = float(lp.s_main[b])
        p = replace(p, horizon_m=min(p.horizon_m, path.length - s0 - 1.0))
        wps = self._plan(lp, b, path, s0, p, self.seed + 1000 + len(self.plans))
        self.escapes.append((b, lp.t))
        lp.paths[b] = splice(wps, path, s0 + p.horizon_m)
        lp.s[b] = 0.0
        lp.detour_checked_at[b] = p.horizon_m * 0.5
        lp.escape_end[b] = Polyline(wps).length

    def _detour(self, lp: "ExploreLoop", b: int, dist) -> None:
        """The path ahead is blocked: replace it by a detour followed by the rest of the current path."""
        p = self.params
        path, s0 = lp.paths[b], lp.s[b]
        wps = self._plan(lp, b, path, s0, p, self.seed + len(self.plans), dist)
        lp.paths[b] = splice(wps, path, s0 + p.horizon_m)
        lp.s[b] = 0.0
        lp.detour_checked_at[b] = 0.0 + p.horizon_m * 0.5   # re-check once half-way along the detour

    def events(self, lp: "ExploreLoop"):
        """This step's supervisor events (B,) and the map distance of every formation found blocked."""
        p = self.params
        if self._prog_s is None:
            self._prog_s, self._prog_t = lp.s_main.copy(), np.full(lp.B, lp.t)
        ev, self._prog_s, self._prog_t = stall_events(
            lp.s_main, self._prog_s, self._prog_t, lp.t, lp.done(), [q.length for q in lp.main_paths],
            stall_s=p.stall_s, stall_progress_m=p.stall_progress_m, escape_horizon_m=p.escape_horizon_m,
            escape=self.escape)
        chk, look = check_events(lp.s, lp.detour_checked_at, [q.length for q in lp.paths],
                                 check_every_m=p.check_every_m, horizon_m=p.horizon_m)
        look &= ev == Event.NONE                 # a stall comes first: no check in the same step
        ev = np.where(ev == Event.NONE, chk, ev)
        dists = {}
        for b in np.flatnonzero(look):
            dist = lp.local_distance(b, p)
            if path_blocked(dist, lp.paths[b].point, lp.s[b], p.horizon_m, 0.5 * lp.cfg.cell_size_m, p.corridor_m):
                ev[b], dists[b] = Event.BLOCKED, dist
            else:
                ev[b] = Event.CLEAR
        return ev, dists

    def update(self, lp: "ExploreLoop") -> None:
        ev, dists = self.events(lp)
        action, lp.mode = transition(lp.mode, ev)
        for b in np.flatnonzero(action != Action.NONE):      # in world order: the plans' seeds depend on it
            if action[b] == Action.MARK_CHECKED:
                lp.detour_checked_at[b] = lp.s[b]
            elif action[b] == Action.PLAN_DETOUR:
                self._detour(lp, b, dists[b])
            elif action[b] == Action.PLAN_ESCAPE:
                self._escape(lp, b)
