"""The simulated world: a square area with rocks, hidden land mines and borders.

The area is the square ``[0, size] x [0, size]`` in world units (the paper's
"square area with N units on each side"; one unit is treated as one metre).
Rocks are circles or simple polygons (convex or concave, either winding);
mines are points that only the mine detector can see.  Everything here is pure:
functions take arrays and return arrays, randomness comes only from a passed
``numpy.random.Generator``.

TOML section (``[world]`` of a scenario file; pass the parsed table to
:func:`world_from_toml`)::

    [world]
    size = 200.0                       # side of the square area, units (> 0)
    mines = [[50.0, 60.0], [120, 30]]  # mine positions (optional)

    [[world.rocks]]                    # zero or more rocks
    type = "circle"
    center = [40.0, 40.0]
    radius = 5.0                       # > 0

    [[world.rocks]]
    type = "polygon"
    vertices = [[80, 80], [95, 82], [90, 100]]   # >= 3 vertices, simple polygon

    [world.random]                     # optional: add seeded random rocks/mines
    seed = 7                           # Generator seed (used only if no rng is passed)
    rock_density_per_km2 = 400.0       # expected rocks per 1e6 square units
    rock_radius = [2.0, 6.0]           # [min, max] rock size (circumradius)
    polygon_fraction = 0.5             # share of rocks that are polygons
    concave_fraction = 0.5             # share of polygons that are concave (star)
    mine_count = 10
    mine_rock_clearance = 2.0          # mines at least this far from any rock
    start_center = [10.0, 100.0]       # keep-out circle around the start region
    start_radius = 20.0
    start_clearance = 5.0              # extra clearance from the start circle
    lane = [[0, 100], [200, 100]]      # optional keep-out segment (a lane) ...
    lane_half_width = 0.0              # ... of this half width (0 = no lane)
    border_clearance = 2.0             # rocks/mines keep this far from borders
    mines_in_lane = false              # true: mines may lie in the lane (rocks never do)

The tables are frozen dataclasses (:class:`WorldSection`, :class:`RandomWorldSpec`)
checked by fleetbase.config: unknown keys and bad values raise
:class:`WorldConfigError` (a UserError) naming the key and the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from fleetbase.config import InvalidConfigError, load_table, setting

__all__ = [
    "WorldConfigError",
    "World",
    "RandomWorldSpec",
    "world_from_toml",
    "random_world",
    "signed_distance",
    "point_in_rock",
    "in_contact",
    "distance_to_border",
    "nearest_rock_distance",
]


class WorldConfigError(InvalidConfigError):
    """A world TOML section (or a World built in code) is invalid."""


def _as_points(x, y) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"x shape {x.shape} != y shape {y.shape}")
    return x, y


@dataclass(frozen=True, eq=False)
class World:
    """Ground truth of one world.

    size: side of the square area (units); circles: (C, 3) [cx, cy, r];
    polygons: tuple of (K_i, 2) vertex arrays; mines: (M, 2) positions.
    ``edges`` (E, 4) [x0, y0, x1, y1] and ``edge_start`` (P,) are derived:
    polygon p owns edges ``edge_start[p] : edge_start[p + 1]``.
    """

    size: float
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    polygons: tuple = ()
    mines: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    edges: np.ndarray = field(init=False, repr=False)
    edge_start: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.size) and self.size > 0):
            raise WorldConfigError(f"world size must be finite and > 0, got {self.size!r}")
        circles = np.asarray(self.circles, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(circles)):
            raise WorldConfigError("circle rocks contain non-finite values")
        if np.any(circles[:, 2] <= 0):
            bad = int(np.flatnonzero(circles[:, 2] <= 0)[0])
            raise WorldConfigError(f"circle rock {bad}: radius must be > 0")
        polys = []
        for i, p in enumerate(self.polygons):
            p = np.asarray(p, dtype=float)
            if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
                raise WorldConfigError(f"polygon rock {i}: need >= 3 vertices of [x, y], got shape {p.shape}")
            if not np.all(np.isfinite(p)):
                raise WorldConfigError(f"polygon rock {i}: non-finite vertex")
            if abs(_polygon_area(p)) <= 0:
                raise WorldConfigError(f"polygon rock {i}: zero area")
            polys.append(p)
        mines = np.asarray(self.mines, dtype=float).reshape(-1, 2)
        if not np.all(np.isfinite(mines)):
            raise WorldConfigError("mines contain non-finite positions")
        object.__setattr__(self, "circles", circles)
        object.__setattr__(self, "polygons", tuple(polys))
        object.__setattr__(self, "mines", mines)
        if polys:
            edges = np.concatenate([np.hstack([p, np.roll(p, -1, axis=0)]) for p in polys])
            starts = np.cumsum([0] + [len(p) for p in polys[:-1]])
        else:
            edges = np.zeros((0, 4))
            starts = np.zeros(0, dtype=int)
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "edge_start", np.asarray(starts, dtype=np.intp))

    @property
    def rock_count(self) -> int:
        return len(self.circles) + len(self.polygons)


def _polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


# --------------------------------------------------------------------------- geometry


def _segment_distance(px, py, edges):
    """Distance from points (N,) to segments (E, 4); returns (N, E)."""
    x0, y0, x1, y1 = (edges[:, k][None, :] for k in range(4))
    dx, dy = x1 - x0, y1 - y0
    L2 = dx * dx + dy * dy
    t = ((px[:, None] - x0) * dx + (py[:, None] - y0) * dy) / np.where(L2 > 0, L2, 1.0)
    t = np.clip(t, 0.0, 1.0)
    qx = x0 + t * dx - px[:, None]
    qy = y0 + t * dy - py[:, None]
    return np.hypot(qx, qy)


def _crossings(px, py, edges):
    """Even-odd rule: (N, E) bool, True where a +x ray from the point crosses the edge."""
    x0, y0, x1, y1 = (edges[:, k][None, :] for k in range(4))
    pyc = py[:, None]
    straddle = (y0 > pyc) != (y1 > pyc)
    dy = np.where(y1 != y0, y1 - y0, 1.0)
    xint = x0 + (pyc - y0) * (x1 - x0) / dy
    return straddle & (px[:, None] < xint)


def _per_rock_signed(world: World, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Signed distance of flat points (N,) to every rock; (N, C + P), < 0 inside."""
    cols = []
    if len(world.circles):
        c = world.circles
        cols.append(np.hypot(px[:, None] - c[:, 0], py[:, None] - c[:, 1]) - c[:, 2])
    if len(world.polygons):
        d = _segment_distance(px, py, world.edges)
        dmin = np.minimum.reduceat(d, world.edge_start, axis=1)
        cross = np.add.reduceat(_crossings(px, py, world.edges).astype(np.int32), world.edge_start, axis=1)
        inside = (cross % 2) == 1
        cols.append(np.where(inside, -dmin, dmin))
    if not cols:
        return np.full((px.size, 0), np.inf)
    return np.concatenate(cols, axis=1)


