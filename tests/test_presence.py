"""fleetbase.presence: one liveliness subscriber per fleet gives every ZenohRoverLink the presence
events its own subscriber gave, without a zenoh-python callback thread per link."""

from __future__ import annotations

import os
import time

import pytest

from fleetbase.links import ZenohRoverLink
from fleetbase.ports import free_port
from fleetbase.presence import Presences
from fleetbase.urls import ZenohUrl
from protocols import keys
from tests.helpers import wait_for

FLEET = "pf"


@pytest.fixture(scope="module")
def pair():
    """Two peer sessions on loopback: ``gcs`` holds the links, ``rovers`` the tokens."""
    from fleetbase.zenoh_session import open_zenoh

    ep = f"tcp/127.0.0.1:{free_port()}"
    gcs = open_zenoh("peer", listen=[ep])
    rovers = open_zenoh("peer", connect=[ep])
    wait_for(lambda: list(gcs.info.peers_zid()), 20, "the two sessions connected")
    yield gcs, rovers
    rovers.close()
    gcs.close()


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _run(gcs, rovers, shared: bool):
    """Links of sysids 1, 2, 2 (two links of one rover), 5 and one of another fleet; tokens 1-4 there
    first, then 5 appears and 1 goes. Returns (each link's presence events, presences, threads added)."""
    lv = rovers.liveliness()
    tokens = {s: lv.declare_token(keys.alive(FLEET, s)) for s in (1, 2, 3, 4)}
    other = lv.declare_token(keys.alive(FLEET + "x", 1))
    before = _threads()
    presences = Presences(gcs)
    links = [ZenohRoverLink(ZenohUrl(f, s), gcs) for f, s in
             [(FLEET, 1), (FLEET, 2), (FLEET, 2), (FLEET, 5), (FLEET + "y", 1)]]
    events: list[list[bool]] = [[] for _ in links]
    try:
        for link, ev in zip(links, events):
            link.on_presence = lambda present, rx, _ev=ev: _ev.append(present)
            if shared:
                link.presence = presences.of(link.url.fleet)
            link.start(None)
        presences.start()
        added = _threads() - before
        try:
            wait_for(lambda: events[:3] == [[True]] * 3, 20, "the tokens already there")
        except AssertionError as exc:
            raise AssertionError(f"{exc}: {events}") from None
        tokens[5] = lv.declare_token(keys.alive(FLEET, 5))
        wait_for(lambda: events[3] == [True], 20, "rover 5's token")
        tokens.pop(1).undeclare()
        wait_for(lambda: events[0] == [True, False], 20, "rover 1's token gone")
        time.sleep(0.2)  # nothing else may come (a wrong fan-out would deliver it to the others too)
        return events, [link.present for link in links], presences, added
    finally:
        for link in links:
            link.close()
        presences.close()
        for t in [*tokens.values(), other]:
            t.undeclare()


def test_one_subscriber_per_fleet_gives_the_links_their_own_events(pair):
    gcs, rovers = pair
    own_events, own_present, _, own_added = _run(gcs, rovers, shared=False)
    events, present, presences, added = _run(gcs, rovers, shared=True)
    assert events == own_events == [[True, False], [True], [True], [True], []]
    assert present == own_present == [False, True, True, True, None]
    hub = presences.hubs[FLEET]
    assert len(hub) == 4 and hub.counts["other_rover"] >= 2  # tokens 3 and 4 (and 1 of the other fleet: not ours)
    # the point of it: one callback thread per fleet (2 here), not one per link (5)
    assert added <= 2 < own_added, (added, own_added)


def test_add_after_start_is_refused(pair):
    gcs, _ = pair
    presences = Presences(gcs)
    hub = presences.of(FLEET)
    presences.start()
    try:
        with pytest.raises(RuntimeError, match="after start"):
            hub.add(ZenohRoverLink(ZenohUrl(FLEET, 9), gcs))
    finally:
        presences.close()
