"""Three hosts in network namespaces (tests/netns.py), one Zenoh router each, meshed and secured
(TLS, mTLS, usrpwd, ACL; the routers authenticate each other with the ``router`` role): 3 sim
rovers on ``rovers``, `gcs run` on ``gcs``, a status probe and `gcs map watch` on ``watch``. The
rover site's links pass a relay that delays them 50 +- 10 ms; a fourth host ``gcs2`` for the hot
standby. One bed and one fleet for the module.

* the mesh carries the fleet: setpoints reach the rovers and status reaches the watcher two
  routers away; without the ``router`` subject in the ACL nothing crosses a router link;
* 5 % random loss (nftables) on the rover link: the fleet stays in formation;
* the rover link cut for 6 s (``ip link set down``): the rovers stop by their own setpoint
  timeout, the GCS reports them lost, the formation resumes after the repair, and every map cell
  the GCS had before the cut is at the watcher;
* the rover site's router killed and restarted: the fleet recovers;
* hot standby (last: it replaces the plain `gcs run` by two with [standby] on hosts ``gcs`` and
  ``gcs2``, tests/netns_standby.py): SIGKILL of the active, then the active host's link cut; no
  rover's own timeout fires, the ex-active comes back / steps down as standby.

Measured times are printed (``-s``) and in docs/multihost.md (bench/multihost.py for the longer
runs). Needs root for the namespaces (skipped with the reason otherwise); run alone with
``pytest tests/test_netns.py``.
"""

from __future__ import annotations

import asyncio
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from tests import netns, netns_standby
from tests.helpers import wait_for

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.integration, pytest.mark.faults]
CUT_S = 6.0


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("netns")
    with ExitStack() as stack:
        bed, procs, secrets = netns.bed_with_secrets(stack, tmp, netns_standby.HOSTS)  # gcs2: the hot standby's
        m = netns.Mesh(bed, procs, secrets, tmp, delay=(50, 10))
        m.start()
        wait_for(lambda: m.in_formation(0.0), 120, "the fleet in formation across the mesh")
        yield m


def report(what: str, value) -> None:
    print(f"\n[netns] {what}: {value}")


def test_the_mesh_carries_the_fleet_across_three_sites(mesh):
    """Setpoints from `gcs run` (site gcs) reach every rover (site rovers) and fleet status reaches the
    watcher (site watch), each through two routers."""
    t0 = time.monotonic()
    wait_for(lambda: mesh.in_formation(t0), 60, "setpoints at every rover and status at the watcher")
    assert mesh.watch_probe.since(t0, "status")


def test_without_the_router_subject_nothing_crosses_a_router_link(mesh, tmp_path):
    """The ACL as it was before the mesh (no subject for peer routers: default deny) on two routers in
    the watch namespace: a status put at one never reaches a watcher at the other, while the mesh
    above carries it (test_the_mesh_carries_the_fleet_across_three_sites)."""
    import json
    import shutil
    import subprocess
    import sys

    from fleetbase.zenoh_security import access_control
    from protocols import keys

    acl = access_control(netns.FLEET, {"sim": netns.SYSIDS})
    router = [s for s in acl["subjects"] if s["cert_common_names"] == ["router"]]
    assert router == [{"id": "subject-router", "cert_common_names": ["router"]}]  # no user name on a dialled link
    old = tmp_path / "secrets"
    shutil.copytree(mesh.secrets, old)
    cfg = json.loads("".join(line for line in (old / "router.json5").read_text().splitlines(True)
                             if not line.startswith("//")))
    cfg["access_control"]["subjects"] = [s for s in acl["subjects"] if s["id"] != "subject-router"]
    cfg["access_control"]["policies"] = [p for p in acl["policies"] if p["subjects"] != ["subject-router"]]
    (old / "router.json5").write_text(json.dumps(cfg))
    py, run = sys.executable, lambda name, cmd: mesh.procs.start(name, mesh.bed.exec("watch", cmd),
                                                                  stdout=subprocess.PIPE, text=True)
    pairs = {"new": (mesh.secrets, 7601), "old": (old, 7603)}  # the current ACL, and the one before the mesh
    sec = lambda name, role: ["--secrets", pairs[name][0], "--role", role]  # noqa: E731
    routers = [run(f"{name}-a", [py, "-m", "gcs.io.router", "--listen", f"tls/127.0.0.1:{pa}", "--secrets", secrets])
               for name, (secrets, pa) in pairs.items()]
    assert all("ready" in r.stdout.readline() for r in routers)  # the a routers first: the b routers dial them
    routers = [run(f"{name}-b", [py, "-m", "gcs.io.router", "--listen", f"tls/127.0.0.1:{pa + 1}", "--connect",
                                 f"tls/127.0.0.1:{pa}", "--secrets", secrets]) for name, (secrets, pa) in pairs.items()]
    assert all("ready" in r.stdout.readline() for r in routers)
    probes = {name: netns.Probe(run(f"{name}-probe", [py, "-m", "tests.netns", "probe", "--fleet", netns.FLEET,
                                                      "--connect", f"tls/127.0.0.1:{pa + 1}", "--count-key",
                                                      keys.status(netns.FLEET), *sec(name, "watcher")]))
              for name, (_, pa) in pairs.items()}
    wait_for(lambda: all(p.last("ready") for p in probes.values()), 90, "the probes at the b routers")
    puts = {name: run(f"{name}-put", [py, "-m", "tests.netns", "put", "--connect", f"tls/127.0.0.1:{pa}", "--key",
                                      keys.status(netns.FLEET), *sec(name, "gcs")]) for name, (_, pa) in pairs.items()}
    assert all("ready" in p.stdout.readline() for p in puts.values())
    t = time.monotonic()
    wait_for(lambda: probes["new"].since(t, "sample"), 30, "a put crossing the router link with the router subject")
    time.sleep(max(0.0, t + 3.0 - time.monotonic()))  # >= 3 s of puts every 0.1 s: nothing may cross the old ACL
    got = {name: len(p.since(t, "sample")) for name, p in probes.items()}
    assert got["new"] > 0 and got["old"] == 0, got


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
    reason = netns.ensure_nft()  # Debian's nftables, installed with apt-get when missing
    if reason:
        pytest.skip(reason)
    netns_bed = mesh.bed
    netns_bed.loss("rovers", 5)
    try:
        t0 = time.monotonic()
        try:
            wait_for(lambda: time.monotonic() > t0 + 5 and mesh.in_formation(t0 + 4.5), 60,
                     "the formation still running after 5 s of 5 % loss")
        except AssertionError as exc:
            phases = [st["phase"] for st in mesh.watch_probe.since(t0, "status")]
            raise AssertionError(f"{exc}; phases at the watcher since the loss began: {phases[-20:]}") from None
        dropped = netns_bed.loss_counters("rovers")
        errs = mesh.follower_errors(t0, time.monotonic())
        report("5 % loss: packets dropped, follower error RMS / max (units)",
               (dropped, round(float(np.sqrt(np.mean(np.square(errs)))), 3), max(errs)))
        assert dropped > 0, "nftables dropped nothing: the loss rule is not in the path"
        phases = {p for st in mesh.watch_probe.since(t0, "status") for p in st["phase"]}
        assert errs and max(errs) < 10.0, (errs, phases)  # measured max 0.15; the slots are 7.8 units away
    finally:
        netns_bed.clear_loss("rovers")


