"""Collision avoidance by repulsion (paper section IV, "repulsion theory" [7]).

An artificial potential field evaluated for N rovers at once.  Sources, all
from what the ground station knows (its map and the live sensor reports, never
the simulator's ground truth):

* rock cells of the map T          -- strong, margin ``rock_margin_m``;
* mine cells                        -- stronger, larger margin ``mine_margin_m``;
* the area border                   -- strong, margin ``border_margin_m``;
* already-swept cells               -- weak: a bounded push towards the nearest
  unswept cell (the rover is *inside* the swept area, so it is expressed as an
  attraction out of it rather than a 1/d wall);
* live distance-sensor returns      -- the nearest return of each rover's fan;
* other rovers                      -- pairwise, within ``rover_influence_m``.

Magnitude law for a source at distance ``d`` with margin ``m`` and influence
``d0`` (all metres): with ``d_eff = d - m`` and ``D = d0 - m``::

    |F| = gain * (D / d_eff - 1)      for 0 < d_eff < D,   0 beyond d0

(Khatib's 1/d - 1/d0 law scaled so that ``gain`` (m/s) is the push half-way
through the zone); it grows without bound towards the margin and each source
is capped at ``max_repulsion_m_s``.  The result is a repulsive *velocity* in
the world frame (N, 2), m/s, which :func:`blend` mixes into the fuzzy
controllers' (speed, turn-rate) setpoints.

Map sources are read through :class:`MapField`, precomputed once per map
change from the layers with ``scipy.ndimage.distance_transform_edt`` (nearest
source cell of every cell), so evaluating N rovers is O(N) table look-ups, not
a loop over cells.  Nothing here imports ``sim``; no clock, no randomness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

__all__ = ["AvoidanceParams", "MapField", "build_field", "repulsion_components", "repulsion", "blend",
           "repulsion_loop_reference", "FieldStack", "repulsion_components_stacked"]


@dataclass(frozen=True)
class AvoidanceParams:
    """Gains in m/s (push half-way through the zone), distances in metres, rates in rad/s.

    *_margin_m: distance at which the push becomes unbounded (rover radius +
    safety); *_influence_m: distance beyond which the source is ignored.
    """

    rock_gain_m_s: float = 1.5
    rock_margin_m: float = 1.0
    rock_influence_m: float = 8.0
    mine_gain_m_s: float = 2.0
    mine_margin_m: float = 2.5
    mine_influence_m: float = 10.0
    border_gain_m_s: float = 1.5
    border_margin_m: float = 1.0
    border_influence_m: float = 8.0
    sensor_gain_m_s: float = 1.5
    sensor_margin_m: float = 1.0
    sensor_influence_m: float = 8.0
    sensor_max_range_margin_m: float = 0.5   # returns >= max_range - this are "nothing"
    rover_gain_m_s: float = 1.0
    rover_margin_m: float = 1.5              # ~ two rover radii
    rover_influence_m: float = 6.0
    swept_gain_m_s: float = 0.2              # weak, bounded
    swept_influence_m: float = 5.0           # full swept push when the unswept cell is this far
    max_repulsion_m_s: float = 20.0          # cap per source and on the total
    # blending
    heading_gain_1_s: float = 1.5            # rad/s of turn per rad of heading error
    tangential_ratio: float = 0.6            # sideways share when repulsion opposes motion
    takeover_m_s: float = 1.0                # |repulsion| at which avoidance fully replaces omega_cmd

    def __post_init__(self) -> None:
        for k in ("rock", "mine", "border", "sensor", "rover"):
            m, d0 = getattr(self, f"{k}_margin_m"), getattr(self, f"{k}_influence_m")
            if not (0 <= m < d0):
                raise ValueError(f"AvoidanceParams: need 0 <= {k}_margin_m < {k}_influence_m, got {m}, {d0}")
            if getattr(self, f"{k}_gain_m_s") < 0:
                raise ValueError(f"AvoidanceParams: {k}_gain_m_s must be >= 0")
        if self.swept_gain_m_s < 0 or self.swept_influence_m <= 0:
            raise ValueError("AvoidanceParams: swept_gain_m_s >= 0 and swept_influence_m > 0 required")
        if self.max_repulsion_m_s <= 0 or self.takeover_m_s <= 0 or self.heading_gain_1_s < 0:
            raise ValueError("AvoidanceParams: max_repulsion_m_s, takeover_m_s > 0 and heading_gain_1_s >= 0")
        if self.tangential_ratio < 0:
            raise ValueError("AvoidanceParams: tangential_ratio must be >= 0")


def _magnitude(d, margin: float, influence: float, gain: float, cap: float) -> np.ndarray:
    D = influence - margin
    d_eff = np.asarray(d, dtype=float) - margin
    with np.errstate(divide="ignore", invalid="ignore"):
        f = gain * (D / np.maximum(d_eff, 1e-9) - 1.0)
    f = np.where(d_eff < D, f, 0.0)
    return np.clip(f, 0.0, cap)


@dataclass(frozen=True, eq=False)
class MapField:
    """Nearest-source tables of a map, built by :func:`build_field`.

    rock_idx, mine_idx: (2, n_rows, n_cols) int32 (row, col) of the nearest rock /
    mine cell of every cell, or None if the layer is empty; swept_free_idx: the
    nearest *unswept* cell of every swept cell (None if nothing or everything is
    swept); swept: the layer itself (bool).
    """

    cell_size_m: float
    origin_x_m: float
    origin_y_m: float
    area_size_m: float
    shape: tuple[int, int]
    rock_idx: np.ndarray | None
    mine_idx: np.ndarray | None
    swept_free_idx: np.ndarray | None
    swept: np.ndarray


def _nearest_idx(source: np.ndarray) -> np.ndarray | None:
    if not source.any():
        return None
    idx = distance_transform_edt(~source, return_distances=False, return_indices=True)
    return idx.astype(np.int32)


def build_field(rock, mine, swept, cell_size_m: float, origin_xy=(0.0, 0.0),
                area_size_m: float | None = None) -> MapField:
    """Precompute the tables for a map. Layers: (n_rows, n_cols) 0/1 arrays (T[row, col], row 0 south).

    ``area_size_m`` is the side of the square area whose borders repel (default:
    ``n_cols * cell_size_m``). Cost is O(cells); rebuild only when the map changes.
    """
    rock = np.asarray(rock).astype(bool)
    mine = np.asarray(mine).astype(bool)
    swept = np.asarray(swept).astype(bool)
    if rock.ndim != 2 or rock.shape != mine.shape or rock.shape != swept.shape:
        raise ValueError(f"build_field: layers must be 2-D and equal, got {rock.shape}, {mine.shape}, {swept.shape}")
    if not (np.isfinite(cell_size_m) and cell_size_m > 0):
        raise ValueError(f"build_field: cell_size_m must be > 0, got {cell_size_m}")
    sw_idx = None
    if swept.any() and not swept.all():
        sw_idx = distance_transform_edt(swept, return_distances=False, return_indices=True).astype(np.int32)
    area = float(area_size_m) if area_size_m is not None else rock.shape[1] * float(cell_size_m)
    return MapField(float(cell_size_m), float(origin_xy[0]), float(origin_xy[1]), area, rock.shape,
                    _nearest_idx(rock), _nearest_idx(mine), sw_idx, swept)


def _cells(field: MapField, x: np.ndarray, y: np.ndarray):
    c = field.cell_size_m
    col = np.clip(np.floor((x - field.origin_x_m) / c), 0, field.shape[1] - 1).astype(np.intp)
    row = np.clip(np.floor((y - field.origin_y_m) / c), 0, field.shape[0] - 1).astype(np.intp)
    return row, col


def _from_cells(field: MapField, idx: np.ndarray, row, col, x, y, margin, influence, gain, cap):
    """Push away from the nearest source cell (treated as a square of side cell_size)."""
    c = field.cell_size_m
    nr, nc = idx[0, row, col], idx[1, row, col]
    cx = field.origin_x_m + (nc + 0.5) * c
    cy = field.origin_y_m + (nr + 0.5) * c
    return _push_from_cell(cx, cy, x, y, c, margin, influence, gain, cap)


def repulsion_components(field: MapField | None, x, y, theta, params: AvoidanceParams, *,
                         beam_ranges_m=None, beam_angles_rad=None, beam_max_range_m=None,
                         rover_mask=None) -> dict[str, np.ndarray]:
    """Each source's repulsive velocity, world frame, (N, 2) m/s.

    x, y, theta: (N,) rover poses. field: map tables (None: no map sources;
    the border then needs ``field`` too, so it is skipped). beam_ranges_m:
    optional (N, B) live fan readings with beam_angles_rad (B,) or (N, B) body
    frame CCW and beam_max_range_m scalar or (N,); NaN/negative/max-range
    readings are ignored. rover_mask: optional (N,) bool of rovers taking part in
    rover-rover repulsion (e.g. those with a fresh pose). Keys: rock, mine,
    border, swept, sensor, rover.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    theta = np.asarray(theta, dtype=float).ravel()
    if not (x.shape == y.shape == theta.shape):
        raise ValueError(f"repulsion: x {x.shape}, y {y.shape}, theta {theta.shape} must match")
    N = x.size
    p = params
    cap = p.max_repulsion_m_s
    zero = np.zeros((N, 2))
    out = {k: zero for k in ("rock", "mine", "border", "swept", "sensor", "rover")}
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(theta)
    xs, ys = np.where(finite, x, 0.0), np.where(finite, y, 0.0)
    if field is not None and N:
        row, col = _cells(field, xs, ys)
        if field.rock_idx is not None:
            out["rock"] = _from_cells(field, field.rock_idx, row, col, xs, ys, p.rock_margin_m,
                                      p.rock_influence_m, p.rock_gain_m_s, cap)
        if field.mine_idx is not None:
            out["mine"] = _from_cells(field, field.mine_idx, row, col, xs, ys, p.mine_margin_m,
                                      p.mine_influence_m, p.mine_gain_m_s, cap)
        if field.swept_free_idx is not None:
            c = field.cell_size_m
            nr, nc = field.swept_free_idx[0, row, col], field.swept_free_idx[1, row, col]
            tx = field.origin_x_m + (nc + 0.5) * c - xs
            ty = field.origin_y_m + (nr + 0.5) * c - ys
            dist = np.hypot(tx, ty)
            on = field.swept[row, col] & (dist > 0)
            f = np.where(on, p.swept_gain_m_s * np.minimum(1.0, dist / p.swept_influence_m), 0.0)
            dn = np.where(dist > 0, dist, 1.0)
            out["swept"] = np.stack([f * tx / dn, f * ty / dn], axis=1)
        # border: four walls, inward normals
        s = field.area_size_m
        dl, dr = xs - field.origin_x_m, field.origin_x_m + s - xs
        db, dt = ys - field.origin_y_m, field.origin_y_m + s - ys
        args = (p.border_margin_m, p.border_influence_m, p.border_gain_m_s, cap)
        out["border"] = np.stack([_magnitude(dl, *args) - _magnitude(dr, *args),
                                  _magnitude(db, *args) - _magnitude(dt, *args)], axis=1)
    if beam_ranges_m is not None and N:
        out["sensor"] = _sensor_push(x, theta, finite, beam_ranges_m, beam_angles_rad, beam_max_range_m, p)
    if N > 1:
        rv = _rover_push(xs, ys, finite, rover_mask, p)
        if rv is not None:
            out["rover"] = rv
    return out


