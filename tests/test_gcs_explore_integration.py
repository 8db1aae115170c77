"""Integration: exploration over the wire. `gcs run` with [mission] kind = "explore" commands three
simulated rovers (one `python -m sim.rover --world` process) over a Zenoh router on the small mined
world gcs/data/scenarios/explore_small.toml; the map is built from their MAVLink sensor reports only.

Asserted from what was recorded, against the true world (sim.world):

* the mission ends by itself at the coverage target: the saved map's swept share of the area;
* zero rock / mine / rover contacts: the rovers' GLOBAL_POSITION_INT in the tlog (every rover's
  track interpolated onto one time grid for the rover-rover gaps), rover radius from [world.explore];
* the saved map T against the in-process run's (`gcs explore`'s ExploreLoop, same scenario). Mines:
  in both maps every true mine whose cell was swept has a mine cell within MINE_TOL_CELLS and no mine
  cell lies farther from a true mine (the mission stops at 70 % coverage, so a mine may stay unswept
  in one run); rocks: in both maps >= ROCK_ON_TRUTH of the rock cells lie within one cell of a true
  rock's surface (measured 1.00); of each map's rock cells that the other run's fan looked at
  (hit_threshold looks or more), a share >= ROCK_AGREEMENT lies within one cell (8-neighbourhood) of
  the other map's rock cells, both ways (measured 0.92 / 0.91 on a loaded machine; CI once gave 0.67
  for the in-process map's cells counted whether or not the wire run had looked at them); swept
  cells: IoU >= SWEPT_IOU (measured 0.85-0.89). The bounds leave room for a different route under load (the wire run's timing is not the
  in-process run's: 10 Hz ticks on telemetry, sensor reports 4 Hz, GA planning inside the tick).

Every wait has a deadline; every process is ended in finally. Run alone:
``pytest -m integration tests/test_gcs_explore_integration.py``.
"""

from __future__ import annotations

import math
import sys
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from fleetbase.ports import free_port
from gcs.commands.demo import GCS, HOME
from tests.helpers import INSECURE, INSECURE_TOML, Processes, wait_for

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "gcs/data/scenarios/explore_small.toml"
SCEN_300 = ROOT / "gcs/data/scenarios/explore_300.toml"
FACTOR = 4.0
FACTOR_300 = 8.0
COVERAGE_300 = 0.92
ROCK_AGREEMENT = 0.75
ROCK_ON_TRUTH = 0.9
SWEPT_IOU = 0.75
MINE_TOL_CELLS = 1.5
pytestmark = pytest.mark.integration


def in_process_map(scen: Path):
    """The in-process run (`gcs explore`): its map and result."""
    from gcs.commands.explore import build

    sc, world, cfg, lp, path, swath = build(scen, None, True, True)
    res = lp.run(cfg.max_time_s)
    return lp.map, res


def sim_command(sc, cfg, scen: Path, factor: float, fleet: str, ep: str) -> list[str]:
    s, a = cfg.sensors, sc.actuator
    cmd = [sys.executable, "-m", "sim.rover", "--fleet", fleet, "--world", str(scen),
           "--fan-fov-deg", str(s.fan_fov_deg), "--fan-beams", str(s.fan_beams), "--fan-range", str(s.fan_range_m),
           "--fan-noise-std", str(s.fan_noise_m), "--detector-radius", str(s.detector_radius_m),
           "--max-speed", str(a.max_speed), "--min-speed", str(a.min_speed), "--max-turn-rate", str(a.max_turn_rate),
           "--max-accel", str(a.max_accel), "--time-factor", str(factor), "--rate-hz", str(round(10 * factor)),
           "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level", "WARNING",
           "--zenoh-mode", "client", "--zenoh-connect", ep, *INSECURE]
    for i, r in enumerate(sc.robots):
        x, y, th = r.start
        cmd += ["--sysid", str(i + 1), f"--start={x},{y},{math.degrees(th)}"]
    return cmd


def tracks_from_tlog(path: Path, n: int):
    """Per rover (sysid 1..n): (t_s (K,), x, y) world, from the GLOBAL_POSITION_INT the tlog holds."""
    from gcs.io.tlog import read_tlog
    from protocols.codec import GlobalPosition, MavCodec
    from protocols.frames import WorldFrame

    frame = WorldFrame(HOME[0], HOME[1], 0.0, 1.0)
    codec = MavCodec(system_id=255, component_id=190, accept_targets={1, 2, 3, 255}, datagrams=True)
    rows = {i: [] for i in range(1, n + 1)}
    for _, fr in read_tlog(path):
        for ev in codec.feed(fr):
            if isinstance(ev, GlobalPosition) and ev.sysid in rows:
                rows[ev.sysid].append((ev.time_boot_ms / 1000.0, ev.lat_deg, ev.lon_deg))
    out = []
    for i in range(1, n + 1):
        a = np.array(sorted(set(rows[i])))
        assert len(a) > 100, f"rover {i}: only {len(a)} positions in the tlog"
        x, y, _ = frame.global_to_world(a[:, 1], a[:, 2], np.zeros(len(a)))
        out.append((a[:, 0], np.asarray(x), np.asarray(y)))
    return out


