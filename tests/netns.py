"""A multi-host test bed on one machine: network namespaces, veth pairs and a bridge (issue 14).

:class:`Bed` creates one namespace per host (``rovers``, ``gcs``, ``watch`` by default) plus one
for the bridge that joins them; each host gets ``eth0`` with an address of a private /24 chosen at
random, and ``lo``. Names carry the creating pid and a random suffix; :meth:`Bed.close` removes
everything (namespaces, and with them the veths and the bridge), also after a failure, and a new
bed removes the leftovers of beds whose creator is dead. Traffic only ever goes to the addresses
the bed gave its own namespaces: the root namespace is never touched.

Faults, each undone by its counterpart:

* :meth:`Bed.cut` / :meth:`Bed.repair`: ``ip link set down`` on the bridge's end of a host's veth
  (the host itself sees only a lost carrier: a silent cut, as a radio link drops);
* :meth:`Bed.loss` / :meth:`Bed.clear_loss`: nftables in the host's namespace drops that share of
  its tcp and udp packets at random, in and out (``numgen random mod 100 < P drop``);
* delay and jitter: this kernel has no ``netem``; :func:`relay` is a TCP forwarder (asyncio) that
  holds every chunk for ``delay +- jitter`` ms (uniform, order kept), run in the path with
  ``python -m tests.netns relay LISTEN TARGET --delay-ms 50 --jitter-ms 10``. tests/test_netns.py
  measures the delay it adds.

``python -m tests.netns probe ...`` is the bed's observer: a Zenoh client inside a host namespace
that prints what it sees (rover positions and setpoints, fleet status) as JSON lines stamped with
the monotonic clock, which every namespace shares with the test.

Needs root (``ip netns``); :func:`skip_reason` says why a bed cannot be built here.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

PREFIX = "fgbed"
HOSTS = ("rovers", "gcs", "watch")


def _run(cmd, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    if check and r.returncode != 0:
        raise RuntimeError(f"`{' '.join(cmd)}` failed ({r.returncode}): {r.stderr.strip()}")
    return r


def skip_reason() -> str | None:
    """Why no bed can be built here (None: it can): not root, no ``ip``, or namespaces refused."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) for network namespaces"
    if os.geteuid() != 0:
        return "network namespaces need root"
    name = f"{PREFIX}{os.getpid()}-probe{random.randrange(1 << 16):04x}"
    r = _run(["ip", "netns", "add", name], check=False)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    _run(["ip", "netns", "del", name], check=False)
    return None


def ensure_nft() -> str | None:
    """nftables' ``nft``, installed with apt-get when missing (as root); the reason when it cannot be."""
    if shutil.which("nft"):
        return None
    if shutil.which("apt-get") is None:
        return "nft (nftables) missing and no apt-get to install it"
    lock = ["-o", "DPkg::Lock::Timeout=300"]
    for cmd in (["apt-get", *lock, "install", "-y", "nftables"], ["apt-get", *lock, "update"],
                ["apt-get", *lock, "install", "-y", "nftables"]):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        if r.returncode == 0 and shutil.which("nft"):
            return None
    return f"cannot install nftables: {r.stderr.strip()[-300:]}"


