"""Benchmark: the per-frame cost of MAVLink 2 signing, against unsigned frames in the same run.

    .venv/bin/python bench/mavlink_signing.py [--quick]

Per frame, best of several rounds of N frames each:

* encode the per-tick setpoint (SET_POSITION_TARGET_LOCAL_NED) with ``MavCodec.setpoint``:
  unsigned and signed, fast path (struct + hashlib) and pymavlink path (``msg.pack`` with
  ``mav.signing``, which is what the codec does with the fast path off);
* decode the per-tick GLOBAL_POSITION_INT, one frame per datagram, with ``MavCodec.feed``:
  unsigned and signed (signature, replay check), fast path and pymavlink path, and pymavlink's
  own parser with the key set (``MAVLink.parse_buffer``: its signature and timestamp checks);
* the signature alone: ``Signing.signature`` and ``Signing.check`` on a ready frame.

Each signed frame carries a new timestamp, as on the wire (replays would be dropped).
Prints a table, then one JSON line (microseconds per frame, and signed / unsigned ratios).
"""

from __future__ import annotations

import argparse
import json
import time

from protocols import profile as P
from protocols.codec import MavCodec, Signing
from protocols.mavlink import fleet_v20 as _d

KEY = bytes(range(1, 33))
T0 = 40_000_000_000_000  # a timestamp in 2027 (10 us units since 2015)


def best_us(fn, n: int, rounds: int) -> float:
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - t)
    return best / n * 1e6


def encoders(n: int, rounds: int) -> dict:
    out = {}
    for name, fast, sign in (("encode_unsigned_fast", True, False), ("encode_signed_fast", True, True),
                             ("encode_unsigned_pymavlink", False, False), ("encode_signed_pymavlink", False, True)):
        c = MavCodec(system_id=255, component_id=190, fast_path=fast,
                     signing=Signing(KEY, timestamp=T0) if sign else None)

        def run(k, c=c):
            sp = c.setpoint
            for i in range(k):
                sp(target_system=2, forward_m_s=1.5, yaw_rate_rad_s=0.1, time_boot_ms=i)

        out[name] = best_us(run, n, rounds)
    return out


def _gpi_frames(n: int, signed: bool) -> list[bytes]:
    rover = MavCodec(system_id=2, component_id=1, signing=Signing(KEY, timestamp=T0) if signed else None)
    return [rover.global_position_int(time_boot_ms=i, lat_deg=47.0 + i * 1e-7, lon_deg=8.0, alt_m=400.0,
                                      relative_alt_m=0.0, vn_m_s=1.0, ve_m_s=0.5, vd_m_s=0.0, heading_rad=1.0)
            for i in range(n)]


def decoders(n: int, rounds: int) -> dict:
    out = {}
    plain, signed = _gpi_frames(n, False), _gpi_frames(n, True)
    for name, fast, sign in (("decode_unsigned_fast", True, False), ("decode_signed_fast", True, True),
                             ("decode_unsigned_pymavlink", False, False), ("decode_signed_pymavlink", False, True)):
        frames = signed if sign else plain
        best = float("inf")
        for _ in range(rounds):  # a new codec per round: the same timestamps again are not replays to it
            c = MavCodec(system_id=255, component_id=190, datagrams=True, fast_path=fast,
                         signing=Signing(KEY, timestamp=T0) if sign else None)
            feed = c.feed
            t = time.perf_counter()
            for f in frames:
                feed(f)
            best = min(best, time.perf_counter() - t)
            assert c.counters.events == n, c.counters
        out[name] = best / n * 1e6
    best = float("inf")
    for _ in range(rounds):  # pymavlink's own parser with the key: signature + its timestamp bookkeeping
        mav = _d.MAVLink(None, 255, 190)
        mav.signing.secret_key, mav.signing.timestamp = KEY, T0
        parse = mav.parse_buffer
        t = time.perf_counter()
        for f in signed:
            parse(f)
        best = min(best, time.perf_counter() - t)
        assert mav.signing.goodsig_count == n
    out["decode_signed_pymavlink_parser"] = best / n * 1e6
    best = float("inf")
    for _ in range(rounds):
        mav = _d.MAVLink(None, 255, 190)
        parse = mav.parse_buffer
        t = time.perf_counter()
        for f in plain:
            parse(f)
        best = min(best, time.perf_counter() - t)
    out["decode_unsigned_pymavlink_parser"] = best / n * 1e6
    return out


def signature_only(n: int, rounds: int) -> dict:
    frame = _gpi_frames(1, False)[0]
    body = bytes([frame[0], frame[1], 1]) + frame[3:]  # header with the signed flag (CRC not redone: timing only)
    sg = Signing(KEY, timestamp=T0)
    sig_us = best_us(lambda k: [sg.signature(body) for _ in range(k)], n, rounds)
    signed = _gpi_frames(n, True)

    def check(k):
        v = Signing(KEY, timestamp=T0)
        for f in signed[:k]:
            v.check(f, 2, 1, 33)

    return {"signature_block_us": sig_us, "signature_check_us": best_us(check, n, rounds)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames and rounds")
    a = ap.parse_args()
    n, rounds = (2000, 3) if a.quick else (20000, 7)
    res = encoders(n, rounds) | decoders(n, rounds) | signature_only(n, rounds)
    print(f"MAVLink 2 signing, us per frame (best of {rounds} x {n}):")
    for k, v in res.items():
        print(f"  {k:36s} {v:8.2f}")
    res["encode_signed_over_unsigned_fast"] = res["encode_signed_fast"] / res["encode_unsigned_fast"]
    res["decode_signed_over_unsigned_fast"] = res["decode_signed_fast"] / res["decode_unsigned_fast"]
    res["decode_signed_pymavlink_parser_over_fast"] = res["decode_signed_pymavlink_parser"] / res["decode_signed_fast"]
    res["encode_signed_pymavlink_over_fast"] = res["encode_signed_pymavlink"] / res["encode_signed_fast"]
    print(f"  signed / unsigned, fast path: encode x{res['encode_signed_over_unsigned_fast']:.2f}, "
          f"decode x{res['decode_signed_over_unsigned_fast']:.2f}; pymavlink's parser (signed) is "
          f"x{res['decode_signed_pymavlink_parser_over_fast']:.1f} our signed fast decode")
    print(json.dumps({"bench": "mavlink_signing", "frames": n, "rounds": rounds}
                     | {k: round(v, 3) for k, v in res.items()}))


if __name__ == "__main__":
    main()
