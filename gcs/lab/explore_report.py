"""Scoring and figures of an in-process exploration run (``gcs explore``) against the true world."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from gcs.lab.explore_figures import coverage_png, map_tracks_png
from sim.world import signed_distance


def report(out: Path, sc, world, cfg, lp, res, path, swath, scenario_path, figures=True) -> dict:

    m = lp.map
    g = m.grid
    mines = world.mines
    found = 0
    if len(mines):
        r, c, ok = g.cell_of(mines[:, 0], mines[:, 1])
        found = int(np.sum(m.mine[r[ok], c[ok]] == 1))
    # rocks found: true rocks with at least one rock cell within one cell of them
    rr, cc = np.nonzero(m.rock)
    cx, cy = g.cell_center(rr, cc)
    false_cells = int(np.sum(signed_distance(world, cx, cy) > 1.5)) if rr.size else 0
    ttt = float(res.time_to_target_s[0])
    metrics = {
        "scenario": str(scenario_path), "mission_time_s": round(res.t_end_s, 2),
        "coverage": round(float(res.coverage[0]), 4), "coverage_target": cfg.coverage_target,
        "time_to_target_s": None if math.isnan(ttt) else round(ttt, 2),
        "mines_found": found, "mines_total": int(len(mines)),
        "rock_cells": int(m.rock.sum()), "rocks_total": int(world.rock_count), "false_rock_cells": false_cells,
        "swath_m": swath, "lane_spacing_m": swath * (1 - cfg.lane_overlap),
        "rock_contacts": int(res.rock_contacts[0]), "mine_contacts": int(res.mine_contacts[0]),
        "rover_contacts": int(res.rover_contacts[0]), "left_area": bool(res.left_area[0]),
        "min_rock_clearance_m": float(res.min_rock_clearance_m[0]),
        "min_mine_distance_m": float(res.min_mine_distance_m[0]),
        "min_rover_gap_m": float(res.min_rover_distance_m[0]),
        "avoidances": len(res.avoidances[0]), "detours_planned": lp.detours_planned,
        "seq": m.seq, "rejected": dict(m.rejected),
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    with open(out / "coverage.csv", "w") as f:
        f.write("time_s,coverage\n")
        for t, c in zip(res.coverage_t, res.coverage_hist[:, 0]):
            f.write(f"{t:.2f},{c:.5f}\n")
    if figures and res.track is not None:
        (out / "coverage.png").write_bytes(coverage_png(res.coverage_t, res.coverage_hist[:, 0],
                                                        target=cfg.coverage_target, t_target_s=ttt,
                                                        title=f"{sc.name}: swept share of the area of interest"))
        (out / "map_tracks.png").write_bytes(map_tracks_png(
            m.rock, m.mine, m.swept, res.track[:, 0], cell_size_m=g.cell_size_m, names=[r.name for r in sc.robots],
            paths=[path.pts], truth=(world.circles, world.polygons, world.mines),
            title=f"{sc.name}: map T and trajectories ({found}/{len(mines)} mines, {int(m.rock.sum())} rock cells)"))
    return metrics