def _remove_orphans() -> None:
    """Namespaces of earlier beds whose creating process is gone (a killed test run)."""
    r = _run(["ip", "netns", "list"], check=False)
    for line in r.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        if not name.startswith(PREFIX):
            continue
        pid = name[len(PREFIX):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not os.path.exists(f"/proc/{pid}"):
            _run(["ip", "netns", "del", name], check=False)


class Bed:
    """Hosts in namespaces on one bridge. ``addr[host]``: its eth0 address; ``exec(host, cmd)``: the
    command line that runs ``cmd`` there. A context manager: the bed is removed on exit."""

    def __init__(self, hosts=HOSTS, arp_retrans_ms: int | None = None) -> None:
        self.hosts = tuple(hosts)
        #: the hosts' neighbour (ARP) retransmission time (Linux: 1000 ms): after a cut the first packets
        #: to a peer wait for the next ARP probe (docs/multihost.md, "After the repair"); None: the default
        self.arp_retrans_ms = arp_retrans_ms
        self.tag = f"{PREFIX}{os.getpid()}-{random.randrange(1 << 24):06x}"
        self.ns = {h: f"{self.tag}-{h}" for h in self.hosts}
        self.bridge_ns = f"{self.tag}-br"
        net = f"10.{random.randrange(200, 250)}.{random.randrange(256)}"
        self.addr = {h: f"{net}.{i + 2}" for i, h in enumerate(self.hosts)}
        self.created: list[str] = []

    def __enter__(self) -> "Bed":
        _remove_orphans()
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _build(self) -> None:
        br = self.bridge_ns
        self._add_ns(br)
        _run(["ip", "-n", br, "link", "add", "br0", "type", "bridge"])
        _run(["ip", "-n", br, "link", "set", "br0", "up"])
        for h in self.hosts:
            ns = self.ns[h]
            self._add_ns(ns)
            _run(["ip", "-n", br, "link", "add", f"v-{h}", "type", "veth", "peer", "name", "eth0", "netns", ns])
            _run(["ip", "-n", br, "link", "set", f"v-{h}", "master", "br0", "up"])
            _run(["ip", "-n", ns, "addr", "add", f"{self.addr[h]}/24", "dev", "eth0"])
            _run(["ip", "-n", ns, "link", "set", "eth0", "up"])
            if self.arp_retrans_ms is not None:
                _run(["ip", "netns", "exec", ns, "sysctl", "-qw",
                      f"net.ipv4.neigh.eth0.retrans_time_ms={int(self.arp_retrans_ms)}"])

    def _add_ns(self, name: str) -> None:
        _run(["ip", "netns", "add", name])
        self.created.append(name)
        _run(["ip", "-n", name, "link", "set", "lo", "up"])

    def close(self) -> None:
        """Stop whatever still runs in the bed's namespaces (only processes this bed's user started
        there), then delete the namespaces (their veths and the bridge go with them)."""
        for name in reversed(self.created):
            pids = _run(["ip", "netns", "pids", name], check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            _run(["ip", "netns", "del", name], check=False)
        self.created.clear()

    # ------------------------------------------------------------------ using it

    def exec(self, host: str, cmd) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], *map(str, cmd)]

    def cut(self, host: str) -> None:
        """The host's link goes down at the bridge (it keeps its address; packets just stop)."""
        _run(["ip", "-n", self.bridge_ns, "link", "set", f"v-{host}", "down"])

    def repair(self, host: str) -> None:
        _run(["ip", "-n", self.bridge_ns, "link", "set", f"v-{host}", "up"])

    def loss(self, host: str, percent: int) -> None:
        """Drop ``percent`` % of the host's tcp and udp packets on eth0, each direction (nftables)."""
        if not 0 < percent < 100:
            raise ValueError(f"loss percent {percent}: expected 1..99")
        rule = f"meta l4proto {{ tcp, udp }} numgen random mod 100 < {int(percent)} counter drop"
        script = (f"table inet fgloss {{\n chain rx {{ type filter hook input priority 0; iifname \"eth0\" {rule}; }}\n"
                  f" chain tx {{ type filter hook output priority 0; oifname \"eth0\" {rule}; }}\n}}\n")
        subprocess.run(["ip", "netns", "exec", self.ns[host], "nft", "-f", "-"], input=script, text=True,
                       check=True, capture_output=True, timeout=30)

    def loss_counters(self, host: str) -> int:
        """Packets the loss rules of ``host`` have dropped so far."""
        out = _run(["ip", "netns", "exec", self.ns[host], "nft", "-j", "list", "table", "inet", "fgloss"]).stdout
        return sum(e["counter"]["packets"] for item in json.loads(out)["nftables"]
                   for e in item.get("rule", {}).get("expr", []) if "counter" in e)

    def block(self, host: str, peer: str) -> None:
        """Drop every packet between ``host`` and ``peer`` (nftables in ``host``'s namespace, both
        directions): their direct link is cut, their links to the other hosts stay."""
        a = self.addr[peer]
        script = (f"table inet fgblock {{\n chain rx {{ type filter hook input priority 0; ip saddr {a} drop; }}\n"
                  f" chain tx {{ type filter hook output priority 0; ip daddr {a} drop; }}\n}}\n")
        subprocess.run(["ip", "netns", "exec", self.ns[host], "nft", "-f", "-"], input=script, text=True,
                       check=True, capture_output=True, timeout=30)

    def unblock(self, host: str) -> None:
        _run(["ip", "netns", "exec", self.ns[host], "nft", "delete", "table", "inet", "fgblock"], check=False)

    def clear_loss(self, host: str) -> None:
        _run(["ip", "netns", "exec", self.ns[host], "nft", "delete", "table", "inet", "fgloss"], check=False)


