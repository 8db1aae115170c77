"""The multi-host runs of issue 14 in the netns test bed (tests/netns.py), ending with one JSON line.

Three sites (rovers, gcs, watch), one router each, meshed and secured; 3 sim rovers, `gcs run`, a
status probe and `gcs map watch`, all in real time (time factor 1):

1. loopback: every site in one namespace on 127.0.0.1 (no delay, no loss): the baseline;
2. the bed: the rover site's links through a relay adding 50 +- 10 ms each way, nftables dropping
   5 % of its packets each way: formation RMS against (1) over the same window; then, loss off,
   the rover link cut for 6 s (stop, loss reported, resume, map kept), the operators' link cut for
   6 s (the watcher's map complete again after the repair), the rover site's router SIGKILLed and
   restarted;
3. with ``--compare-lease``: the cut again with zenoh's default 10 s lease instead of 1.5 s.

Formation RMS: the followers' distances to their slots as `gcs run` computes them (fleet status
``formation.error``, 5 Hz at the watcher), over ``--seconds`` after ``--settle-s``. Needs root.

    python bench/multihost.py [--seconds 30] [--cuts 6 12] [--compare-lease]   (~3 min; ~5 with both)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests import netns  # noqa: E402


def _rms(errors) -> float | None:
    return round(float(np.sqrt(np.mean(np.square(errors)))), 4) if errors else None


def _run(tmp: Path, name: str, a, *, loopback=False, delay=None, loss=0, lease_ms=netns.LEASE_MS, faults=True) -> dict:
    d = tmp / name
    d.mkdir()
    with ExitStack() as stack:
        bed, procs, secrets = netns.bed_with_secrets(stack, d)
        mesh = netns.Mesh(bed, procs, secrets, d, delay=delay, loopback=loopback, lease_ms=lease_ms)
        t_start = time.monotonic()
        mesh.start()
        mesh.wait_formation(90, "the fleet in formation")
        out = {"bringup_s": round(time.monotonic() - t_start, 2)}
        if loss:
            bed.loss("rovers", loss)
        time.sleep(a.settle_s)  # the measurement window, not a wait for an outcome
        t0 = time.monotonic()
        time.sleep(a.seconds)
        errs = mesh.follower_errors(t0, time.monotonic())
        out |= {"formation_rms": _rms(errs), "formation_max": max(errs) if errs else None, "samples": len(errs)}
        if loss:
            out["packets_dropped"] = bed.loss_counters("rovers")
            bed.clear_loss("rovers")
        for cut_s in (a.cuts if faults else ()):
            out[f"cut_{cut_s:g}s"] = _cut(mesh, cut_s)
        if faults and not loopback and lease_ms:
            out["watch_cut"] = {k: round(v, 2) for k, v in mesh.cut_watcher(6.0).items()}
            out["router_kill"] = {k: round(v, 2) for k, v in mesh.kill_router("rovers").items()}
        return out


def _cut(mesh, cut_s: float) -> dict:
    """The rover link cut for ``cut_s`` (Mesh.cut_and_repair), plus the map cells lost at the watcher."""
    cut = mesh.cut_and_repair(cut_s)
    cells, watched = cut.pop("cells_at_cut"), None
    for _ in range(50):
        watched = netns.load_cells(mesh.map_dump)
        if watched is not None:
            break
        time.sleep(0.2)
    out = {k: round(v, 3) if isinstance(v, float) else v for k, v in cut.items()}
    out["cells_at_cut"] = int(sum(c.sum() for c in cells.values())) if cells else None
    out["cells_lost_at_watcher"] = (None if cells is None or watched is None else
                                    int(sum((cells[k] & ~watched[k]).sum() for k in cells)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0, help="formation RMS window per run")
    p.add_argument("--settle-s", type=float, default=5.0)
    p.add_argument("--cuts", type=float, nargs="+", default=[6.0], help="rover link cuts (s) in each bed run")
    p.add_argument("--compare-lease", action="store_true", help="also cut the link with zenoh's default lease")
    a = p.parse_args(argv)
    reason = netns.skip_reason() or netns.ensure_nft()
    if reason:
        print(json.dumps({"bench": "multihost", "skipped": reason}))
        return 0
    with TemporaryDirectory(prefix="multihost-") as tmp:
        tmp = Path(tmp)
        base = _run(tmp, "loopback", a, loopback=True, faults=False)
        print("loopback", json.dumps(base), file=sys.stderr, flush=True)
        bed = _run(tmp, "bed", a, delay=(50, 10), loss=5)
        print("bed", json.dumps(bed), file=sys.stderr, flush=True)
        res = {"bench": "multihost", "seconds": a.seconds, "loopback": base, "delay_50_10_loss_5": bed,
               "rms_ratio": (round(bed["formation_rms"] / base["formation_rms"], 2)
                             if bed["formation_rms"] and base["formation_rms"] else None)}
        if a.compare_lease:
            a.seconds = 1.0
            res["default_lease"] = _run(tmp, "lease", a, delay=(50, 10), lease_ms=None)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
