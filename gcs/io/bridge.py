"""MAVLink vehicle <-> Zenoh key space: the vehicle (UDP/TCP/serial) appears
as ``zenoh://<fleet>/<sysid>`` like a simulated rover.

    vehicle -> whole frames -> put (BLOCK) on fleet/F/rover/N/mavlink/up
    fleet/F/rover/N/mavlink/down -> bytes -> vehicle
    liveliness token fleet/F/rover/N/alive while the bridge runs

Frames from the vehicle are split (``FrameSplitter``) so every sample holds
whole frames, as the key space requires. Only frames whose source system is N
go up; others are counted. Down, only frames addressed to N (target_system N,
or 0 = broadcast, which on N's key means N alone) reach the vehicle; frames
for other systems are dropped and counted (``other_target``). Frames are
carried byte for byte, never re-encoded: a signed frame stays signed end to end.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from fleetbase.fence import Fence
from fleetbase.links import open_link
from fleetbase.urls import Endpoint
from fleetbase.zenoh_security import ZenohSecurity
from fleetbase.zenoh_session import open_zenoh
from protocols import keys
from protocols.codec.peer import target_system_of

from .tlog import FrameSplitter

log = logging.getLogger("gcs.bridge")


@dataclass(frozen=True)
class BridgeConfig:
    mavlink: Endpoint
    fleet: str
    sysid: int
    zenoh_mode: str = "client"
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_open_timeout_s: float = 10.0
    zenoh_security: ZenohSecurity | None = None  # None: plain tcp, no auth (the caller chose --insecure)


def _src_system(frame: bytes) -> int:
    return frame[5] if frame[0] == 0xFD else frame[3]


def from_vehicle(splitter: FrameSplitter, data: bytes, sysid: int) -> tuple[list[bytes], int]:
    """The whole frames of ``data`` (the splitter keeps a cut frame of a stream for the next
    call) whose source is vehicle ``sysid``, unchanged; and how many came from others."""
    frames = splitter.split(data)
    mine = [f for f in frames if _src_system(f) == sysid]
    return mine, len(frames) - len(mine)


def for_vehicle(sample: bytes, sysid: int) -> tuple[list[bytes], int]:
    """The whole frames of a down-key sample that vehicle ``sysid`` may act on (its own
    target_system, broadcast 0, or no target), unchanged; and how many were for others."""
    frames = FrameSplitter(stream=False).split(sample)
    mine = [f for f in frames if target_system_of(f) in (None, 0, sysid)]
    return mine, len(frames) - len(mine)


def run_bridge(cfg: BridgeConfig, stop: threading.Event) -> dict:
    import zenoh

    counts = {"up_frames": 0, "down_samples": 0, "down_frames": 0, "other_source": 0, "other_target": 0,
              "skipped_bytes": 0, "fenced": 0}
    session = link = token = sub = None
    try:
        session = open_zenoh(cfg.zenoh_mode, cfg.zenoh_connect, cfg.zenoh_listen, cfg.zenoh_open_timeout_s, stop,
                             security=cfg.zenoh_security)
        pub = session.declare_publisher(keys.mavlink_up(cfg.fleet, cfg.sysid),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        link = open_link(cfg.mavlink, expect_sysid=cfg.sysid)  # udpin: locked to the vehicle's HEARTBEAT
        splitter = FrameSplitter(stream=not cfg.mavlink.datagrams)

        def up(data: bytes, _rx: float) -> None:  # on the link's reader thread only
            mine, other = from_vehicle(splitter, data, cfg.sysid)
            counts["skipped_bytes"] = splitter.skipped_bytes
            counts["other_source"] += other
            if mine:
                counts["up_frames"] += len(mine)
                pub.put(b"".join(mine))

        fence = Fence()  # a hot-standby GCS pair: only the newest epoch reaches the vehicle (fleetbase.fence)

        def down(sample) -> None:  # Zenoh thread; socket sends are thread-safe
            counts["down_samples"] += 1
            att = sample.attachment
            if not fence.accept(cfg.sysid, None if att is None else att.to_bytes()):
                counts["fenced"] += 1
                return
            frames, other = for_vehicle(sample.payload.to_bytes(), cfg.sysid)
            counts["other_target"] += other
            if frames:
                counts["down_frames"] += len(frames)
                link.send(b"".join(frames))

        sub = session.declare_subscriber(keys.mavlink_down(cfg.fleet, cfg.sysid), down)
        token = session.liveliness().declare_token(keys.alive(cfg.fleet, cfg.sysid))
        link.start(up)
        log.info("bridging %s <-> zenoh fleet %r sysid %d", cfg.mavlink, cfg.fleet, cfg.sysid)
        next_log = time.monotonic() + 10.0
        while not stop.wait(0.5):
            if time.monotonic() >= next_log:
                log.info("bridge: %s; link %s", counts, getattr(link, "state", ""))
                next_log += 10.0
        return counts
    finally:
        if link is not None:
            link.close()
        for d in (token, sub):
            if d is not None:
                d.undeclare()
        if session is not None:
            session.close()
        log.info("bridge stopped: %s", counts)