def bed_with_secrets(stack, tmp, hosts=HOSTS, fleet: str | None = None, rover_hosts=None, arp_retrans_ms=None):
    """For a test fixture: a :class:`Bed` entered on ``stack`` (an ExitStack), a
    ``tests.helpers.Processes`` logging to ``tmp`` and stopped before the bed goes, and a secrets
    directory whose router certificate names every host's address. Skips (pytest) with the reason
    when no bed can be built here. Returns (bed, procs, secrets)."""
    import pytest

    from gcs.io.secrets import init_secrets
    from tests.helpers import Processes

    reason = skip_reason()
    if reason:
        pytest.skip(reason)
    bed = stack.enter_context(Bed(hosts, arp_retrans_ms))
    secrets = tmp / "secrets"
    init_secrets(secrets, fleet or FLEET, rover_hosts or {"sim": SYSIDS}, router_addresses=tuple(bed.addr.values()))
    return bed, Processes(stack, tmp, Path(__file__).resolve().parents[1]), secrets


# ---------------------------------------------------------------------- a fleet on the bed

FLEET = "nx"
SYSIDS = (1, 2, 3)
NAMES = ("leader", "right", "left")
PORT = 7447
RELAY_PORT = 7448
LEASE_MS = 1500  #: the mesh's transport lease (fleetbase.zenoh_session.MESH_TUNING)
#: a long straight line through a 1000 x 1000 world without obstacles (the leader reaches its edge after
#: ~11 min), 4-unit map cells: the fleet maps new swept cells all along
SCENARIO = """
[scenario]
name = "netns"
duration_s = 900.0
dt_s = 0.1
v_d = 1.5
seed = 1
[path]
kind = "line"
start = [0.0, 500.0]
heading_deg = 0.0
ref_lead = 6.0
[vehicle]
wheelbase = 0.5
max_steer_deg = 45.0
max_speed = 3.0
max_turn_rate = 1.5
[leader]
name = "leader"
start = [8.0, 500.0, 0.0]
[[followers]]
name = "right"
offset = [-5.0, -6.0]
start = [3.0, 494.0, 0.0]
[[followers]]
name = "left"
offset = [-5.0, 6.0]
start = [3.0, 506.0, 0.0]
[world]
size = 1000.0
"""


class Probe:
    """A ``python -m tests.netns probe`` child: its JSON lines collected by a thread. The probe stamps
    its lines in order (under its lock), so :meth:`since` finds its window by bisection: the waits
    poll it often, and a full scan of a long run's events took a share of a core from the fleet."""

    def __init__(self, proc) -> None:
        import threading

        self.proc, self.events, self.lock = proc, [], threading.Lock()
        self.times: list[float] = []
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            with self.lock:
                self.events.append(ev)
                self.times.append(max(ev["t"], self.times[-1]) if self.times else ev["t"])

    def since(self, t: float, kind: str) -> list[dict]:
        import bisect

        with self.lock:
            return [e for e in self.events[bisect.bisect_left(self.times, t):] if e["t"] >= t and e["k"] == kind]

    def last(self, kind: str) -> dict | None:
        with self.lock:
            return next((e for e in reversed(self.events) if e["k"] == kind), None)


