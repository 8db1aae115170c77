"""Start-up cost of `gcs run` at scale: loading the bench's scenario (a leader and N-1 followers on a
grid, bench/fleet_scale.py; the speed plan is computed there) and building the fleet core.

    python bench/startup_cost.py --sizes 1000,5000
    cd /tmp && /work/main/.venv/bin/python /work/wt/<you>/bench/startup_cost.py --sizes 1000,5000
        # the same from another checkout (its `gcs` package), for the ratio in the same run

Per size: process CPU seconds of load_scenario (speed plan included) and of fleet_from_scenario,
best of --repeat. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/fleet_scale.py's scenario generator

import fleet_scale  # noqa: E402


def measure(n: int, work: Path, repeat: int) -> dict:
    import gcs
    from gcs.fleet.core import FleetParams, RoverSlot, fleet_from_scenario
    from gcs.scenario import load_scenario
    from protocols.frames import WorldFrame

    path = work / f"scenario-{n}.toml"
    path.write_text(fleet_scale.scenario_toml(fleet_scale.formation(n)))
    load_s, build_s = [], []
    for _ in range(repeat):
        t0 = time.process_time()
        sc = load_scenario(path)
        t1 = time.process_time()
        slots = [RoverSlot(name, i % 250 + 1, f"zenoh://b{i // 250}/{i % 250 + 1}", f"b{i // 250}")
                 for i, name in enumerate(sc.names)]
        fleet_from_scenario(sc, slots, frame=WorldFrame(47.0, 8.0), params=FleetParams())
        t2 = time.process_time()
        load_s.append(t1 - t0)
        build_s.append(t2 - t1)
    return {"rovers": n, "load_scenario_cpu_s": round(min(load_s), 3), "fleet_build_cpu_s": round(min(build_s), 3),
            "gcs": str(Path(gcs.__file__).resolve().parents[1])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="1000,5000")
    p.add_argument("--repeat", type=int, default=2)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="startup-cost-") as tmp:
        results = [measure(int(n), Path(tmp), a.repeat) for n in a.sizes.split(",")]
    for r in results:
        print(f"{r['rovers']:>6} rovers: load_scenario {r['load_scenario_cpu_s']:.3f} s CPU, fleet build "
              f"{r['fleet_build_cpu_s']:.3f} s CPU ({r['gcs']})", file=sys.stderr)
    print(json.dumps({"results": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
