"""The GCS hot path's codec work per tick at fleet scale, batched vs one by one, in the
same run: decoding one tick's inbox (one GLOBAL_POSITION_INT sample per rover, as
`gcs run` takes it from Zenoh) and building one tick's setpoints.

    python bench/codec_batch.py                 # 1000 rovers, 30 rounds each, interleaved
    python bench/codec_batch.py --rovers 250 --signed

Baselines: ``MavCodec.feed`` per sample (the struct fast path) and through pymavlink
(``fast_path=False``); ``MavCodec.setpoint`` per rover. Batched:
``protocols.codec.batch.feed_many`` and ``pack_setpoints``. CPU time
(``time.process_time``), median per round. Unsigned runs also apply one tick's positions
in batches of 1000, 100 and 20 (Station.feed_batch + flush): the fixed cost per batch that
`gcs run` now coalesces (FLUSH_S). Prints one JSON line with the ratios.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from protocols import profile as P
from protocols.codec import MavCodec, Signing
from protocols.codec.batch import feed_many, pack_setpoints

KEY = bytes(range(1, 33))


def inbox(n: int, signing: Signing | None) -> list[bytes]:
    rng = np.random.default_rng(1)
    out = []
    for i in range(n):
        r = MavCodec(system_id=i % 250 + 1, component_id=P.AUTOPILOT_COMPONENT_ID, signing=signing)
        out.append(r.global_position_int(time_boot_ms=1000 + i, lat_deg=47.39 + rng.uniform(0, 1e-3),
                                         lon_deg=8.54 + rng.uniform(0, 1e-3), alt_m=400.0, relative_alt_m=0.0,
                                         vn_m_s=rng.uniform(-3, 3), ve_m_s=rng.uniform(-3, 3), vd_m_s=0.0,
                                         heading_rad=rng.uniform(0, 6.28)))
    return out


def station_codecs(n: int, fast: bool, signed: bool) -> list[MavCodec]:
    sg = Signing(KEY, timestamp=1) if signed else None
    return [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=True, fast_path=fast,
                     signing=sg, signing_space=i) for i in range(n)]


def measure(n: int, rounds: int, signed: bool) -> dict:
    links = list(range(n))
    fwd = np.random.default_rng(2).uniform(-5, 5, n)
    yr = np.random.default_rng(3).uniform(-1, 1, n)
    targets = [i % 250 + 1 for i in range(n)]
    cases = {
        "decode_pymavlink": (False, lambda cs, d: [cs[i].feed(x) for i, x in zip(links, d)]),
        "decode_per_frame": (True, lambda cs, d: [cs[i].feed(x) for i, x in zip(links, d)]),
        "decode_batch": (True, lambda cs, d: feed_many(cs, links, d)),
        "encode_per_rover": (True, lambda cs, d: [c.setpoint(target_system=t, forward_m_s=float(f),
                                                             yaw_rate_rad_s=float(y), time_boot_ms=7)
                                                  for c, t, f, y in zip(cs, targets, fwd, yr)]),
        "encode_batch": (True, lambda cs, d: pack_setpoints(cs, targets, fwd, yr, 7)),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    signer = Signing(KEY, timestamp=10) if signed else None
    for _ in range(rounds):
        data = inbox(n, signer)  # fresh frames each round: signed ones are not replays
        for name, (fast, fn) in cases.items():  # interleaved: the same machine load for all
            cs = station_codecs(n, fast, signed)
            t0 = time.process_time()
            fn(cs, data)
            times[name].append(time.process_time() - t0)
    us = {k: round(1e6 * float(np.median(v)) / n, 3) for k, v in times.items()}
    return {"us_per_rover": us,
            "ratio_decode_batch_over_per_frame": round(us["decode_batch"] / us["decode_per_frame"], 3),
            "ratio_decode_batch_over_pymavlink": round(us["decode_batch"] / us["decode_pymavlink"], 3),
            "ratio_encode_batch_over_per_rover": round(us["encode_batch"] / us["encode_per_rover"], 3)}


def batch_sizes(n: int, rounds: int, sizes=(1000, 100, 20)) -> dict:
    """CPU ms to decode and apply one tick's n positions (Station.feed_batch + flush, the
    1000-rover station of bench/status_cost.py) in batches of k: the fixed cost per batch."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from status_cost import make_station

    st = make_station(n)
    data, links = inbox(n, None), list(range(n))
    times: dict[int, list[float]] = {k: [] for k in sizes}
    for r in range(rounds):
        for k in sizes:
            now = 100.0 + 0.1 * (r * len(sizes) + sizes.index(k))  # every fix a new one for the gate
            t0 = time.process_time()
            for a in range(0, n, k):
                st.feed_batch(links[a:a + k], data[a:a + k], now)
                st.flush()
            times[k].append(time.process_time() - t0)
    ms = {str(k): round(1e3 * float(np.median(v)), 2) for k, v in times.items()}
    return {"apply_ms_by_batch_size": ms,
            "ratio_batches_of_20_over_one": round(ms["20"] / ms[str(sizes[0])], 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rovers", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--signed", action="store_true", help="MAVLink 2 signing on every link")
    a = ap.parse_args()
    res = measure(a.rovers, a.rounds, a.signed)
    if not a.signed:
        res |= batch_sizes(a.rovers, max(3, a.rounds // 3))
    print(json.dumps({"bench": "codec_batch", "rovers": a.rovers, "rounds": a.rounds, "signed": a.signed, **res}))


if __name__ == "__main__":
    main()