class Mesh:
    """Three sites, each with its own router, meshed: ``rovers`` dials ``gcs`` and ``watch``, ``watch``
    dials ``gcs``; with ``delay`` (ms, jitter ms) the rover site's links pass a relay that delays them.
    Every process is a client of its site's router on 127.0.0.1. ``loopback=True``: every site in the
    ``gcs`` namespace on 127.0.0.1 (ports 7447, 7457, 7467): the same run without a network."""

    def __init__(self, bed: Bed, procs, secrets, tmp, *, delay=None, loopback: bool = False,
                 lease_ms: int | None = LEASE_MS, keep_linger: bool = False) -> None:
        self.bed, self.procs, self.secrets, self.tmp = bed, procs, secrets, tmp
        self.delay, self.loopback, self.lease_ms = delay, loopback, lease_ms
        self.keep_linger = keep_linger  # `gcs router --keep-linger`: zenoh's 10 s SO_LINGER (fleetbase.linger)
        self.where = {h: ("gcs", "127.0.0.1", PORT + 10 * i) if loopback else (h, bed.addr[h], PORT)
                      for i, h in enumerate(bed.hosts)}
        #: which routers each site's router dials (one link per pair): a full mesh, each site dials the
        #: ones before it in ``order`` (a second GCS host ``gcs2``, the hot standby's, comes after ``gcs``)
        self.order = [h for h in ("gcs", "gcs2", "watch", "rovers") if h in bed.hosts]
        self.dials = {h: tuple(self.order[:i]) for i, h in enumerate(self.order)}
        self.gcs = None  # the plain `gcs run` of start(); tests.netns_standby replaces it by a standby pair
        self.receipts = tmp / "receipts.csv"  # every setpoint a rover accepted (sim.rover --receipts)
        self.scenario = tmp / "netns.toml"
        self.scenario.write_text(SCENARIO)

    def run(self, host: str, name: str, cmd, **kw):
        return self.procs.start(name, self.bed.exec(self.where[host][0], cmd), **kw)

    def _ready(self, proc, name: str) -> None:
        line = proc.stdout.readline()
        assert "ready" in line, f"{name}: {line!r}, {self.procs.log(name)}"

    def local(self, host: str) -> str:
        return f"tls/127.0.0.1:{self.where[host][2]}"

    def router(self, host: str):
        ns, addr, port = self.where[host]
        connect = []
        for peer in self.dials.get(host, ()):
            paddr, pport = self.where[peer][1:]
            connect += ["--connect", f"tls/{paddr}:{RELAY_PORT if self.delay and host == 'rovers' else pport}"]
        listen = ["--listen", f"tls/{addr}:{port}"] + ([] if addr == "127.0.0.1" else ["--listen", self.local(host)])
        p = self.run(host, f"router-{host}", [sys.executable, "-m", "gcs.io.router", *listen, *connect,
                                              *(["--lease-ms", self.lease_ms] if self.lease_ms else []),
                                              *(["--keep-linger"] if self.keep_linger else []),
                                              "--secrets", self.secrets, "--log-level", "WARNING"],
                     stdout=subprocess.PIPE, text=True)
        self._ready(p, f"router-{host}")
        return p

    def relay(self, host: str):
        """In ``host``: RELAY_PORT forwards to its router, delayed (the rover site dials through it)."""
        addr = self.where[host][1]
        p = self.run(host, f"relay-{host}", [sys.executable, "-m", "tests.netns", "relay", f"{addr}:{RELAY_PORT}",
                                             f"{addr}:{PORT}", "--delay-ms", self.delay[0], "--jitter-ms",
                                             self.delay[1]], stdout=subprocess.PIPE, text=True)
        self._ready(p, f"relay-{host}")
        return p

    def start(self, gcs_extra: str = "", plain_gcs: bool = True) -> None:
        """Routers (and relays), the sim rovers, `gcs run` (``plain_gcs``), the probes and a map watcher."""
        from gcs.commands.demo import GCS, HOME

        self.routers = {h: self.router(h) for h in self.order if h != "rovers"}
        if self.delay:
            self.relays = [self.relay(h) for h in self.dials["rovers"]]
        self.routers["rovers"] = self.router("rovers")
        sec = lambda role: ["--secrets", str(self.secrets), "--role", role]  # noqa: E731
        self.sim = self.run("rovers", "sim", [sys.executable, "-m", "sim.rover", "--fleet", FLEET, "--receipts",
                                              self.receipts,
                                   *[a for s in SYSIDS for a in ("--sysid", str(s))],
                                   "--start=8,500,0", "--start=3,494,0", "--start=3,506,0", "--world", self.scenario,
                                   "--rate-hz", "10", "--home-lat", HOME[0], "--home-lon", HOME[1],
                                   "--log-level", "INFO", "--zenoh-mode", "client",
                                   "--zenoh-connect", self.local("rovers"), *sec("sim")])
        probe = [sys.executable, "-m", "tests.netns", "probe", "--fleet", FLEET]
        self.rover_probe = Probe(self.run("rovers", "probe-rovers", [*probe, "--connect", self.local("rovers"),
                                                                      *[a for s in SYSIDS for a in ("--sysid", s)],
                                                                      "--setpoints", *sec("operator")],
                                          stdout=subprocess.PIPE, text=True))
        self.watch_probe = Probe(self.run("watch", "probe-watch", [*probe, "--connect", self.local("watch"),
                                                                    "--status", *sec("watcher")],
                                          stdout=subprocess.PIPE, text=True))
        self.map_dump, self.map_state = self.tmp / "watch-map.npz", self.tmp / "map_state.npz"
        self.run("watch", "mapwatch", [*GCS, "map", "watch", "--fleet", FLEET, "--connect", self.local("watch"),
                                       "--no-term", "--dump", self.map_dump, "--refresh-s", "0.2", *sec("watcher")])
        if plain_gcs:
            cfg = self.gcs_config(self.tmp / "fleet.toml", "gcs", f'[map]\ncell_size = 4.0\nsave_every_s = 0.1\n'
                                  f'publish = true\nstate = "{self.map_state}"\n{gcs_extra}')
            self.gcs = self.run("gcs", "gcs", [*GCS, "run", "--config", cfg, "--fresh-map"])

    def gcs_config(self, path: Path, host: str, extra: str = "") -> Path:
        """A `gcs run` config at ``path`` for the ground station on ``host`` (client of its router)."""
        from gcs.commands.demo import GAINS, HOME

        rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://{FLEET}/{s}"\n' for n, s in zip(NAMES, SYSIDS))
        path.write_text(
            f'[fleet]\nname = "{FLEET}"\nscenario = "{self.scenario}"\ngains = "{GAINS}"\nstatus_rate_hz = 5.0\n'
            f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
            f'[zenoh]\nmode = "client"\nconnect = ["{self.local(host)}"]\n'
            f'[security]\nsecrets_dir = "{self.secrets}"\nrole = "gcs"\n'
            f'[limits]\nretry_min_s = 0.2\nretry_max_s = 0.5\n{extra}\n{rovers}')
        return path

    # ------------------------------------------------------------------ what the probes saw

    def status(self) -> dict | None:
        if self.gcs is not None:
            assert self.gcs.poll() is None, f"gcs run ended ({self.gcs.returncode}): {self.procs.log('gcs')[-2000:]}"
        return self.watch_probe.last("status")

    def in_formation(self, t0: float) -> bool:
        """Since ``t0``: the watcher's latest status has every rover ACTIVE in a running mission, and
        every rover received setpoints and reports moving (> 0.3 m/s)."""
        st = self.status()
        if st is None or st["t"] < t0 or st["phase"] != ["ACTIVE"] * 3 or not (st["mission_t"] or 0) > 0:
            return False
        recent = time.monotonic() - 0.5
        sp = {e["s"] for e in self.rover_probe.since(max(t0, recent), "sp")}
        moving = {e["s"] for e in self.rover_probe.since(max(t0, recent), "pos") if e["v"] > 0.3}
        return sp == set(SYSIDS) and moving == set(SYSIDS)

    def follower_errors(self, t0: float, t1: float) -> list[float]:
        """The followers' formation errors (world units) in the watcher's statuses between t0 and t1."""
        return [e for st in self.watch_probe.since(t0, "status") if st["t"] <= t1
                for e in (st["error"] or []) if e is not None]


    # ------------------------------------------------------------------ the faults, measured

    def wait_formation(self, timeout_s: float, what: str) -> float:
        """Wait until :meth:`in_formation` holds from now on; the time it did (checked every 20 ms:
        statuses come every 0.2 s, setpoints and positions every 0.1 s per rover)."""
        t = time.monotonic()
        _wait(lambda: self.in_formation(t), timeout_s, what, poll_s=0.02)
        return time.monotonic()

    def keep_logs(self) -> Path:
        """Copy every process's log and the probes' events to a new directory outside pytest's
        rotation of temporary directories; its path (for a failure's message)."""
        import tempfile

        out = Path(tempfile.mkdtemp(prefix="netns-kept-"))
        for f in self.tmp.glob("*.log"):
            shutil.copy(f, out / f.name)
        for name in ("rover_probe", "watch_probe"):
            pr = getattr(self, name, None)
            if pr is not None:
                with pr.lock:
                    (out / f"{name}.jsonl").write_text("".join(json.dumps(e) + "\n" for e in pr.events))
        return out

    def cut_and_repair(self, cut_s: float = 6.0, resume_timeout_s: float = 60.0, host: str = "rovers") -> dict:
        """Cut ``host``'s link (the rover site's) for ``cut_s``, repair it; seconds after the cut until the rovers
        slowed (after their last setpoint) / decelerated / stood still / the GCS reported STALE / LOST,
        after the repair until the formation ran again; the longest gap between two statuses at the
        watcher; the map state the GCS had at the cut (``cells_at_cut``)."""
        import numpy as np

        self.wait_formation(60, "formation before the cut")
        cells = load_cells(self.map_state)
        t_cmd = time.monotonic()
        self.bed.cut(host)
        t_cut = time.monotonic()  # `ip link set down` has returned: the cut is in effect (the command takes ~10-60 ms)
        try:
            time.sleep(max(0.0, t_cut + cut_s - time.monotonic()))  # the length of the fault, not a wait for an outcome
        finally:
            self.bed.repair(host)
        t_rep = time.monotonic()
        resumed = self.wait_formation(resume_timeout_s, "the formation running again after the repair")
        out = {"cells_at_cut": cells, "resumed_s": resumed - t_rep, "cut_command_s": t_cut - t_cmd,
               "t_cut": t_cut, "t_rep": t_rep}
        last_sp = max((e["t"] for e in self.rover_probe.since(t_cut - 1.0, "sp") if e["t"] < t_cut), default=t_cut)
        cruise = [e["v"] for e in self.rover_probe.since(t_cut - 0.5, "pos") if e["t"] < t_cut]
        slowing = self._speed_below(t_cut, 0.95 * float(np.median(cruise))) if cruise else None
        out["slowing_after_last_setpoint_s"] = None if slowing is None else slowing - last_sp
        out |= self.timeout_entries(t_cut, t_rep)
        ts = [st["t"] for st in self.watch_probe.since(t_cut - 0.5, "status") if st["t"] <= t_rep]
        out["status_gap_max_s"] = float(np.max(np.diff(ts))) if len(ts) > 1 else None
        for name, t in (("decelerating_s", self._speed_below(t_cut, 0.8)),
                        ("stopped_s", self._speed_below(t_cut, 0.05)),
                        ("stale_s", self._phase_since(t_cut, ("STALE", "LOST"))),
                        ("lost_s", self._phase_since(t_cut, ("LOST",)))):
            out[name] = None if t is None or t > t_rep else t - t_cut
        return out

    def rover_timeouts(self, t0: float = -1e18, t1: float = 1e18) -> list[tuple[int, float, float, float]]:
        """The sim rovers' own setpoint timeout entries with t0 <= entry <= t1, from their log (sim/rover.py;
        the sim clock is time.monotonic() here): (sysid, entry_s, last_setpoint_s, speed at the entry)."""
        import re

        found = re.findall(r"rover (\d+): setpoint timeout at t=([\d.]+) s, [\d.]+ s after its last setpoint "
                           r"\(t=([\d.]+) s\): stopping from ([\d.]+)", self.procs.log("sim"))
        return [(int(s), float(e), float(last), float(v)) for s, e, last, v in found if t0 <= float(e) <= t1]

    def timeout_entries(self, t_cut: float, t_rep: float) -> dict:
        """The rovers' own record of a cut from ``t_cut`` to ``t_rep``: seconds from the cut to the first
        and the last rover's timeout entry, from each rover's last setpoint to the cut (max), from the
        last setpoint to the entry (the timeout itself), and the entries in the 3 s before the cut (0)."""
        t_end = time.monotonic() + 10.0  # the lines are written at the rovers' next tick (late on a loaded machine)
        while len(self.rover_timeouts(t_cut - 3.5, t_rep)) < len(SYSIDS) and time.monotonic() < t_end:
            time.sleep(0.1)
        during = self.rover_timeouts(t_cut, t_rep)
        fired = {s for s, *_ in during}
        return {"timeouts_during_cut": len(during), "rovers_timed_out": sorted(fired),
                "speed_at_timeout_max": max((v for *_, v in during), default=None),
                "timeouts_before_cut": len(self.rover_timeouts(t_cut - 3.5, t_cut)),
                "timeout_entry_first_s": min((e - t_cut for _, e, _, _ in during), default=None),
                "timeout_entry_s": max((e - t_cut for _, e, _, _ in during), default=None),
                "last_setpoint_before_cut_s": max((t_cut - last for _, _, last, _ in during), default=None),
                "timeout_after_last_setpoint_s": max((e - last for _, e, last, _ in during), default=None)}

    def cut_watcher(self, cut_s: float = 6.0) -> dict:
        """Cut the operators' site for ``cut_s`` while the fleet maps on: the seconds after the repair
        until the watcher's map holds every cell the GCS had at the repair, and how many it lacked."""
        self.wait_formation(60, "formation before the cut")
        self.bed.cut("watch")
        try:
            time.sleep(cut_s)  # the length of the fault, not a wait for an outcome
        finally:
            self.bed.repair("watch")
        t_rep, at_repair = time.monotonic(), load_cells(self.map_state)

        def missing():
            got = load_cells(self.map_dump)
            return None if got is None else int(sum((at_repair[k] & ~got[k]).sum() for k in at_repair))

        t_end = t_rep + 20.0
        while time.monotonic() < t_end and missing() != 0:
            time.sleep(0.1)
        return {"cells_at_repair": int(sum(c.sum() for c in at_repair.values())), "cells_missing": missing(),
                "resynced_s": time.monotonic() - t_rep}

    def kill_router(self, host: str = "rovers") -> dict:
        """SIGKILL the site's router, start it again: seconds until the GCS reported the loss, and
        from the restart until the formation ran again."""
        import signal

        self.wait_formation(60, "formation before the router kill")
        old = self.routers[host]
        t_kill = time.monotonic()
        os.kill(old.pid, signal.SIGKILL)
        old.wait(10)
        lost = _wait(lambda: self._phase_since(t_kill, ("STALE", "LOST")), 30, "the GCS reporting the loss")
        self.routers[host] = self.router(host)
        t_up = time.monotonic()
        resumed = self.wait_formation(60, "the formation running again after the router restart")
        return {"loss_reported_s": lost - t_kill, "restart_s": t_up - t_kill, "resumed_s": resumed - t_up}

    def _speed_below(self, t0: float, v_m_s: float):
        """When every rover had reported a speed below ``v_m_s`` since ``t0`` (None: not all did)."""
        first = {}
        for e in self.rover_probe.since(t0, "pos"):
            if e["v"] < v_m_s:
                first.setdefault(e["s"], e["t"])
        return max(first.values()) if len(first) == len(SYSIDS) else None

    def _phase_since(self, t0: float, phases):
        """The first status since ``t0`` with a rover in one of ``phases``."""
        self.status()  # gcs run still alive
        return next((st["t"] for st in self.watch_probe.since(t0, "status") if set(st["phase"]) & set(phases)), None)


