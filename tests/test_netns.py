"""Three hosts in network namespaces (tests/netns.py), one Zenoh router each, meshed and secured
(TLS, mTLS, usrpwd, ACL; the routers authenticate each other with the ``router`` role): 3 sim
rovers on ``rovers``, `gcs run` on ``gcs``, a status probe and `gcs map watch` on ``watch``. The
rover site's links pass a relay that delays them 50 +- 10 ms. One bed and one fleet for the module.

* the mesh carries the fleet: setpoints reach the rovers and status reaches the watcher two
  routers away; without the ``router`` subject in the ACL nothing crosses a router link;
* 5 % random loss (nftables) on the rover link: the fleet stays in formation;
* the rover link cut for 6 s (``ip link set down``): the rovers stop by their own setpoint
  timeout, the GCS reports them lost, the formation resumes after the repair, and every map cell
  the GCS had before the cut is at the watcher;
* the rover site's router killed and restarted: the fleet recovers.

Measured times are printed (``-s``) and in docs/multihost.md (bench/multihost.py for the longer
runs). Needs root for the namespaces (skipped with the reason otherwise); run alone with
``pytest tests/test_netns.py``.
"""

from __future__ import annotations

import asyncio
import os
import signal
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from tests import netns
from tests.helpers import Processes, wait_for

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.integration, pytest.mark.faults]
CUT_S = 6.0


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    from gcs.io.secrets import init_secrets

    reason = netns.skip_reason()
    if reason:
        pytest.skip(reason)
    tmp = tmp_path_factory.mktemp("netns")
    with ExitStack() as stack:
        bed = stack.enter_context(netns.Bed())
        secrets = tmp / "secrets"
        init_secrets(secrets, netns.FLEET, {"sim": netns.SYSIDS}, router_addresses=tuple(bed.addr.values()))
        procs = Processes(stack, tmp, ROOT)
        m = netns.Mesh(bed, procs, secrets, tmp, delay=(50, 10))
        m.start()
        wait_for(lambda: m.in_formation(0.0), 60, "the fleet in formation across the mesh")
        yield m


def report(what: str, value) -> None:
    print(f"\n[netns] {what}: {value}")


def test_the_mesh_carries_the_fleet_across_three_sites(mesh):
    """Setpoints from `gcs run` (site gcs) reach every rover (site rovers) and fleet status reaches the
    watcher (site watch), each through two routers."""
    t0 = time.monotonic()
    wait_for(lambda: mesh.in_formation(t0), 20, "setpoints at every rover and status at the watcher")
    assert mesh.watch_probe.since(t0, "status")


def test_without_the_router_subject_no_router_link_carries_anything():
    """The ACL before the mesh: a peer router matches no subject and gets the default deny (the same
    table minus the router subject), so the fix above is what makes the mesh work."""
    from fleetbase.zenoh_security import access_control

    acl = access_control(netns.FLEET, {"sim": netns.SYSIDS})
    router = [s for s in acl["subjects"] if s["cert_common_names"] == ["router"]]
    assert router == [{"id": "subject-router", "cert_common_names": ["router"]}]  # no user name on a dialled link
    policy = next(p for p in acl["policies"] if p["subjects"] == ["subject-router"])
    rules = [r for r in acl["rules"] if r["id"] in policy["rules"]]
    assert {f for r in rules for f in r["flows"]} == {"ingress", "egress"}
    assert all({"put", "declare_subscriber", "liveliness_token", "query", "reply"} <= set(r["messages"])
               for r in rules)


def test_relay_delays_each_direction_by_50_ms_with_jitter():
    """The delay mechanism itself (no netem in this kernel): round trips through the relay to an echo
    server on loopback take ~2 x 50 ms, spread by the jitter; without the relay ~0."""
    from fleetbase.ports import free_port

    async def measure() -> list[float]:
        async def echo(r, w):
            while data := await r.read(100):
                w.write(data)
                await w.drain()
        server = await asyncio.start_server(echo, "127.0.0.1", 0)
        eport, rport = server.sockets[0].getsockname()[1], free_port()
        task = asyncio.create_task(netns.relay(("127.0.0.1", rport), ("127.0.0.1", eport), 50.0, 10.0))
        for _ in range(100):
            try:
                r, w = await asyncio.open_connection("127.0.0.1", rport)
                break
            except OSError:
                await asyncio.sleep(0.02)
        rtts = []
        for i in range(20):
            t = time.perf_counter()
            w.write(b"x")
            await r.readexactly(1)
            rtts.append(time.perf_counter() - t)
        w.close()
        task.cancel()
        server.close()
        return rtts

    rtts = np.array(asyncio.run(measure())) * 1000
    report("relay round trip ms (mean, std, min, max)", (rtts.mean().round(1), rtts.std().round(1),
                                                          rtts.min().round(1), rtts.max().round(1)))
    assert 80 <= rtts.min() and rtts.mean() <= 200, rtts  # two directions of 40..60 ms each
    assert rtts.std() > 1.0, rtts  # jitter, not a fixed delay