def contacts(world, tracks, rover_radius_m: float) -> dict:
    """Smallest clearances (rock surface, mine, other rover) minus the rover radius over the tracks."""
    from sim.world import signed_distance

    rr = rover_radius_m
    x = np.concatenate([t[1] for t in tracks])
    y = np.concatenate([t[2] for t in tracks])
    rock = float(np.min(signed_distance(world, x, y))) - rr
    mine = float(np.min(np.hypot(x[:, None] - world.mines[:, 0], y[:, None] - world.mines[:, 1]))) - rr
    t0 = max(t[0][0] for t in tracks)
    t1 = min(t[0][-1] for t in tracks)
    grid = np.arange(t0, t1, 0.05)
    gx = np.stack([np.interp(grid, t, tx) for t, tx, _ in tracks])
    gy = np.stack([np.interp(grid, t, ty) for t, _, ty in tracks])
    n = len(tracks)
    d = np.hypot(gx[:, None] - gx[None], gy[:, None] - gy[None]) + np.eye(n)[:, :, None] * 1e9
    return {"rock": rock, "mine": mine, "rover": float(d.min()) - 2 * rr}


def sensed(omap) -> np.ndarray:
    """Cells the map's fan sensor looked at at least ``hit_threshold`` times (beams through or ending
    in the cell): enough looks for the map to have marked a rock there had there been one."""
    return omap.free_passes.astype(int) + omap.rock_hits >= omap.params.hit_threshold


def near_share(a, b, b_sensed=None) -> float:
    """Share of a's cells within one cell (8-neighbourhood) of a cell of b (1.0 if a has none);
    with ``b_sensed``, only a's cells that b's run looked at count: a rock one run saw and the other
    never pointed its sensor at is a difference of route (timing under load), not of mapping."""
    from scipy.ndimage import binary_dilation

    a, b = a.astype(bool), b.astype(bool)
    if b_sensed is not None:
        a = a & b_sensed
    if not a.any():
        return 1.0
    return float((a & binary_dilation(b, np.ones((3, 3), bool))).sum() / a.sum())


def rock_truth(world, g) -> np.ndarray:
    """(n, n) bool: the grid's cells whose centre is within one cell of a true rock's surface."""
    from sim.world import signed_distance

    c = g.origin_x_m + (np.arange(g.shape[1]) + 0.5) * g.cell_size_m
    r = g.origin_y_m + (np.arange(g.shape[0]) + 0.5) * g.cell_size_m
    X, Y = np.meshgrid(c, r)
    return np.asarray(signed_distance(world, X.ravel(), Y.ravel())).reshape(X.shape) <= g.cell_size_m


def mine_check(omap, mines):
    """(found (M,) bool: a mine cell within MINE_TOL_CELLS of each true mine, swept (M,) bool: the mine's
    cell was swept, false: number of mine cells farther than MINE_TOL_CELLS from every true mine)."""
    rows, cols = np.nonzero(omap.mine)
    d = np.hypot(cols[:, None] + 0.5 - mines[:, 0], rows[:, None] + 0.5 - mines[:, 1])   # (cells, M)
    found = (d <= MINE_TOL_CELLS).any(axis=0)
    swept = omap.swept[mines[:, 1].astype(int), mines[:, 0].astype(int)].astype(bool)
    return found, swept, int((d.min(axis=1) > MINE_TOL_CELLS).sum()) if len(d) else 0


def iou(a, b) -> float:
    a, b = a.astype(bool), b.astype(bool)
    return float((a & b).sum() / max(1, (a | b).sum()))