def _wait(pred, timeout_s: float, what: str, poll_s: float = 0.01):
    from tests.helpers import wait_for

    return wait_for(pred, timeout_s, what, poll_s)


def load_cells(path) -> dict | None:
    """The rock / mine / swept layers (bool) of a map state or a `gcs map watch --dump` file."""
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k].astype(bool) for k in ("rock", "mine", "swept")}
    except (OSError, ValueError, KeyError, EOFError):
        return None


# ---------------------------------------------------------------------- delay relay


async def _pipe(reader, writer, delay_s: float, jitter_s: float, rng: random.Random) -> None:
    """Forward reader -> writer, every chunk released ``delay +- jitter`` after it arrived, in order."""
    loop = asyncio.get_running_loop()
    q: asyncio.Queue = asyncio.Queue()

    async def release() -> None:
        while True:
            due, data = await q.get()
            wait = due - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            if data is None:
                break
            writer.write(data)
            await writer.drain()

    task = asyncio.create_task(release())
    last = 0.0
    try:
        while True:
            data = await reader.read(65536)
            last = max(last, loop.time() + delay_s + rng.uniform(-jitter_s, jitter_s))
            await q.put((last, data or None))
            if not data:
                break
        await task
    except (ConnectionError, OSError):
        pass
    finally:
        task.cancel()
        writer.close()


