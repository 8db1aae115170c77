"""Rover-host keys through a real router (fleetbase.zenoh_security's ACL): the credential of
rover host ``ha`` (rovers 1, 2) cannot put on host ``hb``'s up key (the router refuses it) nor on
a host down key (only the gcs role may), and a record it tags with ``hb``'s rover 3 on its own key
is dropped and counted by the GCS's host receiver. The same attacks against an --insecure router
succeed (so the secure checks can fail). Every negative result is bounded by a canary sent after
the attack."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from fleetbase.zenoh_fleet import HostVehicles, ZenohHostReceiver
from fleetbase.zenoh_security import ZenohSecurity, load_role
from fleetbase.zenoh_session import open_zenoh
from protocols import hostwire, keys
from tests.helpers import Processes, wait_for

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
FLEET = "hw"


@pytest.fixture(scope="module")
def secrets(tmp_path_factory):
    from gcs.io.secrets import init_secrets

    d = tmp_path_factory.mktemp("hostwire-secrets") / "secrets"
    init_secrets(d, [FLEET], {"ha": {FLEET: (1, 2)}, "hb": {FLEET: (3,)}})
    return d


@pytest.mark.parametrize("secure", [True, False], ids=["secure", "insecure"])
def test_a_rover_host_speaks_only_for_its_own_rovers(secure, secrets, tmp_path):
    ep = f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port()}"
    with ExitStack() as stack:
        procs = Processes(stack, tmp_path, ROOT)
        procs.router(ep, secrets if secure else None)

        def session(role):
            s = open_zenoh("client", [ep], (), 15.0, security=load_role(secrets, role) if secure else ZenohSecurity.plain())
            stack.callback(s.close)
            return s

        gcs, ha, hb = session("gcs"), session("ha"), session("hb")
        rx = ZenohHostReceiver(gcs, FLEET, {"ha": {1: 0, 2: 1}, "hb": {3: 2}})
        stack.callback(rx.close)
        hb_rovers = HostVehicles(hb, FLEET, "hb", (3,))
        stack.callback(hb_rovers.close)
        got: list = []
        down: list = []

        def arrived(item, ups: bool = True, put=None) -> bool:
            if put is not None:
                put()
            got.extend(zip(*rx.take(100)))
            down.extend(zip(*hb_rovers.take(100)))
            return item in (got if ups else down)

        own_up = keys.host_up(FLEET, "ha")
        wait_for(lambda: arrived((0, b"hello"), put=lambda: ha.put(own_up, hostwire.pack([1], [b"hello"]))),
                 30, "host ha's first sample at the GCS", poll_s=0.2)
        ha.put(keys.host_up(FLEET, "hb"), hostwire.pack([3], [b"fake rover 3"]))  # another host's key
        ha.put(own_up, hostwire.pack([3, 1], [b"rover 3 via ha", b"canary"]))  # another host's rover, own key
        wait_for(lambda: arrived((0, b"canary")), 20, "ha's canary", poll_s=0.05)
        ha.put(keys.host_down(FLEET, "hb"), hostwire.pack([3], [b"fake setpoint"]))  # as the GCS
        gcs.put(keys.host_down(FLEET, "hb"), hostwire.pack([3], [b"gcs canary"]))
        wait_for(lambda: arrived((3, b"gcs canary"), ups=False), 20, "the GCS's canary at host hb", poll_s=0.05)

        assert ((2, b"fake rover 3") in got) is not secure  # the router refuses it (secure)
        assert ((3, b"fake setpoint") in down) is not secure
        assert (2, b"rover 3 via ha") not in got  # whatever the router: the GCS drops it ...
        assert rx.counts["ha"]["foreign_rover"] == 1  # ... and counts it on host ha