def run_over_the_wire(tmp_path, scen: Path, factor: float, wait_s: float) -> dict:
    """In-process reference run, then router + sim + `gcs run` (kind explore) on ``scen``; the
    measurements of both (see the module doc). Every process is ended before it returns."""
    from gcs.control.explore_config import explore_settings
    from gcs.mapping.store import load_map
    from gcs.scenario import ScenarioError, load_scenario
    from sim.world import world_from_toml

    sc = load_scenario(scen)
    cfg = explore_settings(sc.world, source=str(scen), error=ScenarioError)
    world = world_from_toml({k: v for k, v in sc.world.items() if k not in ("explore", "sensors")}, source=str(scen))
    ref_map, ref = in_process_map(scen)
    assert ref.coverage[0] >= cfg.coverage_target and ref.rock_contacts[0] == ref.mine_contacts[0] == 0

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    state, tlog = tmp_path / "map_state.npz", tmp_path / "fleet.tlog"
    fleet_cfg = tmp_path / "fleet.toml"
    rovers = "".join(f'[[rovers]]\nrole = "{r.name}"\nurl = "zenoh://tx/{i + 1}"\n' for i, r in enumerate(sc.robots))
    fleet_cfg.write_text(
        f'[fleet]\nname = "tx"\nscenario = "{scen}"\ntime_factor = {factor}\nduration_s = {cfg.max_time_s}\n'
        f'tlog = "{tlog}"\n[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
        f'[zenoh]\nmode = "client"\nconnect = ["{ep}"]\n{INSECURE_TOML}[mission]\nkind = "explore"\n'
        f'[map]\nstate = "{state}"\nsave_every_s = 0.5\npublish = false\n{rovers}')
    with ExitStack() as stack:
        procs = Processes(stack, tmp_path, ROOT)
        start = procs.start
        logs = procs.log

        procs.router(ep)
        sim = start("sim", sim_command(sc, cfg, scen, factor, "tx", ep))
        gcs = start("gcs", [*GCS, "run", "--config", str(fleet_cfg), "--fresh-map"])

        def finished():
            assert sim.poll() is None, logs("sim")
            return gcs.poll() is not None
        wait_for(finished, wait_s, "`gcs run` to end the exploration by itself", poll_s=0.2)
        assert gcs.returncode == 0, logs("gcs")
        assert "exploration done" in logs("gcs"), logs("gcs")[-3000:]

    omap = load_map(state)
    x0, y0, x1, y1 = cfg.area
    g = omap.grid
    cy = g.origin_y_m + (np.arange(g.shape[0]) + 0.5) * g.cell_size_m
    cx = g.origin_x_m + (np.arange(g.shape[1]) + 0.5) * g.cell_size_m
    aoi = ((cy[:, None] >= y0) & (cy[:, None] < y1)) & ((cx[None, :] >= x0) & (cx[None, :] < x1))
    r = dict(cfg=cfg, omap=omap, ref_map=ref_map, world=world, coverage=float(np.count_nonzero(omap.swept[aoi]) / aoi.sum()),
             contacts=contacts(world, tracks_from_tlog(tlog, len(sc.robots)), cfg.rover_radius_m),
             rock_w_in_ref=near_share(omap.rock, ref_map.rock, sensed(ref_map)),
             rock_ref_in_w=near_share(ref_map.rock, omap.rock, sensed(omap)),
             rock_on_truth=near_share(omap.rock, rock_truth(world, g)),
             ref_rock_on_truth=near_share(ref_map.rock, rock_truth(world, ref_map.grid)),
             mines=mine_check(omap, world.mines), ref_mines=mine_check(ref_map, world.mines),
             swept_iou=iou(omap.swept, ref_map.swept))
    c, (found, swept, _), (ref_found, ref_swept, _) = r["contacts"], r["mines"], r["ref_mines"]
    print(f"over the wire: coverage {r['coverage']:.3f}, min clearances rock {c['rock']:.2f} m, mine {c['mine']:.2f} m, "
          f"rover gap {c['rover']:.2f} m; mines found {int(found.sum())}/{len(found)} (swept over "
          f"{int(swept.sum())}), in-process {int(ref_found.sum())} (swept over {int(ref_swept.sum())}); rock cells "
          f"{int(omap.rock.sum())} (in-process {int(ref_map.rock.sum())}), within 1 cell of the other map's: "
          f"{r['rock_w_in_ref']:.3f} / {r['rock_ref_in_w']:.3f}, on a true rock {r['rock_on_truth']:.3f} / "
          f"{r['ref_rock_on_truth']:.3f}; swept IoU {r['swept_iou']:.3f}; "
          f"in-process coverage {ref.coverage[0]:.3f} at {ref.t_end_s:.0f} s")
    return r


def check(r: dict, rock_agreement: float, swept_iou: float, min_coverage: float | None = None) -> None:
    """The assertions of the module doc; ``min_coverage``: None = the scenario's coverage target."""
    c, (found, swept, false_mines), (ref_found, ref_swept, ref_false) = r["contacts"], r["mines"], r["ref_mines"]
    assert r["coverage"] >= (r["cfg"].coverage_target if min_coverage is None else min_coverage)
    assert c["rock"] > 0 and c["mine"] > 0 and c["rover"] > 0, c
    # mines: every true mine a detector swept over is in the map, no mine cell away from a true mine,
    # in both maps; the ones both runs swept over are found by both
    assert found[swept].all() and ref_found[ref_swept].all() and false_mines == ref_false == 0
    assert (found & ref_found)[swept & ref_swept].all() and found.sum() >= 2
    assert r["rock_on_truth"] >= ROCK_ON_TRUTH and r["ref_rock_on_truth"] >= ROCK_ON_TRUTH, (r["rock_on_truth"], r["ref_rock_on_truth"])
    assert r["rock_w_in_ref"] >= rock_agreement and r["rock_ref_in_w"] >= rock_agreement
    assert r["swept_iou"] >= swept_iou


def test_explore_over_the_wire_matches_the_in_process_run(tmp_path):
    # mission ~170 s fleet time = ~45 s wall at FACTOR 4; the wait is generous for a loaded machine
    check(run_over_the_wire(tmp_path, SCEN, FACTOR, 240.0), ROCK_AGREEMENT, SWEPT_IOU)