def _sensor_push(x, theta, finite, beam_ranges_m, beam_angles_rad, beam_max_range_m, p: AvoidanceParams):
    """Push away from each rover's nearest valid fan return, (N, 2)."""
    N = x.size
    cap = p.max_repulsion_m_s
    r = np.asarray(beam_ranges_m, dtype=float)
    if r.ndim != 2 or r.shape[0] != N:
        raise ValueError(f"repulsion: beam_ranges_m must be (N={N}, B), got {r.shape}")
    a = np.broadcast_to(np.asarray(beam_angles_rad, dtype=float), r.shape)
    rmax = np.broadcast_to(np.asarray(beam_max_range_m, dtype=float).reshape(-1, 1)
                           if np.ndim(beam_max_range_m) else np.asarray(beam_max_range_m, dtype=float),
                           r.shape)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r >= 0) & (r < rmax - p.sensor_max_range_margin_m) & np.isfinite(a)
    rr = np.where(valid, r, np.inf)
    k = np.argmin(rr, axis=1)
    rmin = rr[np.arange(N), k]
    has = np.isfinite(rmin) & finite
    ang = theta + a[np.arange(N), k]
    f = np.where(has, _magnitude(np.where(has, rmin, 1e9), p.sensor_margin_m, p.sensor_influence_m,
                                 p.sensor_gain_m_s, cap), 0.0)
    return np.stack([-f * np.cos(ang), -f * np.sin(ang)], axis=1)


