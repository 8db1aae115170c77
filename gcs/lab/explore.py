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

TOML (inside the scenario's free-form ``[world]`` section)::

    [world.explore]                       # all optional
    area = [x0, y0, x1, y1]               # area of interest (default: whole world minus 2 m)
    coverage_target = 0.95                # share of AoI cells swept that ends the mission
    lane_overlap = 0.1                    # lawnmower lanes overlap by this share of the swath
    lookahead_m = 6.0
    max_time_s = 3600.0
    cell_size_m = 1.0
    rover_radius_m = 0.5
    detour = true                         # GA detour around known obstacles
    detour_seed = 1

    [world.sensors]
    fan_fov_deg = 120.0
    fan_beams = 15
    fan_range_m = 15.0
    fan_noise_m = 0.05
    fan_outlier_prob = 0.0
    detector_radius_m = 3.0

Everything else in ``[world]`` is the sim world (:func:`sim.world.world_from_toml`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from gcs.control.avoidance import AvoidanceParams, build_field, repulsion_components
from gcs.control.follower import RejoinParams
from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import DEFAULT_GAINS
from gcs.mapping import GridSpec, MapParams, OccupancyMap
from gcs.scenario import Scenario, ScenarioError
from sim.kinematics import VehicleLimits, limit_command, unicycle_step
from sim.sensors import DistanceFan, MineDetector, detect_mines, fan_scan, nearest_mine_reports
from sim.world import World, WorldConfigError, signed_distance, world_from_toml

__all__ = ["ExploreConfig", "SensorConfig", "Polyline", "lawnmower", "formation_swath", "explore_config",
           "tile_worlds", "ExploreLoop", "BatchResult", "fillet", "sweep_path"]


# --------------------------------------------------------------------------- config


@dataclass(frozen=True)
class SensorConfig:
    fan_fov_deg: float = 120.0
    fan_beams: int = 15
    fan_range_m: float = 15.0
    fan_noise_m: float = 0.05
    fan_outlier_prob: float = 0.0
    detector_radius_m: float = 3.0

    def fan(self) -> DistanceFan:
        return DistanceFan(fov_rad=math.radians(self.fan_fov_deg), beam_count=self.fan_beams,
                           max_range_m=self.fan_range_m, noise_std_m=self.fan_noise_m,
                           outlier_prob=self.fan_outlier_prob)

    def detector(self) -> MineDetector:
        return MineDetector(radius_m=self.detector_radius_m)


@dataclass(frozen=True)
class ExploreConfig:
    area: tuple[float, float, float, float] | None = None
    coverage_target: float = 0.95
    lane_overlap: float = 0.1
    lookahead_m: float = 6.0
    max_time_s: float = 3600.0
    cell_size_m: float = 1.0
    rover_radius_m: float = 0.5
    detour: bool = True
    detour_seed: int = 1
    stall_escape: bool = True             # forced GA detour when the leader makes no progress (see GADetour)
    # sweep path (gcs explore): perimeter lap first, corners filleted (U-turns become semicircles)
    perimeter: bool = False
    corner_radius_m: float = 0.0          # 0: sharp corners (the plain lawnmower)
    # speed governor (0 = off): the formation's v_d is scaled down near known / sensed obstacles,
    # in turns and while a follower is away from its slot
    slow_speed_m_s: float = 0.0           # speed within slow_near_m of an obstacle (and the floor)
    slow_near_m: float = 8.0
    slow_far_m: float = 20.0              # full v_d beyond this distance
    turn_speed_m_s: float = 0.0           # speed while the path ahead turns (0 = no turn slow-down)
    wait_slot_error_m: float = 0.0        # a follower this far from its slot slows the leader (0 = off)
    # follower rejoin supervisor (line of sight to the slot) beyond rejoin_out_m, fuzzy law again inside
    # rejoin_in_m; 0 = the controller's default (RejoinParams(), sized for the paper's formation units)
    rejoin_out_m: float = 0.0
    rejoin_in_m: float = 0.0
    # rover-rover braking: no rover drives towards another faster than it can stop short of it
    # (sqrt(2 a d) on the gap left, a = 80 % of max_accel); the repulsion alone starts 3 m out and a
    # re-slotting follower at 4-5 m/s cannot stop in that
    rover_brake: bool = False
    rover_brake_gap_m: float = 0.5       # gap (between rover outlines) the braking aims to keep
    # the same braking towards the nearest rock cell and mine cell of the GCS map (a mine first seen by
    # the detector 6 m ahead of a rover at 6 m/s is inside its stopping distance)
    obstacle_brake: bool = False
    obstacle_brake_gap_m: float = 1.0    # gap between the rover's outline and a rock cell's edge / a mine's cell centre
    sensors: SensorConfig = field(default_factory=SensorConfig)

    def __post_init__(self) -> None:
        if not 0 < self.coverage_target <= 1:
            raise ValueError(f"coverage_target must be in (0, 1], got {self.coverage_target}")
        if not 0 <= self.lane_overlap < 1:
            raise ValueError(f"lane_overlap must be in [0, 1), got {self.lane_overlap}")
        if (self.rejoin_out_m > 0 or self.rejoin_in_m > 0) and not 0 < self.rejoin_in_m < self.rejoin_out_m:
            raise ValueError(f"need 0 < rejoin_in_m < rejoin_out_m, got {self.rejoin_in_m}, {self.rejoin_out_m}")
        for k in ("slow_speed_m_s", "corner_radius_m", "turn_speed_m_s", "wait_slot_error_m"):
            if not (math.isfinite(getattr(self, k)) and getattr(self, k) >= 0):
                raise ValueError(f"{k} must be finite and >= 0, got {getattr(self, k)}")
        if not 0 < self.slow_near_m < self.slow_far_m:
            raise ValueError(f"need 0 < slow_near_m < slow_far_m, got {self.slow_near_m}, {self.slow_far_m}")
        for k in ("lookahead_m", "max_time_s", "cell_size_m", "rover_radius_m"):
            if not (math.isfinite(getattr(self, k)) and getattr(self, k) > 0):
                raise ValueError(f"{k} must be finite and > 0, got {getattr(self, k)}")
        if self.area is not None:
            x0, y0, x1, y1 = self.area
            if not (x1 > x0 and y1 > y0):
                raise ValueError(f"area must be [x0, y0, x1, y1] with x1 > x0 and y1 > y0, got {list(self.area)}")


def _typed(table: dict, cls, where: str, source: str) -> dict:
    allowed = {f.name: f for f in cls.__dataclass_fields__.values() if f.name != "sensors"}
    out = {}
    for k, v in table.items():
        if k not in allowed:
            raise ScenarioError(f"{source}: unknown key '{where}.{k}' (allowed: {', '.join(allowed)})")
        t = allowed[k].type
        if k == "area":
            if not (isinstance(v, list) and len(v) == 4 and all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                                                for a in v)):
                raise ScenarioError(f"{source}: key '{where}.area' must be [x0, y0, x1, y1], got {v!r}")
            out[k] = tuple(float(a) for a in v)
        elif t in ("bool",) or t is bool:
            if not isinstance(v, bool):
                raise ScenarioError(f"{source}: key '{where}.{k}' must be a boolean, got {v!r}")
            out[k] = v
        elif t in ("int",) or t is int:
            if not isinstance(v, int) or isinstance(v, bool):
                raise ScenarioError(f"{source}: key '{where}.{k}' must be an integer, got {v!r}")
            out[k] = v
        else:
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ScenarioError(f"{source}: key '{where}.{k}' must be a finite number, got {v!r}")
            out[k] = float(v)
    return out


def explore_config(sc: Scenario, rng: np.random.Generator | None = None) -> tuple[World, ExploreConfig]:
    """Split the scenario's ``[world]`` into the sim world and the exploration config (validated)."""
    w = dict(sc.world)
    if "size" not in w:
        raise ScenarioError(f"{sc.source}: exploration needs a [world] section with 'size'")
    ex = w.pop("explore", {})
    se = w.pop("sensors", {})
    if not isinstance(ex, dict) or not isinstance(se, dict):
        raise ScenarioError(f"{sc.source}: [world.explore] and [world.sensors] must be tables")
    try:
        sens = SensorConfig(**_typed(se, SensorConfig, "world.sensors", sc.source))
        sens.fan(), sens.detector()
        cfg = ExploreConfig(sensors=sens, **_typed(ex, ExploreConfig, "world.explore", sc.source))
        world = world_from_toml(w, source=sc.source, rng=rng)
    except WorldConfigError as e:
        raise ScenarioError(str(e)) from None
    except (ValueError, TypeError) as e:
        raise ScenarioError(f"{sc.source}: [world]: {e}") from None
    if cfg.area is not None:
        x0, y0, x1, y1 = cfg.area
        if x0 < 0 or y0 < 0 or x1 > world.size or y1 > world.size:
            raise ScenarioError(f"{sc.source}: key 'world.explore.area' {list(cfg.area)} is not inside the "
                                f"{world.size:g} m world")
    return world, cfg


# --------------------------------------------------------------------------- paths


class Polyline:
    """A path through K >= 2 vertices; arc length s from the first vertex (vectorised point())."""

    def __init__(self, pts) -> None:
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        keep = np.r_[True, np.hypot(*np.diff(p, axis=0).T) > 1e-9]
        p = p[keep]
        if len(p) < 2:
            raise ValueError("Polyline needs >= 2 distinct vertices")
        self.pts = p
        seg = np.diff(p, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.seg_dir = seg / self.seg_len[:, None]
        self.s_at = np.r_[0.0, np.cumsum(self.seg_len)]
        self.length = float(self.s_at[-1])

    def point(self, s):
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        k = np.clip(np.searchsorted(self.s_at, s, side="right") - 1, 0, len(self.seg_len) - 1)
        t = s - self.s_at[k]
        return self.pts[k, 0] + t * self.seg_dir[k, 0], self.pts[k, 1] + t * self.seg_dir[k, 1]

    def heading(self, s):
        """Direction (rad) of the segment at arc length s (vectorised)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        k = np.clip(np.searchsorted(self.s_at, s, side="right") - 1, 0, len(self.seg_len) - 1)
        return np.arctan2(self.seg_dir[k, 1], self.seg_dir[k, 0])

    def turn_within(self, s, behind_m: float, ahead_m: float, step_m: float = 2.0) -> float:
        """Largest heading change (rad) of the path within [s - behind_m, s + ahead_m] relative to its
        heading at s."""
        q = s + np.arange(-behind_m, ahead_m + 1e-9, step_m)
        d = np.angle(np.exp(1j * (self.heading(q) - self.heading(s))))
        return float(np.max(np.abs(d)))

    def project_window(self, x, y, s_lo, s_hi):
        """Closest path point with arc length in [s_lo, s_hi] (per point): returns (s, distance)."""
        x = np.asarray(x, dtype=float)[:, None]
        y = np.asarray(y, dtype=float)[:, None]
        a = self.pts[None, :-1]
        t = (x - a[..., 0]) * self.seg_dir[:, 0] + (y - a[..., 1]) * self.seg_dir[:, 1]
        s = self.s_at[None, :-1] + np.clip(t, 0.0, self.seg_len)
        s = np.clip(s, np.asarray(s_lo)[:, None], np.asarray(s_hi)[:, None])
        px, py = self.point(s)
        d = np.hypot(px - x, py - y)
        k = np.argmin(d, axis=1)
        i = np.arange(len(k))
        return s[i, k], d[i, k]

    def distance(self, x, y):
        """Distance from points (N,) to the whole path."""
        n = np.size(x)
        return self.project_window(np.ravel(x), np.ravel(y), np.zeros(n), np.full(n, self.length))[1]


def formation_swath(offsets_y, detector_radius_m: float) -> float:
    """Width swept by the formation's mine detectors across its direction of travel (contiguous discs)."""
    oy = np.sort(np.asarray(offsets_y, dtype=float))
    gaps = np.diff(oy)
    if np.any(gaps > 2 * detector_radius_m):
        # discs do not overlap: only the widest contiguous band counts
        return 2 * detector_radius_m
    return float(oy[-1] - oy[0] + 2 * detector_radius_m)


def lawnmower(area, swath_m: float, overlap: float, turn_margin_m: float = 0.0) -> np.ndarray:
    """Boustrophedon waypoints over area (x0, y0, x1, y1): lanes along x, spacing swath*(1 - overlap)."""
    x0, y0, x1, y1 = area
    spacing = swath_m * (1.0 - overlap)
    h = y1 - y0
    n = max(1, int(math.ceil((h - swath_m) / spacing)) + 1) if h > swath_m else 1
    ys = y0 + swath_m / 2 + np.arange(n) * spacing
    ys = np.minimum(ys, y1 - swath_m / 2) if h > swath_m else np.full(n, (y0 + y1) / 2)
    pts = []
    xa, xb = x0 + turn_margin_m, x1 - turn_margin_m
    for i, yl in enumerate(ys):
        a, b = (xa, xb) if i % 2 == 0 else (xb, xa)
        pts += [(a, yl), (b, yl)]
    return np.array(pts)


def fillet(pts, radius_m: float, step_rad: float = math.radians(10.0)) -> np.ndarray:
    """Replace every interior corner of a polyline by a circular arc of radius_m (clipped to half the
    shorter adjacent segment), sampled every step_rad. A lawnmower's two 90 deg corners a lane spacing
    apart become a semicircle when radius_m >= spacing / 2."""
    p = np.asarray(pts, dtype=float)
    if radius_m <= 0 or len(p) < 3:
        return p
    out = [p[0]]
    for i in range(1, len(p) - 1):
        a, b, c = p[i - 1], p[i], p[i + 1]
        u, w = b - a, c - b
        lu, lw = np.hypot(*u), np.hypot(*w)
        if lu < 1e-9 or lw < 1e-9:
            continue
        u, w = u / lu, w / lw
        turn = math.atan2(u[0] * w[1] - u[1] * w[0], u @ w)
        if abs(turn) < 1e-6:
            out.append(b)
            continue
        half = abs(turn) / 2
        r = min(radius_m, 0.5 * min(lu, lw) / math.tan(half))
        t = r * math.tan(half)                       # tangent length from the corner
        p0 = b - u * t
        side = 1.0 if turn > 0 else -1.0
        ctr = p0 + side * r * np.array([-u[1], u[0]])
        a0 = math.atan2(p0[1] - ctr[1], p0[0] - ctr[0])
        n = max(2, int(math.ceil(abs(turn) / step_rad)) + 1)
        ang = a0 + side * np.linspace(0.0, abs(turn), n)
        out.extend(np.stack([ctr[0] + r * np.cos(ang), ctr[1] + r * np.sin(ang)], axis=1))
    out.append(p[-1])
    return np.array(out)


def sweep_path(area, swath_m: float, overlap: float, turn_margin_m: float, start_xy, *,
               perimeter: bool = True, corner_radius_m: float = 0.0) -> np.ndarray:
    """The exploration path: from start_xy, one counter-clockwise lap half a swath inside the area's
    border (it sweeps the band the lane turn-arounds cannot), then a lawnmower over the area left
    inside that band, every corner filleted with corner_radius_m. Vertices (K, 2)."""
    x0, y0, x1, y1 = area
    if not perimeter:
        wps = lawnmower(area, swath_m, overlap, turn_margin_m=turn_margin_m)
        return fillet(np.vstack([start_xy, wps]), corner_radius_m)
    h = swath_m / 2
    band = swath_m * (1.0 - overlap)
    inner = (x0 + band, y0 + band, x1 - band, y1 - band)
    wps = lawnmower(inner, swath_m, overlap, turn_margin_m=turn_margin_m)
    sx, sy = start_xy
    lap = [(sx, sy), (max(sx, x0 + h) + h, y0 + h), (x1 - h, y0 + h), (x1 - h, y1 - h), (x0 + h, y1 - h),
           (x0 + h, wps[0, 1])]
    return fillet(np.vstack([lap, wps]), corner_radius_m)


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

#: Avoidance for metre-scale formations (slots ~6 m apart): influence zones shorter than the
#: library defaults so that a mine 4 m off the path does not scatter the formation.
EXPLORE_AVOIDANCE = AvoidanceParams(rock_margin_m=1.0, rock_influence_m=6.0, mine_margin_m=2.0,
                                    mine_influence_m=6.0, sensor_margin_m=1.0, sensor_influence_m=6.0,
                                    rover_margin_m=1.5, rover_influence_m=4.0, border_margin_m=1.0,
                                    border_influence_m=5.0)


#: Share of the leader's obstacle push kept while it follows a stall-escape detour.
ESCAPE_PUSH_SHARE = 0.3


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
        self.fan = cfg.sensors.fan()
        self.det = cfg.sensors.detector()
        gap = 3 * self.fan.max_range_m + 10.0
        gap = math.ceil(gap / cfg.cell_size_m) * cfg.cell_size_m
        self.big, self.origin, side = tile_worlds(worlds, gap)
        self.map = occupancy or OccupancyMap(GridSpec(side, cfg.cell_size_m), map_params or MapParams())
        if self.map.grid.area_size_m != side:
            raise ValueError("occupancy map does not match the world size")
        self.n_tile = int(math.ceil(self.size / cfg.cell_size_m))
        c = cfg.cell_size_m
        self.cell0 = np.rint(self.origin / c).astype(int)   # (B, 2) col, row of each tile's first cell
        self.paths = list(paths)
        self.main_paths = list(paths)
        self.avoid = avoid or EXPLORE_AVOIDANCE
        self.limits = VehicleLimits(min_speed=sc.actuator.min_speed, max_speed=sc.actuator.max_speed,
                                    max_turn_rate=sc.actuator.max_turn_rate, max_accel=sc.actuator.max_accel)
        rejoin = RejoinParams()
        if cfg.rejoin_out_m > 0:
            rejoin = replace(rejoin, radius_out=cfg.rejoin_out_m, radius_in=cfg.rejoin_in_m)
        self.ctrl = FuzzyFormationController(sc.formation(), gains, surface=True, rejoin=rejoin)
        self._formation0 = self.ctrl.formation
        self._off = np.stack([self._formation0.offsets_x, self._formation0.offsets_y])   # (2, R)
        self.governed = cfg.slow_speed_m_s > 0 or cfg.turn_speed_m_s > 0 or cfg.wait_slot_error_m > 0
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
        self.fields = [None] * self.B
        self.dirty = np.ones(self.B, dtype=bool)
        self.swept_dirty = np.zeros(self.B, dtype=bool)
        self.last_build = np.full(self.B, -10 ** 9)
        self.window_cells = int(math.ceil(window_m / cfg.cell_size_m))
        self.win_c = np.zeros((self.B, 2))
        self.field_period = field_period_steps
        self.swept_period = swept_period_steps
        z1 = np.zeros((1, 1), np.uint8)
        self.border_fields = [build_field(z1, z1, z1, self.size, tuple(o), area_size_m=self.size)
                              for o in self.origin]
        self._build_fields(force=True)
        # area of interest per tile, as a cell mask
        n = self.n_tile
        cc = (np.arange(n) + 0.5) * c
        if aoi is None:
            aoi = (0.0, 0.0, self.size, self.size)
        self.aoi = aoi
        ax0, ay0, ax1, ay1 = aoi
        self.aoi_mask = ((cc[:, None] >= ay0) & (cc[:, None] < ay1)) & ((cc[None, :] >= ax0) & (cc[None, :] < ax1))
        self.aoi_cells = max(1, int(self.aoi_mask.sum()))
        self.detour = detour
        self.detour_until = np.full(self.B, -np.inf)   # s on the main path where the detour rejoins
        self.detour_checked_at = np.full(self.B, -np.inf)
        self.detours_planned = 0
        self.escaping = np.zeros(self.B, dtype=bool)    # following a stall-escape detour
        self.escape_end = np.full(self.B, np.inf)       # arc length on paths[b] where that detour rejoins
        # scores
        B, R = self.B, self.R
        self.min_rock = np.full(B, np.inf)
        self.min_mine = np.full(B, np.inf)
        self.min_rover = np.full(B, np.inf)
        self.min_border = np.full(B, np.inf)
        self.rock_contacts = np.zeros(B, dtype=int)
        self.mine_contacts = np.zeros(B, dtype=int)
        self.rover_contacts = np.zeros(B, dtype=int)
        self.left_area = np.zeros(B, dtype=bool)
        self.path_len = np.zeros(B)
        self._avoiding = np.zeros(B, dtype=bool)
        self._ep: list[list] = [[] for _ in range(B)]
        self._open: list = [None] * B
        self._mine_tree = cKDTree(self.big.mines) if len(self.big.mines) else None
        self.mines_passed = np.zeros(len(self.big.mines), dtype=bool)   # came within detector range of a rover
        self.record_every = record_every
        self.cov_t, self.cov_hist, self.track = [], [], []
        self.time_to_target = np.full(B, np.nan)
        self.last_changes = []
        # fault knob: f(rng, ranges (N, beams), det (detected, fwd, right)) -> same, corrupted copies
        self.sensor_faults = sensor_faults

    # ------------------------------------------------------------------ helpers
    def _project(self, s_lo, s_hi):
        xs, ys = self.x[:, 0] - self.origin[:, 0], self.y[:, 0] - self.origin[:, 1]
        s = np.empty(self.B)
        d = np.empty(self.B)
        for b, p in enumerate(self.paths):
            s[b], d[b] = (a[0] for a in p.project_window(xs[b:b + 1], ys[b:b + 1], s_lo[b:b + 1], s_hi[b:b + 1]))
        return s, d

    def _project_main(self):
        xs, ys = self.x[:, 0] - self.origin[:, 0], self.y[:, 0] - self.origin[:, 1]
        out = [p.project_window(xs[b:b + 1], ys[b:b + 1], self.s_main[b:b + 1] - 1.0,
                                self.s_main[b:b + 1] + 3 * self.cfg.lookahead_m + 40.0)
               for b, p in enumerate(self.main_paths)]
        return np.array([o[0][0] for o in out]), np.array([o[1][0] for o in out])

    def _known_distance(self, b: int) -> np.ndarray:
        """Distance (m) from each rover of world b to the nearest rock / mine cell of the GCS map (R,)."""
        f = self.fields[b]
        out = np.full(self.R, np.inf)
        if f is None:
            return out
        c = f.cell_size_m
        x, y = self.x[b], self.y[b]
        col = np.clip(np.floor((x - f.origin_x_m) / c), 0, f.shape[1] - 1).astype(np.intp)
        row = np.clip(np.floor((y - f.origin_y_m) / c), 0, f.shape[0] - 1).astype(np.intp)
        for idx in (f.rock_idx, f.mine_idx):
            if idx is not None:
                cx = f.origin_x_m + (idx[1, row, col] + 0.5) * c
                cy = f.origin_y_m + (idx[0, row, col] + 0.5) * c
                out = np.minimum(out, np.hypot(x - cx, y - cy) - 0.5 * c)
        return out

    def slot_errors(self) -> np.ndarray:
        """(B, R) distance of every rover from its formation slot (0 for the leader)."""
        c, sn = np.cos(self.th[:, :1]), np.sin(self.th[:, :1])
        ox, oy = self._off
        sx = self.x[:, :1] + c * ox - sn * oy
        sy = self.y[:, :1] + sn * ox + c * oy
        return np.hypot(self.x - sx, self.y - sy)

    def _speed_scale(self, ranges) -> np.ndarray:
        """Speed governor: v_d share per world (B,) from obstacles (map + live fan), turns and slot errors."""
        cfg = self.cfg
        vd = float(np.max(self._formation0.v_d))
        v = np.full(self.B, vd)
        if cfg.slow_speed_m_s > 0:
            r = np.where(np.isfinite(ranges) & (ranges > 0)
                         & (ranges < self.fan.max_range_m - self.avoid.sensor_max_range_margin_m), ranges, np.inf)
            # returns from the area's own walls are not obstacles (the GCS knows where the border is)
            a = self.th[:, :, None] + self.fan.beam_angles_rad[None, None, :]
            rf = np.where(np.isfinite(r), r, 0.0)
            hx = self.x[:, :, None] - self.origin[:, :1, None] + rf * np.cos(a)
            hy = self.y[:, :, None] - self.origin[:, 1:, None] + rf * np.sin(a)
            wall = np.minimum(np.minimum(hx, self.size - hx), np.minimum(hy, self.size - hy)) < 1.0
            r = np.where(wall, np.inf, r)
            d = r.min(axis=(1, 2))
            d = np.minimum(d, [self._known_distance(b).min() for b in range(self.B)])
            k = np.clip((d - cfg.slow_near_m) / (cfg.slow_far_m - cfg.slow_near_m), 0.0, 1.0)
            v = np.minimum(v, cfg.slow_speed_m_s + (vd - cfg.slow_speed_m_s) * k)
        if cfg.turn_speed_m_s > 0:
            behind = float(np.max(np.abs(self._off[0]))) + 2.0
            turning = np.array([p.turn_within(si, behind, cfg.slow_far_m) > math.radians(15.0)
                                for p, si in zip(self.paths, self.s)])
            v = np.where(turning, np.minimum(v, cfg.turn_speed_m_s), v)
        if cfg.wait_slot_error_m > 0 and self.R > 1:
            e = self.slot_errors()[:, 1:].max(axis=1)
            w = cfg.wait_slot_error_m
            v = np.minimum(v, vd * np.clip(1.0 - (e - w) / (2.0 * w), 0.3, 1.0))
        return np.clip(v / vd, 0.05, 1.0)

    def _rover_brake(self, vb: np.ndarray) -> np.ndarray:
        """Cap each rover's speed (B, R) so that its closing speed on every other rover ahead of it stays
        below sqrt(2 a (gap - rover_brake_gap_m)), with the other rover's current velocity."""
        a = 0.8 * self.limits.max_accel
        dx = self.x[:, None, :] - self.x[:, :, None]          # [b, i, j]: from i to j
        dy = self.y[:, None, :] - self.y[:, :, None]
        d = np.hypot(dx, dy)
        dn = np.where(d > 0, d, 1.0)
        ux, uy = dx / dn, dy / dn
        cos_i = np.cos(self.th)[:, :, None] * ux + np.sin(self.th)[:, :, None] * uy   # i's heading towards j
        away_j = self.v[:, None, :] * (np.cos(self.th)[:, None, :] * ux + np.sin(self.th)[:, None, :] * uy)
        gap = d - 2 * self.cfg.rover_radius_m - self.cfg.rover_brake_gap_m
        allowed = np.sqrt(2 * a * np.maximum(gap, 0.0)) - a * self.dt + away_j     # i's speed towards j
        cap = np.where((cos_i > 0.05) & (d > 0), np.maximum(allowed, 0.0) / np.maximum(cos_i, 0.05), np.inf)
        cap[:, np.arange(self.R), np.arange(self.R)] = np.inf
        return np.minimum(vb, cap.min(axis=2))

    def _obstacle_brake(self, vb: np.ndarray) -> np.ndarray:
        """Cap each rover's speed (B, R) so that its speed towards the nearest rock cell and the nearest
        mine cell of the map stays below sqrt(2 a (distance - rover radius - obstacle_brake_gap_m)), distance to
        the rock cell's edge, to the mine cell's centre."""
        a = 0.8 * self.limits.max_accel
        out = vb.copy()
        g = self.cfg.obstacle_brake_gap_m
        for b in range(self.B):
            f = self.fields[b]
            if f is None:
                continue
            c = f.cell_size_m
            x, y, th = self.x[b], self.y[b], self.th[b]
            col = np.clip(np.floor((x - f.origin_x_m) / c), 0, f.shape[1] - 1).astype(np.intp)
            row = np.clip(np.floor((y - f.origin_y_m) / c), 0, f.shape[0] - 1).astype(np.intp)
            for idx, stop in ((f.rock_idx, 0.5 * c + self.cfg.rover_radius_m + g), (f.mine_idx, self.cfg.rover_radius_m + g)):
                if idx is None:
                    continue
                dx = f.origin_x_m + (idx[1, row, col] + 0.5) * c - x
                dy = f.origin_y_m + (idx[0, row, col] + 0.5) * c - y
                d = np.hypot(dx, dy)
                cos_i = (np.cos(th) * dx + np.sin(th) * dy) / np.where(d > 0, d, 1.0)
                allowed = np.maximum(np.sqrt(2 * a * np.maximum(d - stop, 0.0)) - a * self.dt, 0.0)
                cap = np.where(cos_i > 0.05, allowed / np.maximum(cos_i, 0.05), np.inf)
                out[b] = np.minimum(out[b], cap)
        return out

    def tile_layers(self, b: int):
        c0, r0 = self.cell0[b]
        n = self.n_tile
        sl = (slice(r0, r0 + n), slice(c0, c0 + n))
        return self.map.rock[sl], self.map.mine[sl], self.map.swept[sl]

    def _build_fields(self, force=False) -> None:
        due = self.dirty & (self.k - self.last_build >= self.field_period)
        due |= self.swept_dirty & (self.k - self.last_build >= self.swept_period)
        if force:
            due[:] = True
        if self.n_tile > self.window_cells:
            # big maps: build the field over a window around the formation (EDT cost ~ window, not map)
            cx = (self.x.mean(axis=1) - self.origin[:, 0]) / self.cfg.cell_size_m
            cy = (self.y.mean(axis=1) - self.origin[:, 1]) / self.cfg.cell_size_m
            far = np.hypot(cx - self.win_c[:, 0], cy - self.win_c[:, 1]) > self.window_cells / 4
            due |= far
        for b in np.flatnonzero(due):
            rock, mine, swept = self.tile_layers(b)
            org = tuple(self.origin[b])
            if self.n_tile > self.window_cells:
                w = self.window_cells
                c0 = int(np.clip(cx[b] - w / 2, 0, self.n_tile - w))
                r0 = int(np.clip(cy[b] - w / 2, 0, self.n_tile - w))
                self.win_c[b] = (c0 + w / 2, r0 + w / 2)
                sl = (slice(r0, r0 + w), slice(c0, c0 + w))
                rock, mine, swept = rock[sl], mine[sl], swept[sl]
                org = (org[0] + c0 * self.cfg.cell_size_m, org[1] + r0 * self.cfg.cell_size_m)
            self.fields[b] = build_field(rock, mine, swept, self.cfg.cell_size_m, org, area_size_m=self.size)
            self.last_build[b] = self.k
        self.dirty &= ~due
        self.swept_dirty &= ~due

    def _mark_dirty(self, ch) -> None:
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
        out = np.empty(self.B)
        for b in range(self.B):
            sw = self.tile_layers(b)[2]
            out[b] = np.count_nonzero(sw[self.aoi_mask]) / self.aoi_cells
        return out

    # ------------------------------------------------------------------ one step
    def sense_and_map(self):
        """Simulated sensors -> GCS map. Returns (ranges (B, R, beams), list of non-empty CellChanges)."""
        X, Y, TH = self.x.ravel(), self.y.ravel(), self.th.ravel()
        r = fan_scan(self.big, self.fan, X, Y, TH, self.rng)
        dets = detect_mines(self.big, self.det, X, Y, TH, self.rng)
        if len(dets.mine):
            self.mines_passed[dets.mine] = True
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
            self._mark_dirty(c)
        return r_map.reshape(self.B, self.R, -1), changes

    def step(self):
        """Advance one dt. Returns the non-empty CellChanges of this step (in seq order)."""
        B, R = self.B, self.R
        ranges, changes = self.sense_and_map()
        self._build_fields()
        # leader reference on its path
        la = self.cfg.lookahead_m
        s, cross = self._project(self.s - 1.0, self.s + 3 * la)
        self.s = np.maximum(self.s, s)
        sm, _ = self._project_main()
        self.s_main = np.maximum(self.s_main, sm)
        if self.detour is not None:
            self.detour.update(self)
        ref = np.array([p.point(si + la) for p, si in zip(self.paths, self.s)])
        rx, ry = ref[:, 0] + self.origin[:, 0], ref[:, 1] + self.origin[:, 1]
        if self.governed:
            self.v_scale = self._speed_scale(ranges)
        # the one formation step, the leader at the governed speed (v_scale stays 1 when ungoverned)
        v, w, self.state = self.ctrl.step(self.t, self.x, self.y, self.th, rx, ry, self.v, self.state, self.dt,
                                          v_lead=self._formation0.v_d * self.v_scale)
        # avoidance, per tile (own map field and border)
        rep = np.zeros((B, R, 2))
        hard = np.zeros((B, R))
        for b in range(B):
            comps = repulsion_components(self.fields[b], self.x[b], self.y[b], self.th[b], self.avoid,
                                         beam_ranges_m=ranges[b], beam_angles_rad=self.fan.beam_angles_rad,
                                         beam_max_range_m=self.fan.max_range_m)
            if self.n_tile > self.window_cells:
                comps["border"] = repulsion_components(self.border_fields[b], self.x[b], self.y[b], self.th[b],
                                                       self.avoid)["border"]
            if self.escaping[b]:
                # following a stall-escape detour planned with clearance on this very map: the leader's
                # obstacle push is damped so that it no longer balances the pull along the detour
                for k in ("rock", "mine", "sensor"):
                    comps[k] = comps[k] * np.r_[ESCAPE_PUSH_SHARE, np.ones(R - 1)][:, None]
            tot = sum(comps.values())
            n = np.hypot(tot[:, 0], tot[:, 1])
            capv = self.avoid.max_repulsion_m_s
            rep[b] = tot * np.where(n > capv, capv / np.maximum(n, 1e-12), 1.0)[:, None]
            h = comps["rock"] + comps["mine"] + comps["sensor"]
            hard[b] = np.hypot(h[:, 0], h[:, 1])
        from gcs.control.avoidance import blend
        goal = None
        # the escape ends where its detour rejoins the main path (paths[b] is detour + rest of the mission)
        esc = self.escaping & (self.s < self.escape_end - 0.5)
        self.escaping &= esc
        if esc.any():       # leaving a trap: the leader's v_cmd points at its reference on the detour
            goal = np.full((B, R), np.nan)
            goal[esc, 0] = np.arctan2(ry - self.y[:, 0], rx - self.x[:, 0])[esc]
            goal = goal.ravel()
        vb, wb = blend(v.ravel(), w.ravel(), self.th.ravel(), rep.reshape(-1, 2), self.avoid, goal)
        vb, wb = vb.reshape(B, R), wb.reshape(B, R)
        if self.cfg.rover_brake and R > 1:
            vb = self._rover_brake(vb)
        if self.cfg.obstacle_brake:
            vb = self._obstacle_brake(vb)
        vb, wb = limit_command(vb, wb, self.v, self.limits, self.dt)
        fin = self.done()                       # a finished formation stops where it is
        vb[fin], wb[fin] = 0.0, 0.0
        x0, y0 = self.x[:, 0].copy(), self.y[:, 0].copy()
        self.x, self.y, self.th = unicycle_step(self.x, self.y, self.th, vb, wb, self.dt)
        self.v = vb
        self.t += self.dt
        self.k += 1
        self.path_len += np.hypot(self.x[:, 0] - x0, self.y[:, 0] - y0)
        self._score(hard[:, 0], cross)
        return changes

    def _score(self, leader_hard, cross) -> None:
        B, R = self.B, self.R
        rr = self.cfg.rover_radius_m
        X, Y = self.x.ravel(), self.y.ravel()
        dr = signed_distance(self.big, X, Y).reshape(B, R) - rr
        self.min_rock = np.minimum(self.min_rock, dr.min(axis=1))
        self.rock_contacts += (dr <= 0).any(axis=1)
        if self._mine_tree is not None:
            dm, _ = self._mine_tree.query(np.stack([X, Y], 1))
            dm = dm.reshape(B, R)
            self.min_mine = np.minimum(self.min_mine, dm.min(axis=1))
            self.mine_contacts += (dm <= rr).any(axis=1)
        lx, ly = self.x - self.origin[:, :1], self.y - self.origin[:, 1:]
        db = np.minimum(np.minimum(lx, self.size - lx), np.minimum(ly, self.size - ly))
        self.min_border = np.minimum(self.min_border, db.min(axis=1) - rr)
        self.left_area |= (db <= 0).any(axis=1)
        if R > 1:
            dx = self.x[:, :, None] - self.x[:, None, :]
            dy = self.y[:, :, None] - self.y[:, None, :]
            d = np.hypot(dx, dy) + np.eye(R)[None] * 1e9
            dmin = d.reshape(B, -1).min(axis=1)
            self.min_rover = np.minimum(self.min_rover, dmin - 2 * rr)
            self.rover_contacts += dmin <= 2 * rr
        # leader avoidance episodes and rejoin (cross-track distance to its *main* path)
        lcross = np.array([p.distance(lx[b, :1], ly[b, :1])[0] for b, p in enumerate(self.main_paths)])
        on = (leader_hard > 0.05) & ~self.done()    # a finished formation has stopped: no avoidance
        for b in range(B):
            ep = self._open[b]
            if on[b]:
                if ep is None or (ep[2] is not None and not math.isnan(ep[2])):
                    ep = [self.t, self.t, math.nan, lcross[b]]
                    self._open[b] = ep
                    self._ep[b].append(ep)
                ep[1] = self.t
                ep[2] = math.nan
                ep[3] = max(ep[3], lcross[b])
            elif ep is not None and math.isnan(ep[2]):
                ep[3] = max(ep[3], lcross[b])
                if lcross[b] <= 1.0:
                    ep[2] = self.t
                    self._open[b] = None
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

    def result(self) -> BatchResult:
        cov = self.coverage()
        return BatchResult(
            t_end_s=self.t, min_rock_clearance_m=self.min_rock, min_mine_distance_m=self.min_mine,
            min_rover_distance_m=self.min_rover, min_border_distance_m=self.min_border,
            rock_contacts=self.rock_contacts, mine_contacts=self.mine_contacts, rover_contacts=self.rover_contacts,
            left_area=self.left_area, avoidances=[[tuple(e) for e in eps] for eps in self._ep],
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
    """Drives :func:`gcs.control.detour.plan_detour` inside :class:`ExploreLoop` (one formation at a time).

    Every ``check_every_m`` of leader progress, the next ``horizon_m`` of the current path is checked
    against the tile's known obstacles; if blocked, the path is replaced by the detour followed by the
    rest of the main path.  Planned detours are kept in ``plans`` (world, time, waypoints, cost, straight cost).
    """

    def __init__(self, params=None, seed: int = 1, escape: bool = True) -> None:
        from gcs.control.detour import DetourParams

        self.params = params or DetourParams()
        self.seed = seed
        self.escape = escape
        self.plans: list = []
        self.escapes: list = []          # (world, time) of every stall escape
        self._prog_s = self._prog_t = None

    def _escape(self, lp: "ExploreLoop", b: int) -> None:
        """Stalled (a potential-field trap): plan a longer, wider detour on the GCS map from where the
        leader is back onto its *main* path, and follow it."""
        from gcs.control.detour import ObstacleDistance, plan_detour

        p = replace(self.params, horizon_m=self.params.escape_horizon_m, max_offset_m=self.params.escape_offset_m)
        path = lp.main_paths[b]
        s0 = float(lp.s_main[b])
        if s0 + 0.5 * p.horizon_m >= path.length:
            return
        p = replace(p, horizon_m=min(p.horizon_m, path.length - s0 - 1.0))
        rock, mine, _ = lp.tile_layers(b)
        c = lp.cfg.cell_size_m
        half = int(math.ceil((p.horizon_m + p.max_offset_m + 10.0) / c))
        lc = int((lp.x[b, 0] - lp.origin[b, 0]) / c)
        lr = int((lp.y[b, 0] - lp.origin[b, 1]) / c)
        c0, r0 = max(0, lc - half), max(0, lr - half)
        sl = (slice(r0, lr + half), slice(c0, lc + half))
        dist = ObstacleDistance(rock[sl], mine[sl], c, (c0 * c, r0 * c), p.mine_extra_m)
        start = (lp.x[b, 0] - lp.origin[b, 0], lp.y[b, 0] - lp.origin[b, 1])
        wps, cost, straight = plan_detour(start, path.point, s0, dist, p, self.seed + 1000 + len(self.plans))
        self.plans.append((b, lp.t, wps, cost, straight))
        self.escapes.append((b, lp.t))
        lp.detours_planned += 1
        tail = np.array([pt for pt, s in zip(path.pts, path.s_at) if s > s0 + p.horizon_m + 1e-9])
        lp.paths[b] = Polyline(np.vstack([wps, tail]) if len(tail) else wps)
        lp.s[b] = 0.0
        lp.detour_checked_at[b] = p.horizon_m * 0.5
        lp.escaping[b] = True
        lp.escape_end[b] = Polyline(wps).length

    def update(self, lp: "ExploreLoop") -> None:
        from gcs.control.detour import ObstacleDistance, blocked, plan_detour

        p = self.params
        if self._prog_s is None:
            self._prog_s, self._prog_t = lp.s_main.copy(), np.full(lp.B, lp.t)
        fin = lp.done()
        for b in range(lp.B):
            if lp.s_main[b] > self._prog_s[b] + p.stall_progress_m or fin[b]:
                self._prog_s[b], self._prog_t[b] = lp.s_main[b], lp.t
            elif self.escape and lp.t - self._prog_t[b] > p.stall_s:
                self._escape(lp, b)
                self._prog_s[b], self._prog_t[b] = lp.s_main[b], lp.t
                continue
            if lp.s[b] - lp.detour_checked_at[b] < p.check_every_m:
                continue
            lp.detour_checked_at[b] = lp.s[b]
            path = lp.paths[b]
            s0 = lp.s[b]
            if s0 + p.horizon_m >= path.length:
                continue
            ahead = np.stack(path.point(s0 + np.arange(0.0, p.horizon_m, 0.5 * lp.cfg.cell_size_m)), axis=1)
            rock, mine, _ = lp.tile_layers(b)
            c = lp.cfg.cell_size_m
            half = int(math.ceil((p.horizon_m + p.max_offset_m + 10.0) / c))
            lc = int((lp.x[b, 0] - lp.origin[b, 0]) / c)
            lr = int((lp.y[b, 0] - lp.origin[b, 1]) / c)
            c0, r0 = max(0, lc - half), max(0, lr - half)
            sl = (slice(r0, lr + half), slice(c0, lc + half))
            dist = ObstacleDistance(rock[sl], mine[sl], c, (c0 * c, r0 * c), p.mine_extra_m)
            if not blocked(dist, ahead, p.corridor_m):
                continue
            start = (lp.x[b, 0] - lp.origin[b, 0], lp.y[b, 0] - lp.origin[b, 1])
            wps, c, c0 = plan_detour(start, path.point, s0, dist, p, self.seed + len(self.plans))
            self.plans.append((b, lp.t, wps, c, c0))
            lp.detours_planned += 1
            s_end = s0 + p.horizon_m
            rest = [v for v in path.pts if True]
            tail = np.array([pt for pt, s in zip(path.pts, path.s_at) if s > s_end + 1e-9])
            new = np.vstack([wps, tail]) if len(tail) else wps
            lp.paths[b] = Polyline(new)
            lp.s[b] = 0.0
            lp.escaping[b] = False              # a regular detour replaces whatever was being followed
            lp.detour_checked_at[b] = 0.0 + p.horizon_m * 0.5   # re-check once half-way along the detour
            del rest
