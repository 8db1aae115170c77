"""Cost and strength of the telemetry plausibility checks (gcs.fleet.plausibility).

    .venv/bin/python bench/telemetry_checks.py [--rovers 1000] [--batches 200]

1. Cost: ``Fleet.on_events`` for one batch of GLOBAL_POSITION_INT (one per rover, as
   `gcs run` applies them), checks on versus off in the same run (ratio).
2. Strength: a forger on one rover's link who knows the rule, every fix as far as
   both checks allow, for 60 s at 10 Hz: the speed at which it drags the accepted
   pose, against the module's bound and against what the same forger gets from the
   per-fix check alone (no anchor). The scenario's max speed is 10 m/s.

Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from gcs.fleet.core import Fleet, FleetParams, RoverSlot
from gcs.fleet.plausibility import PlausibilityParams, PositionGate
from protocols.codec import GlobalPosition
from protocols.frames import WorldFrame

FRAME = WorldFrame(47.0, 8.0)


def _fleet(n: int, enabled: bool) -> Fleet:
    slots = [RoverSlot(f"r{i}", i % 250 + 1, f"zenoh://b{i // 250}/{i % 250 + 1}", f"b{i // 250}") for i in range(n)]
    return Fleet(slots, controller=None, path=None, ref_lead=0.0, v_d=0.0, limit=None, frame=FRAME,
                 params=FleetParams(), plausibility=PlausibilityParams(enabled=enabled))


def _batches(fleet: Fleet, count: int, rng) -> list[list]:
    n = fleet.n
    x0, y0 = rng.uniform(-500, 500, n), rng.uniform(-500, 500, n)
    out = []
    for b in range(count):
        x, y = x0 + 0.5 * b, y0  # 5 m/s east at 10 Hz
        lat, lon, yaw = FRAME.world_to_global(x, y, np.zeros(n))
        evs = [GlobalPosition(s.sysid, 1, 100 * b, float(lat[i]), float(lon[i]), 0.0, 0.0, 5.0, 0.0, 0.0,
                              float(yaw[i])) for i, s in enumerate(fleet.slots)]
        out.append([(i, ev, 0.1 * b) for i, ev in enumerate(evs)])
    return out


def cost(n: int, batches: int, repeats: int = 5) -> dict:
    """Median ms per batch, checks off and on interleaved."""
    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(repeats):
        for enabled in (False, True):
            f = _fleet(n, enabled)
            bs = _batches(f, batches, np.random.default_rng(1))
            t0 = time.perf_counter()
            for b in bs:
                f.on_events(b)
            times[enabled].append((time.perf_counter() - t0) / batches * 1e3)
            assert f.checks.gate.rejected_total().sum() == 0
    res = {k: float(np.median(v)) for k, v in times.items()}
    return {"rovers": n, "batch_ms_checks_off": round(res[False], 3), "batch_ms_checks_on": round(res[True], 3),
            "ratio_on_off": round(res[True] / res[False], 3)}


def drag(params: PlausibilityParams, seconds: float = 60.0, anchor: bool = True) -> float:
    """The forger who knows the rule: each fix as far east as both checks allow (0.999 of it)."""
    g = PositionGate(1, params if anchor else PlausibilityParams(**{**params.__dict__, "anchor_s": 1e-9}))
    g.commit([0], [0.0], [0.0], [0.0])
    t = 0.0
    while t < seconds:
        t += 0.1
        x = min(g.last_x[0] + 0.999 * float(params.allowance_m(t - g.last_t[0])),
                g.anchor_x[0] + 0.999 * float(params.allowance_m(t - g.anchor_t[0])))
        if g.check([0], [x], [0.0], [t])[0]:
            g.commit([0], [x], [0.0], [t])
    return float(g.last_x[0] / t)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rovers", type=int, default=1000)
    ap.add_argument("--batches", type=int, default=200)
    a = ap.parse_args(argv)
    p = PlausibilityParams()
    out = cost(a.rovers, a.batches)
    out |= {"max_speed_m_s": p.max_speed_m_s, "drag_m_s_with_anchor": round(drag(p), 2),
            "drag_bound_m_s": round(p.drag_bound_m_s(), 2), "drag_m_s_per_fix_check_only": round(drag(p, anchor=False), 2)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