def test_rover_link_cut_for_6_s(mesh):
    """Cut: rovers stop (their own 3 s timeout), the GCS reports the loss; repair: formation resumes
    (back from LOST on their first position, gcs.fleet.resume: no bring-up again); no map cell the
    GCS had before the cut is missing at the watcher. On a failure every log is kept (its path in
    the message): pytest rotates its temporary directories."""
    try:
        _cut_for_6_s(mesh)
    except AssertionError as exc:
        kept = mesh.keep_logs()
        tail = "".join(mesh.procs.log("gcs").splitlines(True)[-30:])
        raise AssertionError(f"{exc}\n[netns] every log kept in {kept}; gcs run's last lines:\n{tail}") from None


def _cut_for_6_s(mesh) -> None:
    r = mesh.cut_and_repair(CUT_S)
    report("cut 6 s: rovers decelerating / standing / GCS STALE / LOST after the cut; formation after the repair (s)",
           {k: round(v, 3) if isinstance(v, float) else v for k, v in r.items() if k != "cells_at_cut"})
    # the rovers' own record (their log): each one's setpoint timeout fired during the cut, none before it
    assert r["rovers_timed_out"] == list(netns.SYSIDS) and r["timeouts_during_cut"] == len(netns.SYSIDS), r
    assert r["timeouts_before_cut"] == 0 and r["timeout_entry_first_s"] > 0, r
    # ... and the probe on the rover site (a client of the rovers' own router) saw them slow down and
    # stand still before the repair. With zenoh's 10 s SO_LINGER on the router's links (`gcs router
    # --keep-linger`) it saw no position from the lease's close of the dead links until the repair in
    # 5 of 10 cuts (bench/netstall.py, docs/multihost.md): stopped_s None
    assert r["decelerating_s"] is not None and r["stopped_s"] is not None, r
    assert r["stale_s"] is not None and r["lost_s"] is not None, "the GCS did not report the loss during the cut"
    before = r["cells_at_cut"]
    assert before is not None and before["swept"].any(), "the GCS had mapped nothing before the cut"
    watched = wait_for(lambda: netns.load_cells(mesh.map_dump), 30, "the watcher's map")
    for layer, cells in before.items():
        missing = cells & ~watched[layer]
        assert not missing.any(), f"{int(missing.sum())} {layer} cells the GCS had at the cut are not at the watcher"
    # the rovers came back on their positions (gcs.fleet.resume), not through the bring-up again
    assert "resumed on its first position" in mesh.procs.log("gcs"), "no rover resumed on its first position"


def test_rover_site_router_killed_and_restarted(mesh):
    r = mesh.kill_router("rovers")
    report("rover router SIGKILL: loss reported / router restarted after the kill; formation after the restart (s)",
           {k: round(v, 2) for k, v in r.items()})


