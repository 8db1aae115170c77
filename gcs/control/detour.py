"""A GA detour around known obstacles (the abstract: the GA also "optimises the robots' path in case of
collision avoidance").

When rock or mine cells of the GCS map lie within ``corridor_m`` of the leader's
path ahead, :func:`plan_detour` searches (pygad, seeded) the lateral offsets of
``n_waypoints`` stations spread along the next ``horizon_m`` of path.  The
detour runs from the leader through the offset stations back onto the path at
the end of the horizon.  Cost (minimised)::

    length + clearance_weight * mean_over_samples(max(0, clearance_m - d)^2)

where ``d`` is the distance from a sample of the detour (every half cell) to the
nearest known obstacle cell, mines counted ``mine_extra_m`` closer than they are
(they need a larger margin).  Repulsion still handles what the map does not know.
Pure: the map layers and a seed are inputs; nothing here imports ``sim``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

__all__ = ["DetourParams", "ObstacleDistance", "local_obstacle_distance", "blocked", "path_blocked", "plan_detour"]


@dataclass(frozen=True)
class DetourParams:
    horizon_m: float = 30.0
    corridor_m: float = 3.0            # obstacle this close to the path ahead triggers a detour
    n_waypoints: int = 3
    max_offset_m: float = 15.0
    clearance_m: float = 5.0
    clearance_weight: float = 400.0
    mine_extra_m: float = 1.5
    generations: int = 40
    population: int = 24
    check_every_m: float = 2.0         # re-check the path ahead after the leader moved this far
    # local-minimum escape: no progress along the path for stall_s -> a forced detour on the map with a
    # longer horizon and wider offsets (repulsion traps sit between obstacles the map already holds)
    stall_s: float = 6.0
    stall_progress_m: float = 1.0
    escape_horizon_m: float = 40.0
    escape_offset_m: float = 20.0

    def __post_init__(self) -> None:
        if not (self.horizon_m > 0 and self.corridor_m > 0 and self.max_offset_m > 0 and self.clearance_m > 0):
            raise ValueError("DetourParams: horizon_m, corridor_m, max_offset_m, clearance_m must be > 0")
        if not (self.stall_s > 0 and self.stall_progress_m > 0 and self.escape_horizon_m > 0
                and self.escape_offset_m > 0):
            raise ValueError("DetourParams: stall_s, stall_progress_m, escape_horizon_m, escape_offset_m must be > 0")
        if self.n_waypoints < 1 or self.generations < 1 or self.population < 4:
            raise ValueError("DetourParams: n_waypoints >= 1, generations >= 1, population >= 4")


class ObstacleDistance:
    """Distance (m) from any point to the nearest known obstacle cell of one map tile (inf if none)."""

    def __init__(self, rock, mine, cell_size_m: float, origin_xy=(0.0, 0.0), mine_extra_m: float = 0.0):
        rock = np.asarray(rock).astype(bool)
        mine = np.asarray(mine).astype(bool)
        self.c = float(cell_size_m)
        self.ox, self.oy = float(origin_xy[0]), float(origin_xy[1])
        self.shape = rock.shape
        d = np.full(rock.shape, np.inf)
        if rock.any():
            d = np.minimum(d, distance_transform_edt(~rock) * self.c)
        if mine.any():
            d = np.minimum(d, np.maximum(distance_transform_edt(~mine) * self.c - mine_extra_m, 0.0))
        self.d = d
        self.any = bool(rock.any() or mine.any())

    def __call__(self, x, y) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        col = np.floor((x - self.ox) / self.c).astype(np.intp)
        row = np.floor((y - self.oy) / self.c).astype(np.intp)
        inside = (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])
        out = np.full(x.shape, np.inf)
        out[inside] = self.d[row[inside], col[inside]]
        return out


def local_obstacle_distance(rock, mine, cell_size_m: float, centre_xy, reach_m: float,
                            mine_extra_m: float = 0.0) -> ObstacleDistance:
    """:class:`ObstacleDistance` over the window of map layers (rows = y, cols = x, origin (0, 0)) that
    reaches reach_m around centre_xy (what a detour from there can get near), not the whole map."""
    c = cell_size_m
    half = int(math.ceil(reach_m / c))
    lc = int(centre_xy[0] / c)
    lr = int(centre_xy[1] / c)
    c0, r0 = max(0, lc - half), max(0, lr - half)
    sl = (slice(r0, lr + half), slice(c0, lc + half))
    return ObstacleDistance(rock[sl], mine[sl], c, (c0 * c, r0 * c), mine_extra_m)


def _sample(pts: np.ndarray, step: float):
    """Points every ``step`` along polylines pts (P, K, 2); returns (P, S, 2) and lengths (P,)."""
    seg = np.diff(pts, axis=1)
    L = np.hypot(seg[..., 0], seg[..., 1])
    n = max(2, int(np.ceil(pts.shape[1] * 40)))
    t = np.linspace(0, 1, n, endpoint=False)[None, None, :, None]
    s = pts[:, :-1, None, :] + t * seg[:, :, None, :]
    return s.reshape(pts.shape[0], -1, 2), L.sum(axis=1)


def blocked(dist: ObstacleDistance, path_xy: np.ndarray, corridor_m: float) -> bool:
    """True if a known obstacle lies within corridor_m of the sampled path points (S, 2)."""
    if not dist.any or len(path_xy) == 0:
        return False
    return bool(np.min(dist(path_xy[:, 0], path_xy[:, 1])) < corridor_m)


def path_blocked(dist: ObstacleDistance, path_point, s0: float, horizon_m: float, step_m: float,
                 corridor_m: float) -> bool:
    """True if a known obstacle lies within corridor_m of the path (path_point(s) -> (x, y)) sampled
    every step_m over [s0, s0 + horizon_m)."""
    ahead = np.stack(path_point(s0 + np.arange(0.0, horizon_m, step_m)), axis=1)
    return blocked(dist, ahead, corridor_m)


def plan_detour(start_xy, path_point, s0: float, dist: ObstacleDistance, params: DetourParams, seed: int,
                heading_fn=None):
    """Plan a detour from ``start_xy`` rejoining the path at arc length ``s0 + horizon``.

    path_point(s) -> (x, y) of the path (vectorised). Returns (waypoints (n+2, 2) incl. start and rejoin
    point, cost, cost of going straight along the path).
    """
    import pygad

    p = params
    n = p.n_waypoints
    st = np.asarray(start_xy, dtype=float)
    ss = s0 + p.horizon_m * np.arange(1, n + 1) / (n + 1)
    bx, by = path_point(ss)
    bx, by = np.asarray(bx, float), np.asarray(by, float)
    ex, ey = (float(np.ravel(v)[0]) for v in path_point(np.array([s0 + p.horizon_m])))
    # left normal of the path at each station (finite difference)
    ax, ay = path_point(ss + 0.5)
    hx, hy = np.asarray(ax) - bx, np.asarray(ay) - by
    hn = np.hypot(hx, hy)
    hn = np.where(hn > 0, hn, 1.0)
    nx, ny = -hy / hn, hx / hn

    def polylines(genes: np.ndarray) -> np.ndarray:
        g = np.atleast_2d(genes)
        wx = bx[None, :] + g * nx[None, :]
        wy = by[None, :] + g * ny[None, :]
        P = g.shape[0]
        pts = np.empty((P, n + 2, 2))
        pts[:, 0] = st
        pts[:, 1:-1, 0], pts[:, 1:-1, 1] = wx, wy
        pts[:, -1] = (ex, ey)
        return pts

    def cost(genes: np.ndarray) -> np.ndarray:
        pts = polylines(genes)
        s, L = _sample(pts, dist.c * 0.5)
        d = dist(s[..., 0], s[..., 1])
        pen = np.mean(np.maximum(0.0, p.clearance_m - d) ** 2, axis=1)
        return L + p.clearance_weight * pen

    def fitness(ga, sol, idx):
        return -cost(np.asarray(sol, dtype=float))

    init = np.random.default_rng(seed).uniform(-p.max_offset_m, p.max_offset_m, (p.population, n))
    init[0] = 0.0
    ga = pygad.GA(num_generations=p.generations, num_parents_mating=max(2, p.population // 3),
                  fitness_func=fitness, fitness_batch_size=p.population, initial_population=init,
                  gene_space={"low": -p.max_offset_m, "high": p.max_offset_m}, parent_selection_type="tournament",
                  crossover_type="uniform", mutation_type="random", mutation_probability=0.3,
                  mutation_by_replacement=False, random_mutation_min_val=-3.0, random_mutation_max_val=3.0,
                  keep_elitism=2, random_seed=int(seed), suppress_warnings=True)
    ga.run()
    best, _, _ = ga.best_solution(pop_fitness=ga.last_generation_fitness)
    best = np.asarray(best, dtype=float)
    return polylines(best)[0], float(cost(best)[0]), float(cost(np.zeros(n))[0])