def test_five_percent_loss_on_the_rover_link_keeps_the_formation(mesh):
    netns_bed = mesh.bed
    netns_bed.loss("rovers", 5)
    try:
        t0 = time.monotonic()
        wait_for(lambda: time.monotonic() > t0 + 8 and mesh.in_formation(t0 + 7), 30,
                 "the formation still running after 8 s of 5 % loss")
        dropped = netns_bed.loss_counters("rovers")
        errs = mesh.follower_errors(t0, time.monotonic())
        report("5 % loss: packets dropped, follower error RMS / max (units)",
               (dropped, round(float(np.sqrt(np.mean(np.square(errs)))), 3), max(errs)))
        assert dropped > 0, "nftables dropped nothing: the loss rule is not in the path"
        assert errs and max(errs) < 5.0, errs
    finally:
        netns_bed.clear_loss("rovers")


def test_rover_link_cut_for_6_s(mesh):
    """Cut: rovers stop (their own 3 s timeout), the GCS reports the loss; repair: formation resumes;
    no map cell the GCS had before the cut is missing at the watcher."""
    t = time.monotonic()
    wait_for(lambda: mesh.in_formation(t), 20, "formation before the cut")
    cells_before = _cells(mesh.map_state)
    t_cut = time.monotonic()
    mesh.bed.cut("rovers")
    try:
        stopped = wait_for(lambda: _all_stopped_since(mesh, t_cut), CUT_S, "every rover stopped during the cut")
        lost = wait_for(lambda: _lost_reported_since(mesh, t_cut), CUT_S, "the GCS reporting the loss")
        wait_for(lambda: time.monotonic() >= t_cut + CUT_S, CUT_S + 1, "the end of the cut")
    finally:
        mesh.bed.repair("rovers")
    t_rep = time.monotonic()
    wait_for(lambda: mesh.in_formation(t_rep), 30, "the formation running again after the repair")
    resumed = time.monotonic()
    report("cut 6 s: rovers stopped after / GCS reported loss after / formation again after repair (s)",
           (round(stopped - t_cut, 2), round(lost - t_cut, 2), round(resumed - t_rep, 2)))
    watched = wait_for(lambda: _cells(mesh.map_dump), 10, "the watcher's map")
    for layer, cells in cells_before.items():
        missing = cells & ~watched[layer]
        assert not missing.any(), f"{int(missing.sum())} {layer} cells the GCS had before the cut are not at the watcher"
    assert cells_before["swept"].any(), "the GCS had mapped nothing before the cut: the check checks nothing"


def test_rover_site_router_killed_and_restarted(mesh):
    t = time.monotonic()
    wait_for(lambda: mesh.in_formation(t), 20, "formation before the router kill")
    old = mesh.routers["rovers"]
    t_kill = time.monotonic()
    os.kill(old.pid, signal.SIGKILL)
    old.wait(10)
    lost = wait_for(lambda: _lost_reported_since(mesh, t_kill), 10, "the GCS reporting the loss")
    mesh.routers["rovers"] = mesh.router("rovers")
    t_up = time.monotonic()
    wait_for(lambda: mesh.in_formation(t_up), 30, "the formation running again after the router restart")
    report("rover router SIGKILL: loss reported after / formation again after restart (s)",
           (round(lost - t_kill, 2), round(time.monotonic() - t_up, 2)))


def _all_stopped_since(mesh, t0: float):
    """The time every rover has reported ~0 speed since ``t0`` (their positions, from the rover site)."""
    first = {}
    for e in mesh.rover_probe.since(t0, "pos"):
        if e["v"] < 0.05:
            first.setdefault(e["s"], e["t"])
    return max(first.values()) if len(first) == len(netns.SYSIDS) else None


def _lost_reported_since(mesh, t0: float):
    for st in mesh.watch_probe.since(t0, "status"):
        if any(p in ("LOST", "STALE") for p in st["phase"]) or "lost" in st["link"]:
            return st["t"]
    mesh.status()  # gcs run still alive
    return None


def _cells(path: Path) -> dict | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k].astype(bool) for k in ("rock", "mine", "swept")}
    except (OSError, ValueError, KeyError, EOFError):
        return None