def _rover_push(xs, ys, finite, rover_mask, p: AvoidanceParams, group=None):
    """Pairwise rover-rover push (N, 2), or None when no pair is within reach; ``group`` (N,) keeps
    only pairs of the same group (formations of different worlds never see each other)."""
    N = xs.size
    mask = finite if rover_mask is None else finite & np.asarray(rover_mask, dtype=bool)
    ids = np.flatnonzero(mask)
    if ids.size <= 1:
        return None
    pts = np.stack([xs[ids], ys[ids]], axis=1)
    pairs = cKDTree(pts).query_pairs(p.rover_influence_m, output_type="ndarray")
    if len(pairs):
        i, j = ids[pairs[:, 0]], ids[pairs[:, 1]]
        if group is not None:
            same = group[i] == group[j]
            i, j = i[same], j[same]
    if not len(pairs) or not len(i):
        return None
    dx, dy = xs[i] - xs[j], ys[i] - ys[j]
    d = np.hypot(dx, dy)
    dn = np.where(d > 0, d, 1.0)
    # coincident rovers: push apart along a fixed, index-dependent axis
    ux = np.where(d > 0, dx / dn, 1.0)
    uy = np.where(d > 0, dy / dn, 0.0)
    f = _magnitude(d, p.rover_margin_m, p.rover_influence_m, p.rover_gain_m_s, p.max_repulsion_m_s)
    fx, fy = f * ux, f * uy
    rv = np.zeros((N, 2))
    rv[:, 0] = np.bincount(i, fx, N) - np.bincount(j, fx, N)
    rv[:, 1] = np.bincount(i, fy, N) - np.bincount(j, fy, N)
    return rv


