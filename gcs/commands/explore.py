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

from fleetbase import zenoh_security

import numpy as np

log = logging.getLogger("gcs.lab.explore")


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
    zenoh_security.add_arguments(p, default_role="gcs")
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
        zenoh_security.from_args(a, "gcs explore")  # no credentials and not --insecure: exit 2 before the mission
        from protocols import keys
        try:
            keys.validate_fleet(a.fleet)
        except ValueError as e:
            raise UsageError(str(e)) from None
    return explore(a)


def build(scenario_path: Path, state_path: Path | None, fresh: bool, detour: bool):
    from gcs.control.lawnmower import formation_swath, sweep_path
    from gcs.control.polyline import Polyline
    from gcs.lab.explore import ExploreLoop, GADetour, explore_config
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
            pub = MapPublisher(a.fleet, a.connect, a.listen, zenoh_security.from_args(a, "gcs explore"))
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
        from gcs.lab.explore_report import report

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
