"""The paper's binary matrix T, kept as layers, updated from sensor reports.

Layers (each ``(n, n)`` uint8 0/1, indexed ``[row, col]``, see :mod:`gcs.mapping.grid`):

* ``rock``  -- cells where the distance sensor saw an obstacle;
* ``mine``  -- cells holding a detected land mine;
* ``swept`` -- cells whose centre lay inside some rover's mine-detector disc;
* ``T = rock | mine`` (the paper's matrix: 1 = obstacle or mine seen).

Cells are only ever set, never cleared (the paper "memorises" a square once an
obstacle is seen).  ``rock_hits`` (uint16) counts distance-sensor returns per
cell and ``free_passes`` (uint16) counts beams that passed through it; a cell
becomes rock when its hits reach ``MapParams.hit_threshold`` net of weighted
passes (see :class:`MapParams`).

Update methods take arrays (one row per sensor report), mutate the map and
return the cells that changed (:class:`CellChanges`) so that the caller can
publish an incremental update.  Bad sensor data is never written: each rejected
beam / report is counted in ``rejected[reason]``; legitimate non-obstacle
beams are counted in ``ignored[reason]``.  Reasons are the ``R_*`` constants.
No I/O and no clock here; persistence is in :mod:`gcs.mapping.store`.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from gcs.mapping.grid import GridSpec
from protocols.mapwire import BIT_MINE, BIT_ROCK, BIT_SWEPT

__all__ = [
    "MapParams", "CellChanges", "OccupancyMap",
    "R_NAN_POSE", "R_NAN_RANGE", "R_NEGATIVE_RANGE", "R_BEYOND_MAX_RANGE", "R_BAD_MAX_RANGE",
    "R_OUT_OF_AREA", "R_BAD_DETECTED_FLAG", "R_NAN_DETECTION", "R_BEYOND_DETECTOR_RADIUS",
    "R_BAD_DETECTOR_RADIUS", "I_NO_RETURN", "I_BORDER_RETURN",
]

# Rejections (bad data, counted, never written)
R_NAN_POSE = "nan_pose"                       # rover x, y or theta not finite
R_NAN_RANGE = "nan_range"                     # beam range NaN or infinite
R_NEGATIVE_RANGE = "negative_range"
R_BEYOND_MAX_RANGE = "beyond_max_range"       # range > sensor max range (+ tolerance)
R_BAD_MAX_RANGE = "bad_max_range"             # reported max range not finite or <= 0
R_OUT_OF_AREA = "out_of_area"                 # hit point / mine position outside the area
R_BAD_DETECTED_FLAG = "bad_detected_flag"     # detector flag not 0/1
R_NAN_DETECTION = "nan_detection"             # detected == 1 with non-finite forward/right
R_BEYOND_DETECTOR_RADIUS = "beyond_detector_radius"
R_BAD_DETECTOR_RADIUS = "bad_detector_radius"
# Ignored (valid data that is not an obstacle)
I_NO_RETURN = "no_return"                     # range >= max_range - margin ("nothing")
I_BORDER_RETURN = "border_return"             # hit within border_margin_m of the known border


@dataclass(frozen=True)
class MapParams:
    """Noise-robustness and validation knobs (metres unless noted).

    hit_threshold: returns in one cell needed to mark it rock (count);
    max_range_margin_m: a return with range >= max_range - margin counts as
    "nothing" (readings near max range are mostly clipped noise);
    border_margin_m: returns this close to the area border are the border
    itself, which is known, not a rock;
    range_tolerance_m: allowed excess over max range before "beyond_max_range";
    detector_tolerance_m: allowed excess over the detector radius;
    free_weight: weight of "a beam passed through this cell" evidence: a cell
    becomes rock only when ``hits >= hit_threshold`` and
    ``hits - free_weight * passes >= hit_threshold`` (0 disables the pass
    count, which also skips its cost). Passes are sampled every half cell along
    each valid beam up to one cell before its end (or up to max_range - margin
    for beams that saw nothing).
    """

    hit_threshold: int = 2
    free_weight: float = 0.25
    max_range_margin_m: float = 0.5
    border_margin_m: float = 0.3
    range_tolerance_m: float = 1e-6
    detector_tolerance_m: float = 0.05

    def __post_init__(self) -> None:
        if self.hit_threshold < 1:
            raise ValueError(f"hit_threshold must be >= 1, got {self.hit_threshold}")
        for k in ("max_range_margin_m", "border_margin_m", "range_tolerance_m", "detector_tolerance_m",
                  "free_weight"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"MapParams.{k} must be finite and >= 0, got {v}")


@dataclass(frozen=True, eq=False)
class CellChanges:
    """Cells changed by one update: rows, cols (K,) intp; values (K,) uint8 BIT_* flags
    (the cell's full new value: rock | mine << 1 | swept << 2). Unique, row-major sorted.

    A non-empty CellChanges means the map's ``seq`` went up by exactly one:
    ``encode_delta(m.seq, m.grid.shape, ch.rows, ch.cols, ch.values)`` right after
    the update call is the matching MAPWIRE delta."""

    rows: np.ndarray
    cols: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return int(self.rows.size)

    @staticmethod
    def empty() -> "CellChanges":
        z = np.zeros(0, dtype=np.intp)
        return CellChanges(z, z.copy(), np.zeros(0, dtype=np.uint8))

    @staticmethod
    def merge(parts) -> "CellChanges":
        """Union of several changes against the same map, values taken from the last.

        For display/diffing only: every non-empty update bumps ``OccupancyMap.seq``
        by one, so on the wire publish one MAPWIRE delta per non-empty CellChanges
        (with the map's seq right after that update), not a merged one.
        """
        parts = [p for p in parts if len(p)]
        if not parts:
            return CellChanges.empty()
        r = np.concatenate([p.rows for p in parts])
        c = np.concatenate([p.cols for p in parts])
        v = np.concatenate([p.values for p in parts])
        key = r.astype(np.int64) * (int(max(c.max(), 0)) + 1) + c
        # keep the last occurrence of each cell; unique() sorts keys, i.e. row-major
        _, idx = np.unique(key[::-1], return_index=True)
        idx = key.size - 1 - idx
        return CellChanges(r[idx], c[idx], v[idx])


def _f(a, shape=None, name="array") -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if shape is not None:
        try:
            a = np.broadcast_to(a, shape)
        except ValueError:
            raise ValueError(f"{name} shape {a.shape} does not broadcast to {shape}") from None
    return a


class OccupancyMap:
    """Rock / mine / swept layers plus hit counts, a sequence number and drop counters."""

    def __init__(self, grid: GridSpec, params: MapParams | None = None) -> None:
        self.grid = grid
        self.params = params or MapParams()
        n = grid.n
        self.rock = np.zeros((n, n), dtype=np.uint8)
        self.mine = np.zeros((n, n), dtype=np.uint8)
        self.swept = np.zeros((n, n), dtype=np.uint8)
        self.rock_hits = np.zeros((n, n), dtype=np.uint16)
        self.free_passes = np.zeros((n, n), dtype=np.uint16)
        self.seq = 0
        self.rejected: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()

    # ------------------------------------------------------------------ views
    @property
    def T(self) -> np.ndarray:
        """The paper's binary matrix: 1 = obstacle or mine seen."""
        return self.rock | self.mine

    def values_at(self, rows, cols) -> np.ndarray:
        """BIT_* flags of cells."""
        return (self.rock[rows, cols] * BIT_ROCK | self.mine[rows, cols] * BIT_MINE
                | self.swept[rows, cols] * BIT_SWEPT).astype(np.uint8)

    def _changes(self, flat: np.ndarray) -> CellChanges:
        flat = np.unique(flat)
        if flat.size:
            self.seq += 1
        rows, cols = np.divmod(flat, self.grid.n)
        return CellChanges(rows.astype(np.intp), cols.astype(np.intp), self.values_at(rows, cols))

    def _count(self, counter: Counter, reason: str, mask) -> None:
        k = int(np.count_nonzero(mask))
        if k:
            counter[reason] += k

    # ------------------------------------------------------------------ fan
    def update_fan(self, x, y, theta, ranges_m, angles_rad, max_range_m) -> CellChanges:
        """Fold K distance-fan reports into the rock layer.

        x, y, theta: (K,) rover poses (m, m, rad; theta CCW from +x);
        ranges_m: (K, B) readings; angles_rad: (B,) or (K, B) body-frame beam
        angles, CCW positive from forward; max_range_m: scalar or (K,) the
        sensor's max range (a reading >= max_range - margin means "nothing").
        Counters count beams. Returns the changed cells.
        """
        r = np.asarray(ranges_m, dtype=float)
        if r.size == 0:
            return CellChanges.empty()
        if r.ndim == 1:
            r = r[None, :]
        if r.ndim != 2:
            raise ValueError(f"update_fan: ranges_m must be (K, B), got shape {r.shape}")
        K, B = r.shape
        x = _f(x, (K,), "x")
        y = _f(y, (K,), "y")
        theta = _f(theta, (K,), "theta")
        a = _f(angles_rad, (K, B), "angles_rad")
        rmax = _f(max_range_m, (K,), "max_range_m")[:, None]
        p = self.params
        with np.errstate(invalid="ignore"):
            bad_pose = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(theta))[:, None] | ~np.isfinite(a)
            bad_pose = np.broadcast_to(bad_pose, (K, B))
            bad_max = np.broadcast_to(~(np.isfinite(rmax) & (rmax > 0)), (K, B)) & ~bad_pose
            ok = ~bad_pose & ~bad_max
            nan_r = ok & ~np.isfinite(r)
            ok &= ~nan_r
            neg = ok & (r < 0)
            ok &= ~neg
            beyond = ok & (r > rmax + p.range_tolerance_m)
            ok &= ~beyond
            noret = ok & (r >= rmax - p.max_range_margin_m)
            ok &= ~noret
        self._count(self.rejected, R_NAN_POSE, bad_pose)
        self._count(self.rejected, R_BAD_MAX_RANGE, bad_max)
        self._count(self.rejected, R_NAN_RANGE, nan_r)
        self._count(self.rejected, R_NEGATIVE_RANGE, neg)
        self._count(self.rejected, R_BEYOND_MAX_RANGE, beyond)
        self._count(self.ignored, I_NO_RETURN, noret)
        if p.free_weight > 0:
            free_len = np.where(ok, r - self.grid.cell_size_m, np.where(noret, rmax - p.max_range_margin_m, 0.0))
            self._count_passes(x, y, theta, a, free_len)
        ki, bi = np.nonzero(ok)
        if ki.size == 0:
            return CellChanges.empty()
        ang = theta[ki] + a[ki, bi]
        rr = r[ki, bi]
        hx = x[ki] + rr * np.cos(ang)
        hy = y[ki] + rr * np.sin(ang)
        g = self.grid
        bd = g.border_distance(hx, hy)          # < 0 outside the area
        border = np.abs(bd) < p.border_margin_m
        outside = (bd < 0) & ~border
        self._count(self.ignored, I_BORDER_RETURN, border)
        self._count(self.rejected, R_OUT_OF_AREA, outside)
        keep = ~border & ~outside
        hx, hy = hx[keep], hy[keep]
        if hx.size == 0:
            return CellChanges.empty()
        row, col, _ = g.cell_of(hx, hy)
        flat, counts = np.unique(row * g.n + col, return_counts=True)
        hits = self.rock_hits.ravel()
        before = hits[flat].astype(np.int64)
        hits[flat] = np.minimum(before + counts, np.iinfo(np.uint16).max).astype(np.uint16)
        rock = self.rock.ravel()
        h = hits[flat].astype(float)
        evidence = h >= p.hit_threshold
        if p.free_weight > 0:
            evidence &= h - p.free_weight * self.free_passes.ravel()[flat] >= p.hit_threshold
        new = flat[evidence & (rock[flat] == 0)]
        rock[new] = 1
        return self._changes(new)

    def _count_passes(self, x, y, theta, a, free_len) -> None:
        """Add one pass to each cell a beam crossed (sampled every half cell) before its end."""
        ki, bi = np.nonzero(free_len > 0)
        if ki.size == 0:
            return
        g = self.grid
        step = 0.5 * g.cell_size_m
        L = free_len[ki, bi]
        ns = np.ceil(L / step).astype(np.int64)
        ang = theta[ki] + a[ki, bi]
        total = int(ns.sum())
        # ragged sample index per beam without a Python loop
        beam = np.repeat(np.arange(ki.size), ns)
        first = np.cumsum(ns) - ns
        t = (np.arange(total) - first[beam] + 0.5) * step
        t = np.minimum(t, L[beam])
        px = x[ki][beam] + t * np.cos(ang)[beam]
        py = y[ki][beam] + t * np.sin(ang)[beam]
        c = g.cell_size_m
        col = np.floor((px - g.origin_x_m) / c).astype(np.int64)
        row = np.floor((py - g.origin_y_m) / c).astype(np.int64)
        inside = (col >= 0) & (col < g.n) & (row >= 0) & (row < g.n)
        # one pass per (beam, cell): a straight beam visits each (convex) cell in one run of
        # consecutive samples, so keep a sample only where the cell or the beam changes
        flat = np.where(inside, row * g.n + col, -1)
        keep = np.ones(total, dtype=bool)
        keep[1:] = (flat[1:] != flat[:-1]) | (beam[1:] != beam[:-1])
        keep &= inside
        cells = flat[keep]
        if cells.size == 0:
            return
        if cells.size * 8 > g.n * g.n:
            counts = np.bincount(cells, minlength=g.n * g.n)
            cells = np.flatnonzero(counts)
            counts = counts[cells]
        else:
            cells, counts = np.unique(cells, return_counts=True)
        fp = self.free_passes.ravel()
        fp[cells] = np.minimum(fp[cells].astype(np.int64) + counts, np.iinfo(np.uint16).max).astype(np.uint16)

    # ------------------------------------------------------------------ detector
    def update_detector(self, x, y, theta, detected, forward_m, right_m, detector_radius_m) -> CellChanges:
        """Fold K mine-detector reports (one MINE_DETECTOR message each) into mine and swept.

        x, y, theta: (K,) rover poses; detected: (K,) 0/1; forward_m, right_m:
        (K,) detection in the rover body frame (ignored where detected == 0);
        detector_radius_m: scalar or (K,). Every valid report sweeps the cells
        whose centre lies within the radius of the rover. A report with a bad
        pose, flag, radius, NaN or out-of-radius detection is dropped whole; a
        detection outside the area is counted out_of_area and only its mine is
        dropped (the sweep stands). Counters count reports.
        """
        det = np.asarray(detected)
        if det.ndim == 0:
            det = det[None]
        K = det.shape[0]
        x = _f(x, (K,), "x")
        y = _f(y, (K,), "y")
        theta = _f(theta, (K,), "theta")
        fwd = _f(forward_m, (K,), "forward_m")
        right = _f(right_m, (K,), "right_m")
        rad = _f(detector_radius_m, (K,), "detector_radius_m")
        p = self.params
        with np.errstate(invalid="ignore"):
            det_f = det.astype(float)
            bad_pose = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(theta))
            ok = ~bad_pose
            bad_flag = ok & ~((det_f == 0) | (det_f == 1))
            ok &= ~bad_flag
            bad_rad = ok & ~(np.isfinite(rad) & (rad > 0))
            ok &= ~bad_rad
            is_det = ok & (det_f == 1)
            nan_det = is_det & ~(np.isfinite(fwd) & np.isfinite(right))
            ok &= ~nan_det
            is_det &= ok
            far = is_det & (np.hypot(fwd, right) > rad + p.detector_tolerance_m)
            ok &= ~far
            is_det &= ok
        self._count(self.rejected, R_NAN_POSE, bad_pose)
        self._count(self.rejected, R_BAD_DETECTED_FLAG, bad_flag)
        self._count(self.rejected, R_BAD_DETECTOR_RADIUS, bad_rad)
        self._count(self.rejected, R_NAN_DETECTION, nan_det)
        self._count(self.rejected, R_BEYOND_DETECTOR_RADIUS, far)
        g = self.grid
        changed = []
        # mines
        if np.any(is_det):
            i = np.flatnonzero(is_det)
            c, s = np.cos(theta[i]), np.sin(theta[i])
            mx = x[i] + fwd[i] * c + right[i] * s
            my = y[i] + fwd[i] * s - right[i] * c
            row, col, inside = g.cell_of(mx, my)
            self._count(self.rejected, R_OUT_OF_AREA, ~inside)
            flat = np.unique((row * g.n + col)[inside])
            mine = self.mine.ravel()
            new = flat[mine[flat] == 0]
            mine[new] = 1
            changed.append(new)
        # swept discs
        if np.any(ok):
            i = np.flatnonzero(ok)
            changed.append(self._sweep(x[i], y[i], rad[i]))
        if not changed:
            return CellChanges.empty()
        return self._changes(np.concatenate(changed))

    def _sweep(self, x: np.ndarray, y: np.ndarray, rad: np.ndarray) -> np.ndarray:
        """Set swept for cell centres within rad of (x, y); returns newly swept flat indices."""
        g = self.grid
        c = g.cell_size_m
        k = int(math.ceil(float(rad.max()) / c)) + 1
        off = np.arange(-k, k + 1)
        orow, ocol = (a.ravel() for a in np.meshgrid(off, off, indexing="ij"))
        # base cell from floor of position (may lie outside the grid; filtered below)
        br = np.floor((y - g.origin_y_m) / c).astype(np.int64)
        bc = np.floor((x - g.origin_x_m) / c).astype(np.int64)
        rows = br[:, None] + orow[None, :]
        cols = bc[:, None] + ocol[None, :]
        cx = g.origin_x_m + (cols + 0.5) * c
        cy = g.origin_y_m + (rows + 0.5) * c
        n = g.n
        m = ((cx - x[:, None]) ** 2 + (cy - y[:, None]) ** 2 <= (rad ** 2)[:, None])
        m &= (rows >= 0) & (rows < n) & (cols >= 0) & (cols < n)
        m &= g.in_area(cx, cy)
        flat = np.unique((rows * n + cols)[m])
        sw = self.swept.ravel()
        new = flat[sw[flat] == 0]
        sw[new] = 1
        return new

    # ------------------------------------------------------------------ snapshots
    def snapshot_layers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (rock, mine, swept)."""
        return self.rock.copy(), self.mine.copy(), self.swept.copy()