class FieldStack:
    """The :class:`MapField` of each of B worlds (equal cell size, table shape and area side) held
    with a world axis, so that rovers of every world are evaluated in one set of array operations
    (:func:`repulsion_components_stacked`). ``set(b, field)`` copies world b's tables in."""

    def __init__(self, B: int) -> None:
        self.B = B
        self.fields: list = [None] * B
        self.cell_size_m = self.area_size_m = self.shape = None
        self.origin_x_m, self.origin_y_m = np.zeros(B), np.zeros(B)
        self.has = {k: np.zeros(B, dtype=bool) for k in ("rock", "mine", "swept_free")}
        self.idx: dict = {}
        self.swept = None

    def set(self, b: int, field: MapField) -> None:
        if self.shape is None:
            self.cell_size_m, self.area_size_m, self.shape = field.cell_size_m, field.area_size_m, field.shape
            self.idx = {k: np.zeros((self.B, 2) + field.shape, np.int32) for k in self.has}
            self.swept = np.zeros((self.B,) + field.shape, dtype=bool)
        if (field.cell_size_m, field.area_size_m, field.shape) != (self.cell_size_m, self.area_size_m, self.shape):
            raise ValueError("FieldStack: every field needs the same cell size, area side and shape")
        self.fields[b] = field
        self.origin_x_m[b], self.origin_y_m[b] = field.origin_x_m, field.origin_y_m
        for k, tab in (("rock", field.rock_idx), ("mine", field.mine_idx), ("swept_free", field.swept_free_idx)):
            self.has[k][b] = tab is not None
            if tab is not None:
                self.idx[k][b] = tab
        self.swept[b] = field.swept

    def cells(self, w, x, y):
        """(row, col) of points (N,) of worlds w (N,) in their world's tables, clipped to them."""
        c = self.cell_size_m
        col = np.clip(np.floor((x - self.origin_x_m[w]) / c), 0, self.shape[1] - 1).astype(np.intp)
        row = np.clip(np.floor((y - self.origin_y_m[w]) / c), 0, self.shape[0] - 1).astype(np.intp)
        return row, col

    def nearest(self, kind: str, w, row, col):
        """Centre (x, y) of the nearest ``kind`` cell ("rock", "mine", "swept_free") of each point's
        world, NaN where that world holds none."""
        c, idx, has = self.cell_size_m, self.idx[kind], self.has[kind][w]
        cx = self.origin_x_m[w] + (idx[w, 1, row, col] + 0.5) * c
        cy = self.origin_y_m[w] + (idx[w, 0, row, col] + 0.5) * c
        return np.where(has, cx, np.nan), np.where(has, cy, np.nan)