def _polygon_candidates(world: World, px: np.ndarray, py: np.ndarray, upper: np.ndarray):
    """(point, polygon) pairs whose polygon may hold the point's nearest signed distance: the point is
    inside the polygon's bounding box, or its distance to that box is at most ``upper`` (N,) or the
    distance to a polygon's first vertex (both >= the nearest signed distance), with a margin far
    above rounding."""
    ex, ey = world.edges[:, 0], world.edges[:, 1]
    e0, e1 = world.edge_start, np.r_[world.edge_start[1:], len(world.edges)]
    bx0, bx1 = np.minimum.reduceat(ex, e0), np.maximum.reduceat(ex, e0)
    by0, by1 = np.minimum.reduceat(ey, e0), np.maximum.reduceat(ey, e0)
    lb = np.hypot(np.maximum(np.maximum(bx0 - px[:, None], px[:, None] - bx1), 0.0),
                  np.maximum(np.maximum(by0 - py[:, None], py[:, None] - by1), 0.0))
    ub = np.minimum(upper, np.hypot(px[:, None] - ex[e0], py[:, None] - ey[e0]).min(axis=1))
    n, q = np.nonzero((lb <= (ub + 1e-6 * (1.0 + np.abs(ub)))[:, None]) | (lb <= 0.0))   # inside the box: may be < 0
    return n, q, e1[q] - e0[q]


