"""The operator's commands in `gcs run`: the Zenoh queryable ``fleet/<name>/cmd``
(protocols.command), handed to the loop thread, applied by the sans-I/O station
(``Station.command``), answered, and written to the audit log.

Zenoh calls the queryable on its own threads: the callback only puts the query in a bounded
queue (full: refused at once, "busy"); the loop calls :meth:`OperatorCommands.serve` between
ticks, which applies each command on the loop thread, sends what it calls for, replies and
appends one JSON line to the audit log::

    {"time_utc": "2026-12-15T00:10:02.123Z", "fleet_time_s": 123.4, "credential": "unknown",
     "request": {"v": 1, "cmd": "readmit", "rover": 3}, "ok": true, "reason": "..."}

``credential`` is the query's Zenoh attachment (UTF-8 text; `gcs ctl` sends ``role=<role>
user=<login>``), "unknown" without one: client-declared, recorded, never trusted (the router's
ACL is what lets only the operator role query the key). A query refused at once as busy is
audited too (``fleet_time_s`` null). The log is next to the tlog (else in the output directory,
else the working directory) as ``commands.jsonl`` unless ``[fleet] audit_log`` names it. A
write that fails (disk full, read-only) is logged once and counted; the command still counts.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from datetime import datetime, timezone
from pathlib import Path

from protocols.command import Reply, command_key, encode_reply

log = logging.getLogger("gcs.operator")

QUEUE_MAX = 64          # waiting commands; more are refused at once
AUDIT_NAME = "commands.jsonl"
#: default rejoin speed cap, as a multiple of the scenario's v_d
REJOIN_DEFAULT_X_VD = 1.5


def authority_params(cfg, sc) -> dict:
    """FleetParams fields of the [fleet] keys rearm, rejoin_speed_max_m_s and on_leader_loss
    (the cap converted to world units per second); ConfigError if the cap cannot catch up."""
    from .config import ConfigError

    cap_m_s = cfg.rejoin_speed_max_m_s
    cap = REJOIN_DEFAULT_X_VD * sc.v_d if cap_m_s is None else cap_m_s / cfg.metres_per_unit
    if not cap > sc.v_d:
        raise ConfigError(f"{cfg.source}: key 'fleet.rejoin_speed_max_m_s' = {cap_m_s} must be above the formation "
                          f"speed {sc.v_d * cfg.metres_per_unit:g} m/s (v_d of {sc.source}), or a rover never catches up")
    return {"rearm": cfg.rearm, "rejoin_speed_max": cap, "on_leader_loss": cfg.on_leader_loss}


def attach_operations(cfg, sc, fleet) -> None:
    """``fleet.operations`` (gcs.fleet.operations.MissionContext) of the config and scenario; with
    [mission] kind = "none" the fleet starts idle: no mission, rovers HELD before they are armed."""
    from gcs.fleet.operations import MissionContext, go_idle

    p = fleet.params
    ctl = fleet.mission.controller
    fleet.operations = MissionContext(
        controller=ctl, path=sc.path, ref_lead=sc.ref_lead, v_d=sc.v_d, limit=sc.actuator.limit,
        min_speed=sc.actuator.min_speed, max_speed=sc.actuator.max_speed, rejoin_speed_max=p.rejoin_speed_max,
        duration_s=p.duration_s, nominal_dt_s=p.nominal_dt_s, service=cfg.mission.kind == "none",
        actuator=sc.actuator, approach=getattr(sc, "approach", True))
    if cfg.mission.kind == "none":
        go_idle(fleet, fleet.operations)


def _bundled(name: str, folder: str) -> Path:
    """A bundled file (gcs/data/<folder>/<name>.toml) for a bare name, else the path as given."""
    import gcs

    if "/" not in name and not name.endswith(".toml"):
        return Path(gcs.__file__).resolve().parent / "data" / folder / f"{name}.toml"
    return Path(name)


def resolve_files(req) -> dict:
    """What a command names on the service's disk, read here (the station does no I/O): ``gains``
    -> a Gains, ``start`` with ``scenario`` -> its path and ref_lead. CommandError with the loader's
    message when the file cannot be read or is not one."""
    from fleetbase.errors import UserError
    from protocols.command import CommandError

    try:
        if req.cmd == "gains":
            from gcs.control.gains import load_gains
            return {"gains": load_gains(_bundled(req.gains, "gains"))}
        if req.cmd == "start" and req.scenario is not None:
            from gcs.scenario import load_scenario
            sc = load_scenario(_bundled(req.scenario, "scenarios"))
            return {"path": sc.path, "ref_lead": sc.ref_lead}
    except (UserError, OSError, ValueError) as exc:
        raise CommandError(f"{req.cmd}: {exc}") from None
    return {}


def audit_path(cfg) -> Path:
    if cfg.audit_log is not None:
        return Path(cfg.audit_log)
    if cfg.tlog is not None:
        return Path(cfg.tlog).parent / AUDIT_NAME
    return (Path(cfg.out) if cfg.out is not None else Path.cwd()) / AUDIT_NAME


def _credential(query) -> str:
    att = getattr(query, "attachment", None)
    if att is None:
        return "unknown"
    try:
        return att.to_string() or "unknown"
    except Exception:  # not UTF-8: say so, do not guess
        return "undecodable attachment"


def _request_json(payload: bytes):
    try:
        return json.loads(payload)
    except ValueError:
        return payload[:500].decode("utf-8", "replace")


class OperatorCommands:
    """The command queryable of one `gcs run` and its audit log."""

    def __init__(self, session, fleet: str, audit: Path) -> None:
        self.key = command_key(fleet)
        self.audit = Path(audit)
        self.queries: queue.Queue = queue.Queue(maxsize=QUEUE_MAX)
        self.counts = {"accepted": 0, "refused": 0, "busy": 0, "audit_write_errors": 0}
        self._audit_failed = False
        self._audit_lock = threading.Lock()
        self.resolve = resolve_files
        self.qbl = session.declare_queryable(self.key, self._on_query)
        log.info("operator commands on %s; audit log %s", self.key, self.audit)

    def _on_query(self, query) -> None:  # a Zenoh thread
        try:
            self.queries.put_nowait(query)
        except queue.Full:
            self.counts["busy"] += 1
            reply = Reply(False, "busy: too many commands waiting, try again")
            query.reply(self.key, encode_reply(reply))
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self.write_audit(None, _credential(query), payload, reply)

    def serve(self, station, now_s: float, send_all) -> int:
        """Apply every waiting command (loop thread): send what it calls for, reply, audit."""
        n = 0
        while True:
            try:
                q = self.queries.get_nowait()
            except queue.Empty:
                return n
            n += 1
            payload = q.payload.to_bytes() if q.payload is not None else b""
            reply, out = station.command(payload, now_s, self.resolve)
            send_all(out)
            self.counts["accepted" if reply.ok else "refused"] += 1
            (log.info if reply.ok else log.warning)("operator command %s: %s: %s", payload[:200],
                                                    "accepted" if reply.ok else "refused", reply.reason)
            try:
                q.reply(self.key, encode_reply(reply))
            except Exception as exc:  # the client went away: the command stands
                log.debug("command reply failed: %s", exc)
            self.write_audit(now_s, _credential(q), payload, reply)
            del q

    def write_audit(self, now_s: float | None, credential: str, payload: bytes, reply: Reply) -> None:
        """One line (``now_s`` None: refused on a Zenoh thread, busy); lines never interleave."""
        line = json.dumps({"time_utc": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
                           "fleet_time_s": None if now_s is None else round(now_s, 3), "credential": credential,
                           "request": _request_json(payload), "ok": reply.ok, "reason": reply.reason})
        with self._audit_lock:
            self._append(line)

    def _append(self, line: str) -> None:
        try:
            self.audit.parent.mkdir(parents=True, exist_ok=True)
            with open(self.audit, "a") as fh:
                fh.write(line + "\n")
        except OSError as exc:
            self.counts["audit_write_errors"] += 1
            if not self._audit_failed:
                self._audit_failed = True
                log.error("cannot write the audit log %s: %s (commands still applied; counted)", self.audit, exc)

    def close(self) -> None:
        self.qbl.undeclare()
