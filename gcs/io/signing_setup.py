"""`gcs signing setup`'s I/O: give one vehicle a MAVLink 2 signing key with
SETUP_SIGNING (message 256), then check that it signs with it.

    wait for the vehicle's HEARTBEAT (sysid N) on the link
    -> SETUP_SIGNING(target N, key, initial_timestamp = now) a few times
    -> wait for a HEARTBEAT of N signed with the key (a codec that requires it)

The key travels in clear in SETUP_SIGNING: only over a link the operator trusts
(USB, a cable, the vehicle's first serial port); see the command's help.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass

from fleetbase.links import open_link
from fleetbase.urls import Endpoint
from protocols import profile as P
from protocols.codec import Heartbeat, MavCodec, Signing
from protocols.codec.signing import timestamp_at

log = logging.getLogger("gcs.signing")


@dataclass(frozen=True)
class SetupResult:
    ok: bool
    message: str
    heartbeats_before: int = 0
    signed_heartbeats: int = 0


def setup_signing(url: Endpoint, sysid: int, key: bytes, *, timeout_s: float = 15.0, copies: int = 3,
                  stop: threading.Event | None = None) -> SetupResult:
    """Set ``key`` on vehicle ``sysid`` reached at ``url``; True once it is heard signing with it."""
    stop = stop or threading.Event()
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    link = open_link(url, expect_sysid=sysid)
    plain = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=url.datagrams)
    signing = Signing(key)
    signed = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=url.datagrams,
                      signing=signing)
    deadline = time.monotonic() + timeout_s
    before = after = 0
    sent = False
    try:
        link.start(lambda data, rx: inbox.put(data))
        next_hb = 0.0
        while time.monotonic() < deadline and not stop.is_set():
            now = time.monotonic()
            if now >= next_hb:  # a GCS heartbeat, so links that answer only a known peer (udp) hear us
                link.send(plain.gcs_heartbeat())
                next_hb = now + 1.0
            try:
                data = inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            if any(isinstance(e, Heartbeat) and e.sysid == sysid for e in plain.feed(data)):
                before += 1
            if not sent and before:
                signing.advance(time.time())
                frame = plain.setup_signing(target_system=sysid, secret_key=key,
                                            initial_timestamp=timestamp_at(time.time()))
                for _ in range(copies):
                    link.send(frame)
                sent = True
                log.info("sent SETUP_SIGNING to sysid %d on %s", sysid, url)
            if sent and any(isinstance(e, Heartbeat) and e.sysid == sysid for e in signed.feed(data)):
                after += 1
                return SetupResult(True, f"sysid {sysid} on {url}: signing key set; its frames are signed with it",
                                   before, after)
    finally:
        link.close()
    if not before:
        return SetupResult(False, f"sysid {sysid} on {url}: no HEARTBEAT within {timeout_s:g} s", before, after)
    return SetupResult(False, f"sysid {sysid} on {url}: SETUP_SIGNING sent, but no HEARTBEAT signed with the key "
                              f"within {timeout_s:g} s (counters {signed.counters_dict()})", before, after)
