"""`gcs explore`: the exploration mission in-process, optionally publishing the map on Zenoh.

Writes to --out: metrics.json, coverage.csv, coverage.png, map_tracks.png (as Fig. 9), map.npy,
map.csv, map.png and the persistent map state map_state.npz.  The state is saved (atomically,
throttled to --save-every-s of wall time) *before* the deltas it contains are published, so a
GCS killed at any point never loses a cell a subscriber has seen; on restart the state is
reloaded (unless --fresh) and the mission continues from the saved map.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("gcs.explore")


def register(sub):
    p = sub.add_parser("explore", help="sweep an area of interest in formation (lawnmower), map it")
    p.add_argument("--scenario", type=Path, required=True, help="scenario TOML with [world] (+ explore, sensors)")
    p.add_argument("--out", type=Path, required=True, help="output directory (also holds the map state)")
    p.add_argument("--fresh", action="store_true", help="ignore a saved map state in --out")
    p.add_argument("--max-time-s", type=float, default=None, help="stop after this much mission time")
    p.add_argument("--fleet", default=None, help="publish the map on Zenoh under fleet/<FLEET>/map")
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--time-factor", type=float, default=0.0,
                   help="pace the loop at this many mission seconds per wall second (0: as fast as possible)")
    p.add_argument("--save-every-s", type=float, default=0.5, help="map state save throttle (wall seconds)")
    p.add_argument("--hold", action="store_true", help="after the mission keep serving the map until SIGINT/SIGTERM")
    p.add_argument("--no-detour", action="store_true", help="repulsion only (no GA detour)")
    p.add_argument("--no-figures", action="store_true")
    p.set_defaults(func=run_command)


def run_command(a) -> int:
    from gcs.cli import UsageError

    for k in ("time_factor", "save_every_s"):
        v = getattr(a, k)
        if not (math.isfinite(v) and v >= 0):
            raise UsageError(f"--{k.replace('_', '-')} must be >= 0, got {v}")
    if a.max_time_s is not None and not a.max_time_s > 0:
        raise UsageError(f"--max-time-s must be > 0, got {a.max_time_s}")
    if a.fleet is not None:
        from protocols import keys
        try:
            keys.validate_fleet(a.fleet)
        except ValueError as e:
            raise UsageError(str(e)) from None
    return explore(a)


def build(scenario_path: Path, state_path: Path | None, fresh: bool, detour: bool):
    from gcs.explore import ExploreLoop, GADetour, Polyline, explore_config, formation_swath, sweep_path
    from gcs.mapping import GridSpec, MapParams, OccupancyMap
    from gcs.mapping.store import MapStoreError, load_map
    from gcs.scenario import ScenarioError, load_scenario

    sc = load_scenario(scenario_path)
    world, cfg = explore_config(sc)
    area = cfg.area or (2.0, 2.0, world.size - 2.0, world.size - 2.0)
    swath = formation_swath([r.offset[1] for r in sc.robots], cfg.sensors.detector_radius_m)
    margin = max(abs(r.offset[0]) for r in sc.robots) + 2 * cfg.lookahead_m
    if cfg.perimeter:      # the lap sweeps the border band: lanes run to one turn radius inside it
        margin = max(cfg.corner_radius_m, swath * (1 - cfg.lane_overlap) / 2)
    x0, y0, _ = sc.robots[0].start
    path = Polyline(sweep_path(area, swath, cfg.lane_overlap, margin, (x0, y0), perimeter=cfg.perimeter,
                               corner_radius_m=cfg.corner_radius_m))
    occ = None
    if state_path is not None and state_path.exists() and not fresh:
        try:
            occ = load_map(state_path, MapParams())
        except MapStoreError as e:
            raise ScenarioError(f"{state_path}: {e}") from None
        if occ.grid != GridSpec(world.size, cfg.cell_size_m):
            raise ScenarioError(f"{state_path}: saved map grid {occ.grid} does not match the scenario")
        log.info("reloaded map state %s at seq %d", state_path, occ.seq)
    if occ is None:
        occ = OccupancyMap(GridSpec(world.size, cfg.cell_size_m), MapParams())
    lp = ExploreLoop(sc, [world], [path], cfg, np.random.default_rng(sc.seed), aoi=area, occupancy=occ,
                     detour=GADetour(seed=cfg.detour_seed, escape=cfg.stall_escape) if (detour and cfg.detour) else None,
                     record_every=max(1, int(round(5.0 / sc.dt_s))))
    return sc, world, cfg, lp, path, swath


def explore(a) -> int:
    from gcs.mapping.store import export_csv, export_npy, export_png, save_map
    from protocols import mapwire as mw

    out: Path = a.out
    out.mkdir(parents=True, exist_ok=True)
    state = out / "map_state.npz"
    sc, world, cfg, lp, path, swath = build(a.scenario, state, a.fresh, not a.no_detour)
    m = lp.map
    g = m.grid
    max_t = a.max_time_s or cfg.max_time_s
    pub = None
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    pending: list[bytes] = []
    last_save = -math.inf

    def snapshot() -> bytes:
        return mw.encode_snapshot(m.seq, g.cell_size_m, g.origin_x_m, g.origin_y_m, m.rock, m.mine, m.swept)

    def flush() -> None:
        nonlocal last_save
        save_map(state, m)                       # durable first ...
        last_save = time.monotonic()
        if pub is not None:
            for d in pending:                    # ... then visible
                pub.publish_delta(d)
        pending.clear()

    try:
        if a.fleet is not None:
            from gcs.io.mapzenoh import MapPublisher
            pub = MapPublisher(a.fleet, a.connect, a.listen)
        save_map(state, m)
        wall0 = time.monotonic()
        n = int(round(max_t / sc.dt_s))
        names = [r.name for r in sc.robots]
        for k in range(n):
            changes = lp.step()
            if changes:
                top = m.seq
                for i, ch in enumerate(changes):
                    pending.append(mw.encode_delta(top - len(changes) + 1 + i, g.shape, ch.rows, ch.cols,
                                                  ch.values))
            now = time.monotonic()
            want_query = pub is not None and pub.has_queries()
            if pending and (now - last_save >= a.save_every_s or want_query):
                flush()
            if pub is not None:
                if not pending:
                    pub.serve_queries(snapshot)
                if k % max(1, int(round(0.5 / sc.dt_s))) == 0:
                    pub.publish_rovers(lp.t, names, lp.x[0], lp.y[0], lp.th[0])
            if a.time_factor > 0:
                ahead = wall0 + lp.t / a.time_factor - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
            if lp.done().all() or stop["flag"]:
                break
        flush()
        res = lp.result()
        metrics = report(out, sc, world, cfg, lp, res, path, swath, a.scenario, figures=not a.no_figures)
        export_npy(out / "map.npy", m)
        export_csv(out / "map.csv", m)
        export_png(out / "map.png", m, rover_xy=np.stack([lp.x[0], lp.y[0]], 1), title=sc.name)
        print(json.dumps({k: metrics[k] for k in ("coverage", "time_to_target_s", "mines_found", "mines_total",
                                                  "rock_cells", "seq", "mission_time_s")}), flush=True)
        if a.hold and pub is not None:
            print("holding: serving the map until SIGINT/SIGTERM", flush=True)
            while not stop["flag"]:
                pub.serve_queries(snapshot, timeout_s=0.2)
        return 0
    finally:
        if pub is not None:
            pub.close()
        for s, h in old.items():
            signal.signal(s, h)


def report(out: Path, sc, world, cfg, lp, res, path, swath, scenario_path, figures=True) -> dict:
    from gcs.explore_figures import coverage_png, map_tracks_png
    from sim.world import signed_distance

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