def test_hot_standby_on_two_gcs_hosts_sigkill_then_link_cut_of_the_active(mesh):
    """Last of the mesh tests (it replaces the plain `gcs run` and stops the rovers). Two `gcs run`
    with [standby] on hosts gcs and gcs2 (each its own router): (a) SIGKILL of the active: the
    standby's setpoints reach every rover before its 3 s timeout (no rover's timeout fires, their own
    log), the killed one restarted comes back as standby; (b) the now active host's link cut (its
    process runs on): the other takes over, again before any rover stops; after the repair the cut-off
    one steps down, and the rovers' fence obeyed every takeover's newer epoch."""
    pair = netns_standby.Pair(mesh)
    pair.take_fleet()
    kill = pair.kill_case(window_s=2.0)
    cut = pair.cut_case(cut_s=3.0, window_s=2.0)
    counts = netns_standby.fence_counts(mesh)
    report("hot standby: SIGKILL / link cut of the active, then the rovers' counters",
           {"kill": kill, "cut": cut, **counts})
    for case in (kill, cut):
        assert case["max_setpoint_gap_s"] < 3.0 and case["rover_timeouts"] == 0, (kill, cut)
    assert kill["returned_as_standby"] and kill["still_active_after_return"], kill
    assert cut["old_active_alive"], cut  # it stepped down (cut_case waits for that) and runs on as standby
    assert counts["fence"]["epoch_changes"] >= 2 * len(netns.SYSIDS), counts  # both takeovers, at every rover


# ------------------------------------------------------------ the deployment files (no root needed)

DEPLOY = ROOT / "deploy"


def _env(path: Path) -> dict:
    return dict(line.split("=", 1) for line in path.read_text().splitlines() if line and not line.startswith("#"))


def test_site_router_files_form_a_full_mesh_with_the_tuned_lease():
    """Every site's router args parse as `gcs router` flags, listen on loopback and its site address,
    dial every other site's address, and set the 1.5 s lease."""
    import argparse
    import shlex

    from gcs.io.router import add_arguments, check_endpoints

    sites = _env(DEPLOY / "multihost/sites.env")
    addr = {s: sites[f"{s.upper()}_ADDR"] for s in ("rovers", "gcs", "watch")}
    for site in addr:
        p = argparse.ArgumentParser()
        add_arguments(p)
        env = _env(DEPLOY / f"multihost/router-{site}.env")
        a = p.parse_args(["--secrets", env["SECRETS"], *shlex.split(env["ROUTER_ARGS"])])
        check_endpoints(a)
        assert a.lease_ms == netns.LEASE_MS
        assert set(a.listen) == {"tls/127.0.0.1:7447", f"tls/{addr[site]}:7447"}, site
        assert set(a.connect) == {f"tls/{addr[o]}:7447" for o in addr if o != site}, site


def test_systemd_units_run_the_commands_with_their_env_files(fleet_secrets, tmp_path):
    units = {p.name: p.read_text() for p in (DEPLOY / "systemd").glob("*.service")}
    assert set(units) == {"fleet-router@.service", "fleet-gcs.service", "fleet-bridge@.service"}
    for name, text in units.items():
        exec_start = next(line for line in text.splitlines() if line.startswith("ExecStart="))
        assert exec_start.split()[1] in ("router", "run", "bridge"), exec_start
        assert "[Install]" in text and "Restart=" in text and "User=fleet-gcs" in text, name
    assert "EnvironmentFile=/etc/fleet-gcs/router-%i.env" in units["fleet-router@.service"]
    assert "--secrets ${SECRETS} $ROUTER_ARGS" in units["fleet-router@.service"]
    # the ground station's config loads once the paths point at a real secrets directory
    from gcs.io.config import load_config

    text = (DEPLOY / "multihost/fleet-multihost.toml").read_text().replace("/etc/fleet-gcs/secrets", str(fleet_secrets))
    (tmp_path / "fleet.toml").write_text(text)
    cfg = load_config(tmp_path / "fleet.toml")
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ("tls/127.0.0.1:7447",)
    assert cfg.security.role == "gcs" and len(cfg.rovers) == 3


def test_lease_ms_tunes_lease_keep_alive_and_redial_and_only_when_asked():
    import argparse
    import json

    from fleetbase.zenoh_session import zenoh_config
    from gcs.io.router import _tuning, add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    tuned = zenoh_config("router", (), ("tcp/127.0.0.1:7447",), None, _tuning(p.parse_args(["--lease-ms", "1500"])))
    assert json.loads(tuned.get_json("transport/link/tx/lease")) == 1500
    assert json.loads(tuned.get_json("transport/link/tx/keep_alive")) == 6
    assert json.loads(tuned.get_json("connect/retry"))["period_max_ms"] == 1000
    default = zenoh_config("router", (), ("tcp/127.0.0.1:7447",), None, _tuning(p.parse_args([])))
    assert json.loads(default.get_json("transport/link/tx/lease")) == 10000  # zenoh's own default