async def relay(listen: tuple[str, int], target: tuple[str, int], delay_ms: float, jitter_ms: float,
                seed: int = 1) -> None:
    """Accept TCP on ``listen``, connect each to ``target``, both directions delayed. Prints ``ready``."""
    rng = random.Random(seed)

    async def handle(r1, w1) -> None:
        try:
            r2, w2 = await asyncio.open_connection(*target)
        except OSError:
            w1.close()
            return
        d, j = delay_ms / 1000.0, jitter_ms / 1000.0
        await asyncio.gather(_pipe(r1, w2, d, j, rng), _pipe(r2, w1, d, j, rng))

    server = await asyncio.start_server(handle, *listen)
    print("ready", flush=True)
    async with server:
        await server.serve_forever()


# ---------------------------------------------------------------------- probe


def probe(a) -> int:
    """Print, as JSON lines with the monotonic time ``t``: ``pos`` (sysid, speed m/s) for every
    GLOBAL_POSITION_INT and ``sp`` (sysid) for every setpoint of the rovers ``a.sysid``, and
    ``status`` (per rover phase and link, formation errors, mission time) for fleet status."""
    import signal
    import threading

    from fleetbase.zenoh_security import session_security
    from fleetbase.zenoh_session import open_zenoh
    from protocols import keys
    from protocols.codec import CommandLong, GlobalPosition, MavCodec, PositionTargetLocalNed, SetMode

    sec = session_security(a.secrets, a.role, a.secrets is None, who="netns probe")
    session = open_zenoh("client", a.connect, (), 20.0, security=sec)
    lock = threading.Lock()

    def out(obj) -> None:
        with lock:
            sys.stdout.write(json.dumps({"t": round(time.monotonic(), 4), **obj}) + "\n")
            sys.stdout.flush()

    def on_up(s, codec, sample) -> None:
        for ev in codec.feed(sample.payload.to_bytes()):
            if isinstance(ev, GlobalPosition) and ev.sysid == s:
                out({"k": "pos", "s": s, "v": round(float((ev.vn_m_s ** 2 + ev.ve_m_s ** 2) ** 0.5), 3)})

    def on_down(s, codec, sample) -> None:
        evs = codec.feed(sample.payload.to_bytes())
        if any(isinstance(ev, PositionTargetLocalNed) for ev in evs):
            out({"k": "sp", "s": s})
        cmds = [type(ev).__name__ for ev in evs if isinstance(ev, (CommandLong, SetMode))]
        if cmds:  # the bring-up's commands (stream requests, GUIDED, arm)
            out({"k": "cmd", "s": s, "m": cmds})

    def on_status(sample) -> None:
        st = keys.check_status_schema(sample.payload.to_bytes())
        f = st.get("formation") or {}
        sb = st.get("standby") or {}
        out({"k": "status", "phase": [r["phase"] for r in st["rovers"]], "link": [r["link"] for r in st["rovers"]],
             "error": f.get("error"), "mission_t": (st.get("mission") or {}).get("t_s"),
             "sb": [sb.get("instance"), sb.get("role"), sb.get("epoch")] if sb else None})

    subs = []
    for s in a.sysid:
        up, down = MavCodec(system_id=250, component_id=1, datagrams=True), MavCodec(system_id=s, component_id=1,
                                                                                      datagrams=True)
        subs.append(session.declare_subscriber(keys.mavlink_up(a.fleet, s), lambda x, _s=s, _c=up: on_up(_s, _c, x)))
        if a.setpoints:
            subs.append(session.declare_subscriber(keys.mavlink_down(a.fleet, s),
                                                   lambda x, _s=s, _c=down: on_down(_s, _c, x)))
    if a.status:
        subs.append(session.declare_subscriber(keys.status(a.fleet), on_status))
    for key in a.count_key:
        subs.append(session.declare_subscriber(key, lambda x, _k=key: out({"k": "sample", "key": _k})))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    out({"k": "ready"})
    stop.wait()
    for s in subs:
        s.undeclare()
    session.close()
    return 0