def _push_from_cell(cx, cy, x, y, c, margin, influence, gain, cap):
    """Push away from a source cell of side ``c`` centred at (cx, cy), for the single-world
    (:func:`_from_cells`) and the stacked paths alike."""
    dx, dy = x - cx, y - cy
    qx = np.sign(dx) * np.maximum(np.abs(dx) - 0.5 * c, 0.0)
    qy = np.sign(dy) * np.maximum(np.abs(dy) - 0.5 * c, 0.0)
    d = np.hypot(qx, qy)
    # inside the source cell: push from its centre (or nowhere if exactly at it)
    inside = d <= 0
    ux = np.where(inside, dx, qx)
    uy = np.where(inside, dy, qy)
    un = np.hypot(ux, uy)
    un = np.where(un > 0, un, 1.0)
    f = _magnitude(d, margin, influence, gain, cap)
    return np.stack([f * ux / un, f * uy / un], axis=1)


def border_push(ox, oy, area_size_m: float, xs, ys, p: AvoidanceParams) -> np.ndarray:
    """The four walls of the square [ox, ox + area] x [oy, oy + area] (per point), inward push (N, 2)."""
    s = area_size_m
    dl, dr = xs - ox, ox + s - xs
    db, dt = ys - oy, oy + s - ys
    args = (p.border_margin_m, p.border_influence_m, p.border_gain_m_s, p.max_repulsion_m_s)
    return np.stack([_magnitude(dl, *args) - _magnitude(dr, *args), _magnitude(db, *args) - _magnitude(dt, *args)],
                    axis=1)


