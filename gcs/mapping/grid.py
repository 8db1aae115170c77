"""Grid geometry of the map: world metres <-> cell (row, col).

Cell (row, col) covers ``x in [ox + col*c, ox + (col+1)*c)`` and
``y in [oy + row*c, oy + (row+1)*c)``: arrays are indexed ``T[row, col]`` with
row 0 at the southern edge (y = origin_y).  The mapped area is the square
``[ox, ox + area_size_m] x [oy, oy + area_size_m]``; the grid has
``n = ceil(area_size_m / cell_size_m)`` cells per side, so the last row/column
may extend past the area when the size is not a multiple of the cell size.
A point on the far edge (x == ox + area_size_m) belongs to the last cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GridSpec"]


MAX_CELLS = 1 << 26    #: 8192 x 8192 cells; a bigger map is refused by the configs (its layers would not fit)


def check_allocatable(grid: "GridSpec") -> None:
    """ValueError when a map on ``grid`` would have more than MAX_CELLS cells (the configs call this; a
    GridSpec itself is only geometry)."""
    if grid.n * grid.n > MAX_CELLS:
        raise ValueError(f"GridSpec: {grid.n} x {grid.n} cells (area_size / cell_size = {grid.area_size_m:g} / "
                         f"{grid.cell_size_m:g}) is more than {MAX_CELLS:,} cells: the map layers could not be "
                         "allocated")


@dataclass(frozen=True)
class GridSpec:
    area_size_m: float
    cell_size_m: float = 1.0
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.area_size_m) and self.area_size_m > 0):
            raise ValueError(f"GridSpec.area_size_m must be finite and > 0, got {self.area_size_m}")
        if not (math.isfinite(self.cell_size_m) and self.cell_size_m > 0):
            raise ValueError(f"GridSpec.cell_size_m must be finite and > 0, got {self.cell_size_m}")
        if not (math.isfinite(self.origin_x_m) and math.isfinite(self.origin_y_m)):
            raise ValueError("GridSpec origin must be finite")
        if self.n > 65536:
            raise ValueError(f"GridSpec: {self.n} cells per side is more than 65536")

    @property
    def n(self) -> int:
        """Cells per side."""
        return max(1, math.ceil(self.area_size_m / self.cell_size_m - 1e-9))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n, self.n)

    def in_area(self, x, y) -> np.ndarray:
        """Bool: finite point inside the closed area square.

        A few ulps of slack (``self.edge_tolerance_m``) absorb the rounding of
        points computed as origin + size, so the far edge stays inside.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        dx, dy = x - self.origin_x_m, y - self.origin_y_m
        t = self.edge_tolerance_m
        hi = self.area_size_m + t
        with np.errstate(invalid="ignore"):
            return (dx >= -t) & (dx <= hi) & (dy >= -t) & (dy <= hi)

    @property
    def edge_tolerance_m(self) -> float:
        return 8 * np.finfo(float).eps * max(1.0, abs(self.origin_x_m) + abs(self.origin_y_m) + self.area_size_m)

    def border_distance(self, x, y) -> np.ndarray:
        """Distance from a point to the nearest area border (negative outside)."""
        dx = np.asarray(x, dtype=float) - self.origin_x_m
        dy = np.asarray(y, dtype=float) - self.origin_y_m
        s = self.area_size_m
        return np.minimum(np.minimum(dx, s - dx), np.minimum(dy, s - dy))

    def cell_of(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, inside) for points; row/col are valid (clipped) only where inside."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        inside = self.in_area(x, y)
        c = self.cell_size_m
        with np.errstate(invalid="ignore"):
            col = np.floor(np.where(inside, x - self.origin_x_m, 0.0) / c).astype(np.intp)
            row = np.floor(np.where(inside, y - self.origin_y_m, 0.0) / c).astype(np.intp)
        n = self.n
        return np.clip(row, 0, n - 1), np.clip(col, 0, n - 1), inside

    def cell_center(self, row, col) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of cell centres."""
        c = self.cell_size_m
        return (self.origin_x_m + (np.asarray(col) + 0.5) * c,
                self.origin_y_m + (np.asarray(row) + 0.5) * c)
