"""Benchmark: the per-frame cost of MAVLink 2 signing, against unsigned frames in the same run.

    .venv/bin/python bench/mavlink_signing.py [--quick]

Per frame, best of several rounds of N frames each:

* encode the per-tick setpoint (SET_POSITION_TARGET_LOCAL_NED) with ``MavCodec.setpoint``:
  unsigned and signed, fast path (struct + hashlib) and pymavlink path (``msg.pack`` with
  ``mav.signing``, which is what the codec does with the fast path off);
* decode the per-tick GLOBAL_POSITION_INT, one frame per datagram, with ``MavCodec.feed``:
  unsigned and signed (signature, replay check), fast path and pymavlink path, and pymavlink's
  own parser with the key set (``MAVLink.parse_buffer``: its signature and timestamp checks);
* the signature alone: ``Signing.signature`` and ``Signing.check`` on a ready frame;
* one tick's positions at the ground station: 1000 rovers, one frame each into its own codec
  (``fleet_tick_1000_*``, per frame; x 1000 = ms per tick).

Each signed frame carries a new timestamp, as on the wire (replays would be dropped). The
rounds of all cases alternate, so load from elsewhere hits them alike; best round of each.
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


def interleaved(cases: dict, n: int, rounds: int) -> dict:
    """Best us per frame of each case: ``cases[name]() -> run(n)``, a fresh runner per round. The
    rounds of all cases alternate (A B C A B C ...), so a burst of load from elsewhere hits every
    case alike and the best round of each is compared with the best round of the others."""
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(rounds):
        for name, make in cases.items():
            run = make()
            t = time.perf_counter()
            run(n)
            best[name] = min(best[name], time.perf_counter() - t)
    return {k: v / n * 1e6 for k, v in best.items()}


def _encoder(fast: bool, sign: bool):
    def make():
        c = MavCodec(system_id=255, component_id=190, fast_path=fast,
                     signing=Signing(KEY, timestamp=T0) if sign else None)

        def run(k):
            sp = c.setpoint
            for i in range(k):
                sp(target_system=2, forward_m_s=1.5, yaw_rate_rad_s=0.1, time_boot_ms=i)
        return run
    return make


def _gpi_frames(n: int, signed: bool) -> list[bytes]:
    rover = MavCodec(system_id=2, component_id=1, signing=Signing(KEY, timestamp=T0) if signed else None)
    return [rover.global_position_int(time_boot_ms=i, lat_deg=47.0 + i * 1e-7, lon_deg=8.0, alt_m=400.0,
                                      relative_alt_m=0.0, vn_m_s=1.0, ve_m_s=0.5, vd_m_s=0.0, heading_rad=1.0)
            for i in range(n)]


def _decoder(frames, fast: bool, sign: bool):
    def make():  # a new codec per round: the same timestamps again are no replays to it
        c = MavCodec(system_id=255, component_id=190, datagrams=True, fast_path=fast,
                     signing=Signing(KEY, timestamp=T0) if sign else None)

        def run(k):
            feed = c.feed
            for f in frames[:k]:
                feed(f)
            assert c.counters.events == k, c.counters
        return run
    return make


def _parser(frames, sign: bool):
    def make():  # pymavlink's own parser; with the key: its signature and timestamp checks
        mav = _d.MAVLink(None, 255, 190)
        if sign:
            mav.signing.secret_key, mav.signing.timestamp = KEY, T0

        def run(k):
            parse = mav.parse_buffer
            for f in frames[:k]:
                parse(f)
        return run
    return make


def _signature(n: int):
    frame = _gpi_frames(1, False)[0]
    body = bytes([frame[0], frame[1], 1]) + frame[3:]  # header with the signed flag (CRC not redone: timing only)
    signed = _gpi_frames(n, True)

    def block():
        sg = Signing(KEY, timestamp=T0)
        return lambda k: [sg.signature(body) for _ in range(k)]

    def check():
        v = Signing(KEY, timestamp=T0)

        def run(k):
            for f in signed[:k]:
                v.check(f, 2, 1, 33)
        return run
    return {"signature_block": block, "signature_check": check}


def _fleet(n_rovers: int, sign: bool):
    """One tick's positions at the ground station: a GLOBAL_POSITION_INT from each of ``n_rovers``
    rovers (sysids 1..250 in four Zenoh fleets), each into its own link's codec, one Signing shared
    by all (per-link stream spaces), as gcs.station sets them up. Per frame, like the others."""
    rovers = [MavCodec(system_id=1 + i % 250, component_id=1, signing=Signing(KEY, timestamp=T0) if sign else None)
              for i in range(n_rovers)]
    frames = [[r.global_position_int(time_boot_ms=t, lat_deg=47.0, lon_deg=8.0, alt_m=400.0, relative_alt_m=0.0,
                                     vn_m_s=1.0, ve_m_s=0.5, vd_m_s=0.0, heading_rad=1.0) for r in rovers]
              for t in range(60)]
    state = {"round": 0}

    def make():
        t = state["round"] % len(frames)
        state["round"] += 1
        if t == 0:
            sg = Signing(KEY, timestamp=T0) if sign else None
            state["codecs"] = [MavCodec(system_id=255, component_id=190, datagrams=True, signing=sg, signing_space=i)
                               for i in range(n_rovers)]
        codecs, tick = state["codecs"], frames[t]

        def run(k):
            for c, f in zip(codecs[:k], tick[:k]):
                c.feed(f)
        return run
    return make


def cases(n: int) -> dict:
    plain, signed = _gpi_frames(n, False), _gpi_frames(n, True)
    out = {}
    for fast, path in ((True, "fast"), (False, "pymavlink")):
        out[f"encode_unsigned_{path}"] = _encoder(fast, False)
        out[f"encode_signed_{path}"] = _encoder(fast, True)
    for fast, path in ((True, "fast"), (False, "pymavlink")):
        out[f"decode_unsigned_{path}"] = _decoder(plain, fast, False)
        out[f"decode_signed_{path}"] = _decoder(signed, fast, True)
    out["decode_unsigned_pymavlink_parser"] = _parser(plain, False)
    out["decode_signed_pymavlink_parser"] = _parser(signed, True)
    return out | _signature(n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames and rounds")
    a = ap.parse_args()
    n, rounds = (2000, 3) if a.quick else (5000, 25)
    res = interleaved(cases(n), n, rounds)
    res |= interleaved({"fleet_tick_1000_unsigned": _fleet(1000, False), "fleet_tick_1000_signed": _fleet(1000, True)},
                       1000, 2 * rounds)
    print(f"MAVLink 2 signing, us per frame (best of {rounds} x {n}):")
    for k, v in res.items():
        print(f"  {k:36s} {v:8.2f}")
    res["encode_signed_over_unsigned_fast"] = res["encode_signed_fast"] / res["encode_unsigned_fast"]
    res["decode_signed_over_unsigned_fast"] = res["decode_signed_fast"] / res["decode_unsigned_fast"]
    res["decode_signed_pymavlink_parser_over_fast"] = res["decode_signed_pymavlink_parser"] / res["decode_signed_fast"]
    res["encode_signed_pymavlink_over_fast"] = res["encode_signed_pymavlink"] / res["encode_signed_fast"]
    res["fleet_tick_1000_signed_extra_ms"] = (res["fleet_tick_1000_signed"] - res["fleet_tick_1000_unsigned"]) * 1000 / 1000
    print(f"  signed / unsigned, fast path: encode x{res['encode_signed_over_unsigned_fast']:.2f}, "
          f"decode x{res['decode_signed_over_unsigned_fast']:.2f}; pymavlink's parser (signed) is "
          f"x{res['decode_signed_pymavlink_parser_over_fast']:.1f} our signed fast decode; 1000 rovers' positions "
          f"per tick: {res['fleet_tick_1000_unsigned']:.2f} ms unsigned, {res['fleet_tick_1000_signed']:.2f} ms signed")
    print(json.dumps({"bench": "mavlink_signing", "frames": n, "rounds": rounds}
                     | {k: round(v, 3) for k, v in res.items()}))


if __name__ == "__main__":
    main()