def put(a) -> int:
    """Put a small payload on ``a.key`` every 0.1 s until SIGTERM; prints ``ready`` once open."""
    import signal
    import threading

    from fleetbase.zenoh_security import session_security
    from fleetbase.zenoh_session import open_zenoh

    session = open_zenoh("client", a.connect, (), 20.0, security=session_security(a.secrets, a.role, a.secrets is None,
                                                                                     who="netns put"))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print("ready", flush=True)
    while not stop.wait(0.1):
        session.put(a.key, b"{}")
    session.close()
    return 0


def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.netns", description="the netns test bed's relay and probe")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("relay", help="TCP forwarder adding delay +- jitter to every chunk, both directions")
    r.add_argument("listen", type=_hostport)
    r.add_argument("target", type=_hostport)
    r.add_argument("--delay-ms", type=float, default=50.0)
    r.add_argument("--jitter-ms", type=float, default=10.0)
    r.add_argument("--seed", type=int, default=1)
    q = sub.add_parser("probe", help="print rover positions / setpoints / fleet status as JSON lines")
    q.add_argument("--fleet", required=True)
    q.add_argument("--connect", action="append", required=True)
    q.add_argument("--sysid", type=int, action="append", default=[])
    q.add_argument("--setpoints", action="store_true")
    q.add_argument("--status", action="store_true")
    q.add_argument("--count-key", action="append", default=[], help="print a line for every sample on this key")
    q.add_argument("--secrets")
    q.add_argument("--role", default="operator")
    u = sub.add_parser("put", help="put PAYLOAD on KEY every 0.1 s until stopped")
    u.add_argument("--connect", action="append", required=True)
    u.add_argument("--key", required=True)
    u.add_argument("--secrets")
    u.add_argument("--role", default="gcs")
    a = p.parse_args(argv)
    if a.cmd == "put":
        return put(a)
    if a.cmd == "relay":
        try:
            asyncio.run(relay(a.listen, a.target, a.delay_ms, a.jitter_ms, a.seed))
        except KeyboardInterrupt:
            pass
        return 0
    return probe(a)


if __name__ == "__main__":
    sys.exit(main())