def _signed_culled(world: World, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """min over rocks of :func:`_per_rock_signed` (finite points), evaluating only the polygons that can
    hold the minimum: the same per-edge arithmetic, so the same floats as the dense evaluation."""
    out = np.full(px.shape, np.inf)
    if len(world.circles):
        c = world.circles
        out = (np.hypot(px[:, None] - c[:, 0], py[:, None] - c[:, 1]) - c[:, 2]).min(axis=1)
    if not len(world.polygons):
        return out
    n, q, cnt = _polygon_candidates(world, px, py, out)
    if not n.size:
        return out
    first = np.r_[0, np.cumsum(cnt)[:-1]]                       # each pair's first row
    pair = np.repeat(np.arange(n.size), cnt)
    ej = world.edge_start[q][pair] + (np.arange(pair.size) - first[pair])
    x0, y0, x1, y1 = (world.edges[ej, k] for k in range(4))
    qx_, qy_ = px[n][pair], py[n][pair]
    dx, dy = x1 - x0, y1 - y0
    L2 = dx * dx + dy * dy
    t = np.clip(((qx_ - x0) * dx + (qy_ - y0) * dy) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    d = np.hypot(x0 + t * dx - qx_, y0 + t * dy - qy_)
    straddle = (y0 > qy_) != (y1 > qy_)
    xint = x0 + (qy_ - y0) * (x1 - x0) / np.where(y1 != y0, y1 - y0, 1.0)
    cross = np.add.reduceat((straddle & (qx_ < xint)).astype(np.int32), first)
    dmin = np.minimum.reduceat(d, first)
    np.minimum.at(out, n, np.where(cross % 2 == 1, -dmin, dmin))
    return out


def signed_distance(world: World, x, y, *, chunk: int = 4096) -> np.ndarray:
    """Signed distance from points to the nearest rock (negative inside a rock).

    x, y: arrays of any equal shape; returns the same shape. +inf if no rocks.
    Polygons out of reach of a point's nearest rock are culled (:func:`_signed_culled`); the
    result equals :func:`signed_distance_dense`.
    """
    x, y = _as_points(x, y)
    px, py = x.ravel(), y.ravel()
    out = np.full(px.shape, np.inf)
    if world.rock_count == 0:
        return out.reshape(x.shape)
    fin = np.isfinite(px) & np.isfinite(py)
    for s in range(0, px.size, chunk):
        sl = slice(s, s + chunk)
        f = fin[sl]
        if f.all():
            out[sl] = _signed_culled(world, px[sl], py[sl])
        else:
            out[sl] = _per_rock_signed(world, px[sl], py[sl]).min(axis=1)
    return out.reshape(x.shape)


def signed_distance_dense(world: World, x, y, *, chunk: int = 4096) -> np.ndarray:
    """:func:`signed_distance` evaluating every rock for every point (the reference)."""
    x, y = _as_points(x, y)
    px, py = x.ravel(), y.ravel()
    out = np.full(px.shape, np.inf)
    if world.rock_count == 0:
        return out.reshape(x.shape)
    for s in range(0, px.size, chunk):
        d = _per_rock_signed(world, px[s:s + chunk], py[s:s + chunk])
        out[s:s + chunk] = d.min(axis=1)
    return out.reshape(x.shape)


nearest_rock_distance = signed_distance


def point_in_rock(world: World, x, y) -> np.ndarray:
    """Bool array: point lies inside or on a rock."""
    return signed_distance(world, x, y) <= 0.0


def distance_to_border(world: World, x, y) -> np.ndarray:
    """Distance to the nearest border; negative outside the area."""
    x, y = _as_points(x, y)
    return np.minimum(np.minimum(x, world.size - x), np.minimum(y, world.size - y))


def in_contact(world: World, x, y, rover_radius: float) -> np.ndarray:
    """Bool array: a disc rover of ``rover_radius`` at (x, y) touches a rock or a border."""
    if rover_radius < 0:
        raise ValueError(f"rover_radius must be >= 0, got {rover_radius}")
    return (signed_distance(world, x, y) <= rover_radius) | (distance_to_border(world, x, y) <= rover_radius)


# --------------------------------------------------------------------------- TOML

@dataclass(frozen=True)
class RandomWorldSpec:
    """Parameters of a seeded random world (see module docstring for units)."""

    size: float = setting(200.0, in_file=False)   # in TOML: [world] size
    rock_density_per_km2: float = 400.0
    rock_radius: tuple[float, float] = (2.0, 6.0)
    polygon_fraction: float = 0.5
    concave_fraction: float = 0.5
    mine_count: int = 10
    mine_rock_clearance: float = 2.0
    start_center: tuple[float, float] | None = None
    start_radius: float = 0.0
    start_clearance: float = 0.0
    lane: tuple[tuple[float, float], tuple[float, float]] | None = None
    lane_half_width: float = 0.0
    border_clearance: float = 2.0
    mines_in_lane: bool = False
    seed: int | None = None

    def __post_init__(self) -> None:
        if not self.size > 0:
            raise WorldConfigError(f"random world: size must be > 0, got {self.size}")
        if self.rock_density_per_km2 < 0:
            raise WorldConfigError("random world: rock_density_per_km2 must be >= 0")
        lo, hi = self.rock_radius
        if not (0 < lo <= hi):
            raise WorldConfigError(f"random world: rock_radius must satisfy 0 < min <= max, got {self.rock_radius}")
        for name in ("polygon_fraction", "concave_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise WorldConfigError(f"random world: {name} must be in [0, 1], got {v}")
        if self.mine_count < 0:
            raise WorldConfigError("random world: mine_count must be >= 0")
        for name in ("mine_rock_clearance", "start_radius", "start_clearance", "lane_half_width", "border_clearance"):
            if getattr(self, name) < 0:
                raise WorldConfigError(f"random world: {name} must be >= 0")


def _three_vertices(vertices: tuple) -> None:
    if len(vertices) < 3:
        raise ValueError(f"a polygon needs >= 3 vertices, got {len(vertices)}")


@dataclass(frozen=True, kw_only=True)
class CircleRock:
    """[[world.rocks]] type = "circle"."""

    type: Literal["circle"]
    center: tuple[float, float]
    radius: float = setting(gt=0)


@dataclass(frozen=True, kw_only=True)
class PolygonRock:
    """[[world.rocks]] type = "polygon" (a simple polygon, either winding)."""

    type: Literal["polygon"]
    vertices: tuple[tuple[float, float], ...] = setting(check=_three_vertices)


@dataclass(frozen=True, kw_only=True)
class WorldSection:
    """A [world] table (without the [world.random] sub-table, checked against RandomWorldSpec)."""

    size: float = setting(gt=0)
    rocks: tuple[CircleRock | PolygonRock, ...] = ()
    mines: tuple[tuple[float, float], ...] = ()
    random: dict | None = None


def world_from_toml(section: Mapping, *, source: str = "<world>", rng: np.random.Generator | None = None) -> World:
    """Build a World from a parsed ``[world]`` TOML table.

    If the table has a ``random`` sub-table, random rocks and mines are added to
    the explicit ones, drawn from ``rng`` (or from ``default_rng(random.seed)``
    when ``rng`` is None; a missing seed is then an error).
    """
    ws = load_table(WorldSection, section, where=source, section="world", error=WorldConfigError)
    circles = [(r.center[0], r.center[1], r.radius) for r in ws.rocks if isinstance(r, CircleRock)]
    polys = [np.array(r.vertices) for r in ws.rocks if isinstance(r, PolygonRock)]
    try:
        base = World(size=ws.size, circles=np.array(circles).reshape(-1, 3), polygons=tuple(polys),
                     mines=np.array(ws.mines).reshape(-1, 2))
    except WorldConfigError as e:
        raise WorldConfigError(f"{source}: [world]: {e}") from None
    if ws.random is None:
        return base
    spec = load_table(RandomWorldSpec, ws.random, where=source, section="world.random", error=WorldConfigError,
                      given={"size": ws.size})
    if rng is None:
        if spec.seed is None:
            raise WorldConfigError(f"{source}: [world.random] needs 'seed' when no Generator is passed")
        rng = np.random.default_rng(spec.seed)
    rnd = random_world(spec, rng)
    return World(size=ws.size,
                 circles=np.vstack([base.circles, rnd.circles]),
                 polygons=base.polygons + rnd.polygons,
                 mines=np.vstack([base.mines, rnd.mines]))


# --------------------------------------------------------------------------- random worlds


def _keepout_distance(spec: RandomWorldSpec, x: np.ndarray, y: np.ndarray, lane: bool = True) -> np.ndarray:
    """Distance from points to the start circle and (if ``lane``) lane keep-outs (inf if none)."""
    d = np.full(np.shape(x), np.inf)
    if spec.start_center is not None:
        sx, sy = spec.start_center
        d = np.minimum(d, np.hypot(x - sx, y - sy) - spec.start_radius)
    if lane and spec.lane is not None and spec.lane_half_width > 0:
        (x0, y0), (x1, y1) = spec.lane
        seg = np.array([[x0, y0, x1, y1]], dtype=float)
        d = np.minimum(d, _segment_distance(np.ravel(x), np.ravel(y), seg)[:, 0].reshape(np.shape(x))
                       - spec.lane_half_width)
    return d


def _random_polygon(rng: np.random.Generator, cx: float, cy: float, r: float, concave: bool) -> np.ndarray:
    k = int(rng.integers(5, 9))
    # vertices in angular order with bounded jitter: the polygon is always simple
    ang = (np.linspace(0, 2 * np.pi, k, endpoint=False) + rng.uniform(-0.3, 0.3, k) * (np.pi / k)
           + rng.uniform(0, 2 * np.pi))
    rad = r * rng.uniform(0.75, 1.0, k)
    if concave:
        rad[::2] *= rng.uniform(0.35, 0.55)   # star shape: alternate inner vertices
    return np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=1)


def random_world(spec: RandomWorldSpec, rng: np.random.Generator) -> World:
    """A seeded random world.

    Rock count ~ Poisson(density * size^2 / 1e6); each rock's circumradius is
    uniform in ``rock_radius``; rocks are kept ``start_clearance`` from the start
    circle, clear of the lane and ``border_clearance`` from the borders (rocks
    may overlap each other).  Exactly ``mine_count`` mines are placed (rejection
    sampling; raises WorldConfigError if the area is too crowded to place them)
    at least ``mine_rock_clearance`` from rocks and clear of the keep-outs (of the
    start circle only, when ``mines_in_lane``).
    """
    s = spec.size
    n_rocks = int(rng.poisson(spec.rock_density_per_km2 * s * s / 1e6))
    lo, hi = spec.rock_radius
    circles, polys = [], []
    attempts = 0
    while len(circles) + len(polys) < n_rocks:
        attempts += 1
        if attempts > 50 * n_rocks + 1000:
            raise WorldConfigError(f"random world: could not place {n_rocks} rocks (area too constrained)")
        r = float(rng.uniform(lo, hi))
        m = spec.border_clearance + r
        if m * 2 >= s:
            raise WorldConfigError("random world: rocks do not fit between the border clearances")
        cx, cy = (float(v) for v in rng.uniform(m, s - m, 2))
        if _keepout_distance(spec, np.array(cx), np.array(cy)) < r + spec.start_clearance:
            continue
        if rng.uniform() < spec.polygon_fraction:
            polys.append(_random_polygon(rng, cx, cy, r, concave=bool(rng.uniform() < spec.concave_fraction)))
        else:
            circles.append((cx, cy, r))
    rocks = World(size=s, circles=np.array(circles).reshape(-1, 3), polygons=tuple(polys))
    mines = np.zeros((0, 2))
    need = spec.mine_count
    for _ in range(200):
        if len(mines) >= need:
            break
        m = spec.border_clearance
        cand = rng.uniform(m, s - m, (max(4 * (need - len(mines)), 16), 2))
        ok = signed_distance(rocks, cand[:, 0], cand[:, 1]) >= spec.mine_rock_clearance
        ok &= _keepout_distance(spec, cand[:, 0], cand[:, 1], lane=not spec.mines_in_lane) >= spec.start_clearance
        mines = np.vstack([mines, cand[ok]])
    if len(mines) < need:
        raise WorldConfigError(f"random world: could not place {need} mines (area too constrained)")
    return World(size=s, circles=rocks.circles, polygons=rocks.polygons, mines=mines[:need])