def repulsion_components_stacked(stack: FieldStack, w, x, y, theta, params: AvoidanceParams, *,
                                 beam_ranges_m=None, beam_angles_rad=None, beam_max_range_m=None,
                                 border_origin=None) -> dict[str, np.ndarray]:
    """:func:`repulsion_components` for rovers of several worlds at once: rover k belongs to world w[k]
    and sees that world's field of ``stack`` (every world's field must be set); rovers of different
    worlds never push each other. Equal, element by element, to calling :func:`repulsion_components`
    once per world with that world's field and rovers. ``border_origin``: optional ((B,), (B,)) origins
    of the border square instead of the fields' own (a windowed field inside a larger area)."""
    w = np.asarray(w, dtype=np.intp).ravel()
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    theta = np.asarray(theta, dtype=float).ravel()
    if not (w.shape == x.shape == y.shape == theta.shape):
        raise ValueError(f"repulsion: w {w.shape}, x {x.shape}, y {y.shape}, theta {theta.shape} must match")
    N, p, cap, c = x.size, params, params.max_repulsion_m_s, stack.cell_size_m
    zero = np.zeros((N, 2))
    out = {k: zero for k in ("rock", "mine", "border", "swept", "sensor", "rover")}
    if not N:
        return out
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(theta)
    xs, ys = np.where(finite, x, 0.0), np.where(finite, y, 0.0)
    row, col = stack.cells(w, xs, ys)
    for k in ("rock", "mine"):
        if stack.has[k][w].any():
            cx, cy = stack.nearest(k, w, row, col)
            push = _push_from_cell(cx, cy, xs, ys, c, getattr(p, f"{k}_margin_m"), getattr(p, f"{k}_influence_m"),
                                   getattr(p, f"{k}_gain_m_s"), cap)
            out[k] = np.where(stack.has[k][w][:, None], push, 0.0)
    if stack.has["swept_free"][w].any():
        cx, cy = stack.nearest("swept_free", w, row, col)
        tx, ty = cx - xs, cy - ys
        dist = np.hypot(tx, ty)
        on = stack.has["swept_free"][w] & stack.swept[w, row, col] & (dist > 0)
        f = np.where(on, p.swept_gain_m_s * np.minimum(1.0, dist / p.swept_influence_m), 0.0)
        dn = np.where(dist > 0, dist, 1.0)
        out["swept"] = np.where(stack.has["swept_free"][w][:, None], np.stack([f * tx / dn, f * ty / dn], axis=1), 0.0)
    bx, by = (stack.origin_x_m, stack.origin_y_m) if border_origin is None else border_origin
    out["border"] = border_push(np.asarray(bx)[w], np.asarray(by)[w], stack.area_size_m, xs, ys, p)
    if beam_ranges_m is not None:
        out["sensor"] = _sensor_push(x, theta, finite, beam_ranges_m, beam_angles_rad, beam_max_range_m, p)
    rv = _rover_push(xs, ys, finite, None, p, group=w) if N > 1 else None
    if rv is not None:
        out["rover"] = rv
    return out


def _cap(v: np.ndarray, cap: float) -> np.ndarray:
    n = np.hypot(v[:, 0], v[:, 1])
    s = np.where(n > cap, cap / np.where(n > 0, n, 1.0), 1.0)
    return v * s[:, None]


def repulsion(field: MapField | None, x, y, theta, params: AvoidanceParams, **kw) -> np.ndarray:
    """Total repulsive velocity (N, 2) m/s, world frame, capped at ``max_repulsion_m_s``.

    Same arguments as :func:`repulsion_components`. Rovers with a non-finite
    pose get zero.
    """
    comps = repulsion_components(field, x, y, theta, params, **kw)
    total = sum(comps.values())
    finite = np.isfinite(np.asarray(x, float)) & np.isfinite(np.asarray(y, float)) \
        & np.isfinite(np.asarray(theta, float))
    total = np.where(finite.ravel()[:, None], total, 0.0)
    return _cap(total, params.max_repulsion_m_s)


