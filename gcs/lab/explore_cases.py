"""Seeded batches of exploration cases: the mined field (Fig. 9-like) and GA detour vs repulsion alone.

``gcs explore-cases mined --worlds 50`` and ``gcs explore-cases detour --worlds 20`` (or
``python -m gcs.lab.explore_cases ...``) print one JSON object of results (the numbers quoted in the README).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from gcs.control.polyline import Polyline
from gcs.lab.explore import ExploreConfig, ExploreLoop, GADetour
from gcs.scenario import scenario_from_dict
from sim.world import RandomWorldSpec, World, random_world, signed_distance

SIZE = 80.0
LANE_Y = 40.0
OBSTACLES_UNTIL_X = 55.0      # no rock or mine beyond this x: the leader has room to rejoin before the end

MINED_SCENARIO = {
    "scenario": {"name": "mined-field", "duration_s": 90.0, "dt_s": 0.1, "v_d": 2.0, "seed": 1,
                 "length_scale": 583.09518948453},  # the paper's units: not yet retuned for the normalised law
    "path": {"kind": "line", "start": [0.0, LANE_Y], "heading_deg": 0.0, "ref_lead": 6.0},
    "vehicle": {"wheelbase": 0.5, "max_steer_deg": 45.0, "min_speed": 0.0, "max_speed": 4.0,
                "max_turn_rate": 1.5, "max_accel": 2.0},
    "leader": {"name": "leader", "start": [8.0, LANE_Y, 0.0]},
    "followers": [{"name": "right", "offset": [-5.0, -6.0], "start": [3.0, LANE_Y - 6.0, 0.0]},
                  {"name": "left", "offset": [-5.0, 6.0], "start": [3.0, LANE_Y + 6.0, 0.0]}],
}

MINED_SPEC = RandomWorldSpec(size=SIZE, rock_density_per_km2=1200.0, rock_radius=(1.5, 4.0), mine_count=10,
                             start_center=(5.0, LANE_Y), start_radius=10.0, start_clearance=2.0,
                             border_clearance=2.0)


#: Followers re-slot along the line of sight beyond 6 m from their slot (one slot spacing; the controller's
#: default supervisor is sized for the paper's units and lets a pushed-off follower wander), and the
#: leader slows down while a follower is more than 3 m from its slot.
MINED_CONFIG = ExploreConfig(rejoin_out_m=6.0, rejoin_in_m=3.0, rover_brake=True)


def mined_worlds(n: int, seed0: int = 1000) -> list[World]:
    out = []
    for i in range(n):
        w = random_world(MINED_SPEC, np.random.default_rng(seed0 + i))
        keep_c = w.circles[:, 0] + w.circles[:, 2] <= OBSTACLES_UNTIL_X
        polys = tuple(p for p in w.polygons if p[:, 0].max() <= OBSTACLES_UNTIL_X)
        mines = w.mines[w.mines[:, 0] <= OBSTACLES_UNTIL_X]
        out.append(World(size=w.size, circles=w.circles[keep_c], polygons=polys, mines=mines))
    return out


def mined_loop(n: int, *, seed0: int = 1000, detour: bool = True, rng_seed: int = 0, sensor_faults=None,
               known_map=False, cfg: ExploreConfig = MINED_CONFIG) -> ExploreLoop:
    sc = scenario_from_dict(MINED_SCENARIO, "<mined-field>")
    worlds = mined_worlds(n, seed0)
    paths = [Polyline([(0.0, LANE_Y), (SIZE - 4.0, LANE_Y)]) for _ in worlds]
    lp = ExploreLoop(sc, worlds, paths, cfg, np.random.default_rng(rng_seed), aoi=(0, 0, SIZE, SIZE),
                     detour=GADetour(seed=rng_seed + 1) if detour else None, sensor_faults=sensor_faults)
    if known_map:
        seed_known_obstacles(lp)
    return lp


def seed_known_obstacles(lp: ExploreLoop) -> None:
    """Mark every rock / mine of the worlds in the GCS map first (the 'known obstacles' comparison)."""
    m = lp.map
    g = m.grid
    n = g.n
    cc = g.origin_x_m + (np.arange(n) + 0.5) * g.cell_size_m
    X, Y = np.meshgrid(cc, cc)
    inside = signed_distance(lp.big, X, Y) <= 0.5 * g.cell_size_m
    m.rock[inside] = 1
    if len(lp.big.mines):
        r, c, ok = g.cell_of(lp.big.mines[:, 0], lp.big.mines[:, 1])
        m.mine[r[ok], c[ok]] = 1
    lp.tiles.build(lp.k, lp.x, lp.y, force=True)


def map_accuracy(lp: ExploreLoop, false_distance_m: float = 1.5) -> dict:
    """Mines passed within detector range vs the mine layer; rock cells farther than false_distance_m
    from every true rock (sensor-noise false obstacles), per world."""
    g = lp.map.grid
    mines = lp.big.mines
    missed = []
    if len(mines):
        r, c, ok = g.cell_of(mines[:, 0], mines[:, 1])
        in_T = np.zeros(len(mines), dtype=bool)
        in_T[ok] = lp.map.T[r[ok], c[ok]] == 1
        missed = np.flatnonzero(lp.mines_passed & ~in_T).tolist()
    rr, cc = np.nonzero(lp.map.rock)
    cx, cy = g.cell_center(rr, cc)
    far = signed_distance(lp.big, cx, cy) > false_distance_m
    n_tile = lp.n_tile
    cols = int(math.ceil(math.sqrt(lp.B))) if lp.B > 1 else 1
    pitch = lp.cell0[1, 0] if lp.B > 1 else n_tile
    tile = (rr // pitch) * cols + cc // pitch
    false_per_world = np.bincount(tile[far], minlength=lp.B)
    rock_per_world = np.bincount(tile, minlength=lp.B)
    return {"mines_passed": int(lp.mines_passed.sum()), "mines_total": int(len(mines)),
            "mines_passed_missing_from_T": missed, "false_rock_cells_per_world": false_per_world.tolist(),
            "rock_cells_per_world": rock_per_world.tolist(), "false_distance_m": false_distance_m,
            "rejected": dict(lp.map.rejected)}


def summary(lp: ExploreLoop, res) -> dict:
    eps = [e for w in res.avoidances for e in w]
    rejoin = [e[2] - e[1] for e in eps if not math.isnan(e[2])]
    return {
        "worlds": lp.B, "t_end_s": round(res.t_end_s, 2),
        "rock_contacts": int(res.rock_contacts.sum()), "mine_contacts": int(res.mine_contacts.sum()),
        "rover_contacts": int(res.rover_contacts.sum()), "worlds_left_area": int(res.left_area.sum()),
        "min_rock_clearance_m": float(res.min_rock_clearance_m.min()),
        "min_mine_distance_m": float(res.min_mine_distance_m.min()),
        "min_rover_gap_m": float(res.min_rover_distance_m.min()),
        "min_border_clearance_m": float(res.min_border_distance_m.min()),
        "avoidances": len(eps), "avoidances_not_rejoined": len(eps) - len(rejoin),
        "rejoin_time_s_median": float(np.median(rejoin)) if rejoin else None,
        "rejoin_time_s_max": float(np.max(rejoin)) if rejoin else None,
        "max_cross_track_m": float(max((e[3] for e in eps), default=0.0)),
        "worlds_completed": int(np.sum(res.progress >= 0.99)),
        "leader_path_length_m_mean": float(res.path_length_m.mean()),
        "detours_planned": lp.detours_planned,
    }


def _main(argv=None) -> int:
    """``python -m gcs.lab.explore_cases``: the same command as ``gcs explore-cases`` (gcs.commands.explore_cases)."""
    import sys

    from gcs.cli import main as gcs_main

    return gcs_main(["explore-cases", *(sys.argv[1:] if argv is None else argv)])


def run_command(a) -> int:
    """Run the batch, print one JSON object."""
    t0 = time.perf_counter()
    if a.case == "mined":
        lp = mined_loop(a.worlds)
        res = lp.run(MINED_SCENARIO["scenario"]["duration_s"])
        out = summary(lp, res)
        acc = map_accuracy(lp)
        out.update(mines_passed=acc["mines_passed"], mines_total=acc["mines_total"],
                   mines_passed_missing_from_T=len(acc["mines_passed_missing_from_T"]),
                   false_rock_cells_max_per_world=max(acc["false_rock_cells_per_world"]),
                   false_rock_cells_total=sum(acc["false_rock_cells_per_world"]),
                   rock_cells_total=sum(acc["rock_cells_per_world"]))
    else:
        out = {}
        for name, det in (("repulsion_only", False), ("ga_detour", True)):
            lp = mined_loop(a.worlds, detour=det, known_map=True)
            t1 = time.perf_counter()
            res = lp.run(MINED_SCENARIO["scenario"]["duration_s"])
            s = summary(lp, res)
            done = res.progress >= 0.99
            # time to reach the end of the path, from the per-world leader path length and completion
            out[name] = dict(s, mission_time_s=float(res.t_end_s), completed=int(done.sum()),
                             wall_s=round(time.perf_counter() - t1, 2))
    out["wall_s"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
