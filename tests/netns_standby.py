"""Hot standby across the network-namespace bed (issue 14 item 3 on tests/netns.py): two `gcs run`
with one config and a [standby] table on two GCS hosts, ``gcs`` and ``gcs2``, each with its own
router in the mesh (``Bed(hosts=("rovers", "gcs", "gcs2", "watch"))``). Used by
tests/test_netns.py and ``bench/standby.py --netns``.

Cases, each on whichever ground station is active at the time (:meth:`Pair.kill_case`,
:meth:`Pair.cut_case`):

* **kill**: SIGKILL of the active; the standby takes over; the killed one is started again on its
  host and must come back as standby (no takeover while the other lives);
* **cut**: the active host's link cut at the bridge (the process keeps running, sure it is still
  active: a real partition); the standby takes over; on the repair the old active must step down,
  and whatever it sent with its old epoch meanwhile is dropped by the rovers' fence (counted).

Measured per case: fault -> the new active's first status at the watcher; the longest gap between
two setpoints each rover accepted (its receipts, ``sim.rover --receipts``); the rovers' own setpoint
timeouts (their log, sim/rover.py) in the case; the formation RMS over the takeover window against
the window before. Times are time.monotonic(), which every namespace shares.
"""

from __future__ import annotations

import json
import re
import signal
import time

import numpy as np

from tests.netns import SYSIDS, Mesh

TAKEOVER_S = 1.0
HOSTS = ("rovers", "gcs", "gcs2", "watch")


def _rms(errors) -> float | None:
    return round(float(np.sqrt(np.mean(np.square(errors)))), 4) if errors else None


def _wait(pred, timeout_s: float, what: str):
    from tests.helpers import wait_for

    return wait_for(pred, timeout_s, what)


def receipt_gaps(path, t0: float, t1: float) -> dict[int, float]:
    """Per rover: the longest time between two setpoints it accepted within [t0, t1] (monotonic s)."""
    rows = np.loadtxt(path, delimiter=",", ndmin=2)
    out = {}
    for sysid in SYSIDS:
        rx = np.sort(rows[(rows[:, 0] == sysid) & (rows[:, 2] >= t0) & (rows[:, 2] <= t1), 2])
        out[sysid] = round(float(np.max(np.diff(np.r_[t0, rx, t1]))), 3)
    return out