def blend(v_cmd, omega_cmd, theta, repulsion_xy, params: AvoidanceParams, goal_heading=None):
    """Mix a repulsive velocity into (speed, turn-rate) setpoints. Returns (v (N,), omega (N,)).

    * speed: ``v = clip(v_cmd + rep . heading, 0, v_cmd)`` -- repulsion against
      the motion slows the rover down to a stop; it never speeds it up;
    * heading: the desired direction is ``v_cmd * heading + rep + tangential``,
      where the tangential part (``tangential_ratio * |rep|``, only while rep
      opposes the motion) slides the rover around the source instead of
      stopping dead in front of it (left when exactly head-on);
    * turn rate: ``omega = (1 - w) * omega_cmd + w * heading_gain * err`` with
      ``w = min(1, |rep| / takeover_m_s)``: avoidance takes over as it grows
      and gives control back to the fuzzy controller as it fades.
    * goal_heading: optional (N,) direction (rad, NaN = unused) that replaces the rover's heading as the
      direction of ``v_cmd`` in the desired vector -- used to leave a potential-field trap along a
      planned detour, where the current heading is balanced by the push and avoidance has full control.
    Vehicle limits are applied afterwards by the caller.
    """
    v_cmd = np.asarray(v_cmd, dtype=float)
    omega_cmd = np.asarray(omega_cmd, dtype=float)
    theta = np.asarray(theta, dtype=float)
    rep = np.asarray(repulsion_xy, dtype=float).reshape(-1, 2)
    if not (v_cmd.shape == omega_cmd.shape == theta.shape == (rep.shape[0],)):
        raise ValueError(f"blend: v_cmd {v_cmd.shape}, omega_cmd {omega_cmd.shape}, theta {theta.shape}, "
                         f"repulsion {rep.shape} must agree on N")
    p = params
    hx, hy = np.cos(theta), np.sin(theta)
    m = np.hypot(rep[:, 0], rep[:, 1])
    along = rep[:, 0] * hx + rep[:, 1] * hy
    v = np.clip(v_cmd + along, 0.0, np.maximum(v_cmd, 0.0))
    mn = np.where(m > 0, m, 1.0)
    ux, uy = rep[:, 0] / mn, rep[:, 1] / mn
    lx, ly = -uy, ux                                   # left perpendicular of the push
    lh = lx * hx + ly * hy
    left_of_heading = hx * ly - hy * lx > 0
    side = np.where(lh > 1e-12, 1.0, np.where(lh < -1e-12, -1.0, np.where(left_of_heading, 1.0, -1.0)))
    opposing = np.clip(-along / mn, 0.0, 1.0)
    t = p.tangential_ratio * m * opposing * side
    gx, gy = hx, hy
    if goal_heading is not None:
        g = np.asarray(goal_heading, dtype=float).reshape(-1)
        use = np.isfinite(g)
        gx = np.where(use, np.cos(np.where(use, g, 0.0)), hx)
        gy = np.where(use, np.sin(np.where(use, g, 0.0)), hy)
    vx = v_cmd * gx + rep[:, 0] + t * lx
    vy = v_cmd * gy + rep[:, 1] + t * ly
    err = np.arctan2(vx * -hy + vy * hx, vx * hx + vy * hy)   # angle of (vx, vy) relative to heading
    err = np.where(np.hypot(vx, vy) > 1e-9, err, 0.0)
    w = np.minimum(1.0, m / p.takeover_m_s)
    omega = (1.0 - w) * omega_cmd + w * p.heading_gain_1_s * err
    return v, omega


def repulsion_loop_reference(rock, mine, cell_size_m: float, x, y, params: AvoidanceParams) -> np.ndarray:
    """Baseline for the benchmark and tests: per rover, scan every rock / mine cell in Python-level
    loops over rovers (numpy over cells); map rock + mine terms only, (N, 2)."""
    out = np.zeros((len(x), 2))
    c = cell_size_m
    for layer, margin, infl, gain in ((rock, params.rock_margin_m, params.rock_influence_m, params.rock_gain_m_s),
                                      (mine, params.mine_margin_m, params.mine_influence_m, params.mine_gain_m_s)):
        rr, cc = np.nonzero(layer)
        if rr.size == 0:
            continue
        cx, cy = (cc + 0.5) * c, (rr + 0.5) * c
        for k in range(len(x)):
            dx, dy = x[k] - cx, y[k] - cy
            qx = np.sign(dx) * np.maximum(np.abs(dx) - 0.5 * c, 0.0)
            qy = np.sign(dy) * np.maximum(np.abs(dy) - 0.5 * c, 0.0)
            d = np.hypot(qx, qy)
            j = int(np.argmin(d))
            if d[j] <= 0:
                ux, uy = dx[j], dy[j]
            else:
                ux, uy = qx[j], qy[j]
            un = np.hypot(ux, uy) or 1.0
            f = float(_magnitude(d[j], margin, infl, gain, params.max_repulsion_m_s))
            out[k] += (f * ux / un, f * uy / un)
    return out