class Pair:
    """The two ground stations of ``mesh`` (started with ``hosts`` = HOSTS): ``gcs-<host>`` on each."""

    def __init__(self, mesh: Mesh, hosts=("gcs", "gcs2"), takeover_s: float = TAKEOVER_S) -> None:
        self.mesh, self.hosts, self.takeover_s = mesh, tuple(hosts), takeover_s
        self.procs: dict = {}
        self.logs: dict[str, str] = {}
        self.runs = {h: 0 for h in self.hosts}
        self.every_log: list[str] = []  # every run's log, the killed ones' too

    # ------------------------------------------------------------------ processes

    def start(self, host: str):
        from gcs.commands.demo import GCS

        m = self.mesh
        cfg = m.gcs_config(m.tmp / f"fleet-standby-{host}.toml", host,
                           f'[standby]\ntakeover_s = {self.takeover_s}\nstate = "{m.tmp}/state-{host}.json"\n'
                           f'instance = "gcs-{host}"\n')
        name = f"gcs-{host}-{self.runs[host]}"
        self.runs[host] += 1
        self.procs[host], self.logs[host] = m.run(host, name, [*GCS, "run", "--config", cfg]), name
        self.every_log.append(name)
        return self.procs[host]

    def role_changes(self) -> int:
        """Takeovers and step-downs so far, over every run of both (their logs)."""
        logs = [self.mesh.procs.log(n) for n in self.every_log]
        return sum(t.count("takes over") + t.count("steps down") for t in logs)

    def settled(self, timeout_s: float = 60.0) -> str:
        """Wait until exactly one of the two (both running) is active by its own log, and stays so
        for takeover_s + 0.5 s; its host."""
        def one_active():
            if any(p.poll() is not None for p in self.procs.values()):
                return None
            n = {h: self.log(h).count("takes over") - self.log(h).count("steps down") for h in self.hosts}
            act = [h for h in self.hosts if n[h] == 1]
            return act[0] if len(act) == 1 and sum(n.values()) == 1 else None

        end = time.monotonic() + timeout_s
        while True:
            first = _wait(one_active, max(1.0, end - time.monotonic()), "exactly one active ground station")
            time.sleep(self.takeover_s + 0.5)  # noqa: a standby that would take over has done so by now
            if one_active() == first:
                return first
            assert time.monotonic() < end, f"the election did not settle in {timeout_s} s"

    def log(self, host: str) -> str:
        return self.mesh.procs.log(self.logs[host])

    def take_fleet(self, timeout_s: float = 180.0) -> str:
        """Stop the mesh's plain `gcs run` (if any), start both ground stations: the host that became
        active, once the fleet is in formation under it and the other one is a standby."""
        from gcs.commands.demo import stop_process

        if self.mesh.gcs is not None:
            stop_process(self.mesh.gcs)
            self.mesh.gcs = None
        for h in self.hosts:
            self.start(h)
        t0 = time.monotonic()
        _wait(lambda: self.active_host(t0) and self.mesh.in_formation(t0), timeout_s,
              "the fleet in formation under one of the two ground stations")
        active = self.active_host(t0)
        other = self.other(active)
        _wait(lambda: "waiting" in self.log(other) and self.procs[other].poll() is None, timeout_s,
              f"gcs-{other} up")
        return self.settled(timeout_s)

    def other(self, host: str) -> str:
        return next(h for h in self.hosts if h != host)

    # ------------------------------------------------------------------ what the watcher saw

    def first_active(self, host: str, after: float):
        """The first status after ``after`` from gcs-<host> as the active one, in a running mission."""
        return next((st for st in self.mesh.watch_probe.since(after, "status")
                     if st.get("sb") and st["sb"][:2] == [f"gcs-{host}", "active"] and (st["mission_t"] or 0) > 0),
                    None)

    def active_host(self, after: float) -> str | None:
        """The host of the latest status's active ground station (since ``after``)."""
        st = self.mesh.watch_probe.last("status")
        if st is None or st["t"] < after or not st.get("sb") or st["sb"][1] != "active":
            return None
        return st["sb"][0].removeprefix("gcs-")

    def _window(self, t_fault: float, t_new: float, window_s: float) -> dict:
        """Receipt gaps, the rovers' timeouts and the formation RMS around a fault (waits for the
        rovers' receipts, flushed every second, to cover the window)."""
        m = self.mesh
        t_end = t_new + 1.0

        def covered() -> bool:
            try:
                rows = np.loadtxt(m.receipts, delimiter=",", ndmin=2)
            except (OSError, ValueError):
                return False
            return rows.size > 0 and rows[:, 2].max() >= t_end

        _wait(covered, 15.0, "the rovers' receipts past the takeover")
        gaps = receipt_gaps(m.receipts, t_fault - 1.0, t_end)
        return {"takeover_s": round(t_new - t_fault, 3), "max_setpoint_gap_s": max(gaps.values()), "gaps_s": gaps,
                "rover_timeouts": len(m.rover_timeouts(t_fault - 1.0, t_end)),
                "rms_before": _rms(m.follower_errors(t_fault - window_s, t_fault)),
                "rms_takeover": _rms(m.follower_errors(t_fault, t_fault + window_s))}

    # ------------------------------------------------------------------ the cases

    def kill_case(self, window_s: float = 3.0) -> dict:
        """SIGKILL of the active; the other takes over; the killed one restarted comes back as standby.
        ``extra_role_changes``: takeovers and step-downs beyond the one takeover (a flapping election)."""
        m, active = self.mesh, self.settled()
        new = self.other(active)
        m.wait_formation(60, "formation before the SIGKILL")
        changes = self.role_changes()
        t0 = time.monotonic()
        self.procs[active].send_signal(signal.SIGKILL)
        self.procs[active].wait(10)
        st = _wait(lambda: self.first_active(new, t0), 30, f"gcs-{new} active after the SIGKILL of gcs-{active}")
        time.sleep(max(0.0, t0 + window_s - time.monotonic()))  # the measurement window after the fault
        out = self._window(t0, st["t"], window_s)
        self.start(active)
        _wait(lambda: "waiting" in self.log(active), 180, f"gcs-{active} back")
        t_back = time.monotonic()
        time.sleep(self.takeover_s + 0.5)  # longer than takeover_s: it would have taken over by now
        out["returned_as_standby"] = "takes over" not in self.log(active)
        out["still_active_after_return"] = self.active_host(t_back) == new
        out["extra_role_changes"] = self.role_changes() - changes - 1
        return out

    def cut_case(self, cut_s: float = 4.0, window_s: float = 3.0) -> dict:
        """The active's host cut off for ``cut_s`` (its `gcs run` keeps running); the other takes over;
        after the repair the old active steps down. ``extra_role_changes``: beyond that takeover and
        that step-down, until one active is settled again (a flapping election)."""
        m, active = self.mesh, self.settled()
        new = self.other(active)
        m.wait_formation(60, "formation before the cut")
        downs, changes = self.log(active).count("steps down"), self.role_changes()
        m.bed.cut(active)
        t0 = time.monotonic()  # `ip link set down` has returned: the cut is in effect
        try:
            st = _wait(lambda: self.first_active(new, t0), 30, f"gcs-{new} active while gcs-{active} is cut off")
            time.sleep(max(0.0, t0 + cut_s - time.monotonic()))  # the length of the cut
        finally:
            m.bed.repair(active)
        t_rep = time.monotonic()
        out = self._window(t0, st["t"], window_s)
        _wait(lambda: self.log(active).count("steps down") > downs, 30, f"gcs-{active} stepping down after the repair")
        out |= {"t_cut": round(t0, 3), "t_rep": round(t_rep, 3),
                "cut_s": round(t_rep - t0, 2), "stepped_down_after_repair_s": round(time.monotonic() - t_rep, 2),
                "old_active_alive": self.procs[active].poll() is None,
                "rover_timeouts_until_stepdown": len(m.rover_timeouts(t0 - 1.0, time.monotonic()))}
        out["active_after"] = self.settled()
        out["extra_role_changes"] = self.role_changes() - changes - 2
        return out


    def split_case(self, split_s: float = 5.0) -> dict:
        """The two GCS hosts cut from each other only (nftables on gcs2: the direct gcs - gcs2 link
        drops everything; both keep their links to the rovers' and the watchers' routers): the role
        changes meanwhile and the rovers' timeouts. A router mesh routes around such a cut (through
        the rovers' router), so the two still hear each other: no split brain to begin with."""
        m = self.mesh
        active = self.settled()
        m.wait_formation(60, "formation before the split")
        changes, t0 = self.role_changes(), time.monotonic()
        m.bed.block("gcs2", "gcs")
        try:
            time.sleep(split_s)  # the length of the fault, not a wait for an outcome
        finally:
            m.bed.unblock("gcs2")
        t_end = time.monotonic()
        after = self.settled()
        return {"split_s": round(t_end - t0, 2), "role_changes": self.role_changes() - changes,
                "active_before": active, "active_after": after, "rover_timeouts": len(m.rover_timeouts(t0, t_end))}


def fence_counts(mesh: Mesh) -> dict:
    """Stop the sim rovers (SIGTERM: they log their counters) and return their setpoint timeouts and
    fence counters over the whole run."""
    from gcs.commands.demo import stop_process

    stop_process(mesh.sim)
    found = re.search(r"setpoint timeouts (\d+); fence (\{.*\})", mesh.procs.log("sim"))
    if not found:
        return {"setpoint_timeouts": None, "fence": None}
    return {"setpoint_timeouts": int(found.group(1)), "fence": json.loads(found.group(2).replace("'", '"'))}
