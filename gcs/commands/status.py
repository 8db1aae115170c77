"""`gcs status`: watch the fleet status that `gcs run` publishes on Zenoh (``fleet/<fleet>/status``).

    gcs status --fleet sim                       live table, redrawn on each status (~2 Hz)
    gcs status --fleet sim --once                one table, then exit
    gcs status --fleet sim --once --json         the raw status JSON (schema fleet-status/1)

The session follows the project's Zenoh policy (multicast scouting off,
explicit endpoints): by default a client of the router on tcp/127.0.0.1:7447,
the endpoint of `gcs router` and of deploy/fleet-sim.toml. With no status
within ``--timeout-s`` it says so and exits with code 1.
"""

from __future__ import annotations

import argparse
import queue
import sys
import time

from fleetbase import zenoh_security, zenoh_session

from gcs.commands.zenoh_client import add_session_arguments, default_connect
COLUMNS = ("rover", "sysid", "phase", "link", "mode", "armed", "speed", "pose age s", "drops", "alarms")


def register(sub):
    p = sub.add_parser("status", help="watch the fleet status `gcs run` publishes on Zenoh (live table, --once, --json)",
                       description=__doc__.split("`: ", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_session_arguments(p)
    p.add_argument("--once", action="store_true", help="print the first status received, then exit")
    p.add_argument("--json", action="store_true", help="print the raw status JSON, one object per line")
    p.add_argument("--timeout-s", type=float, default=5.0,
                   help="give up (exit 1) when no status arrived within this many seconds (default 5)")
    zenoh_security.add_arguments(p, default_role="watcher")
    p.set_defaults(func=run_command)


def _cell(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def _phase(r: dict):
    """The phase, with the reason a rover waits or is held (gcs.fleet.authority) when there is one."""
    reason = r.get("reason") or r.get("waiting_for")  # waiting_for: the bring-up (gcs.fleet.vehicle)
    return f"{r.get('phase')} ({reason})" if reason else r.get("phase")


def rover_row(r: dict, fleet_alarms: dict | None = None) -> tuple[str, ...]:
    """One table row from one rover of a fleet-status/1 payload (absent fields print as '-');
    ``fleet_alarms``: rover name -> causes of the payload's fleet alarms, for its alarms cell."""
    pose = r.get("pose") or {}
    drops = r.get("drops")
    alarms = r.get("alarms") or (fleet_alarms or {}).get(r.get("name"))
    if isinstance(alarms, (list, tuple)):
        alarms = ",".join(map(str, alarms)) or None
    return tuple(_cell(v) for v in (
        r.get("name"), r.get("sysid"), _phase(r), r.get("link"), r.get("mode_name", r.get("mode")),
        r.get("armed"), pose.get("v"), pose.get("age_s"),
        drops.get("dropped") if isinstance(drops, dict) else drops, alarms))


def render_table(st: dict) -> str:
    """The status as a text table: a header line (fleet, clock, mission) and one row per rover."""
    mission = st.get("mission") or {}
    t = mission.get("t_s")
    head = (f"fleet {st.get('fleet', '?')}  time {_cell(st.get('time_s'))} s  mission "
            + (f"{t:.1f} / {mission.get('duration_s') or 0:.0f} s" if t is not None else "not started"))
    tick = st.get("tick")
    if isinstance(tick, dict):
        head += f"  ticks {tick.get('ticks', '-')} (late {tick.get('late', '-')})"
    by_rover: dict = {}
    for a in st.get("alarms") or ():  # fleet alarms (gcs.fleet.alarms) in their rover's row
        if isinstance(a, dict):
            by_rover.setdefault(a.get("rover"), []).append(a.get("cause", "?"))
    rows = [COLUMNS] + [rover_row(r, by_rover) for r in st.get("rovers", [])]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in rows]
    for a in st.get("alarms") or ():  # fleet alarms (gcs.fleet.alarms): rover, cause, since
        if isinstance(a, dict):
            lines.append(f"ALARM {a.get('rover', '?')}: {a.get('cause', '?')} (since {a.get('since_wall') or a.get('since_s')})")
    faults = st.get("faults") if isinstance(st.get("faults"), dict) else {}
    alarms = [f"ALARM {a.get('part')}: {a.get('cause')} (for {_cell(a.get('for_s'))} s, {a.get('errors')} errors)"
              for a in faults.get("alarms", []) if isinstance(a, dict)]  # the GCS's own parts (gcs.io.guard)
    return "\n".join([head, *alarms, *lines])


class StatusWatch:
    """A Zenoh subscriber to one fleet's status; samples go from Zenoh's threads to a queue."""

    def __init__(self, fleet: str, mode: str, connect, listen, security=None) -> None:
        import zenoh

        from fleetbase.queues import BoundedQueue
        from fleetbase.zenoh_session import zenoh_config
        from protocols import keys

        self.key = keys.status(fleet)
        self.inbox = BoundedQueue(256)  # a watcher that falls behind drops old statuses (counted), never grows
        self.bad = 0
        self.session = zenoh.open(zenoh_config(mode, connect, listen, security))
        try:
            self.sub = self.session.declare_subscriber(self.key, lambda s: self.inbox.put(s.payload.to_bytes()))
        except BaseException:
            self.session.close()
            raise

    def next(self, timeout_s: float) -> tuple[dict, bytes] | None:
        """The next valid status (parsed, raw), or None after timeout_s. Bad payloads are counted, skipped."""
        from protocols import keys

        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                raw = self.inbox.get(timeout=left)
            except queue.Empty:
                return None
            try:
                return keys.check_status_schema(raw), raw
            except ValueError as e:
                self.bad += 1
                if self.bad == 1:
                    print(f"gcs status: ignoring a bad payload on {self.key}: {e}", file=sys.stderr)
        return None

    def close(self) -> None:
        self.session.close()


def run_command(args) -> int:
    from gcs.errors import UsageError
    from protocols import keys

    try:
        keys.validate_fleet(args.fleet)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if not args.timeout_s > 0:
        raise UsageError(f"--timeout-s must be > 0, got {args.timeout_s}")
    security = zenoh_security.from_args(args, "gcs status")
    connect = args.connect or default_connect(security, args.mode == "client")
    zenoh_session.check_endpoints(args.listen, connect, security)  # a UserError (exit 2), not "could not open"
    try:
        watch = StatusWatch(args.fleet, args.mode, connect, args.listen, security)
    except Exception as e:  # zenoh.ZError: no router answered (client mode)
        print(f"gcs status: error: could not open a Zenoh session (mode {args.mode}, connect={connect}): {e}",
              file=sys.stderr)
        return 1
    try:
        return _watch(watch, args, connect)
    finally:
        watch.close()


def _watch(watch: StatusWatch, args, connect) -> int:
    live = not args.once and not args.json and sys.stdout.isatty()
    got = watch.next(args.timeout_s)
    if got is None:
        print(f"gcs status: no status on {watch.key} within {args.timeout_s:g} s "
              f"(is `gcs run` running for fleet {args.fleet!r}, with Zenoh reachable at {', '.join(connect) or '-'}?)",
              file=sys.stderr)
        return 1
    last_s = time.monotonic()
    while True:
        st, raw = got
        if args.json:
            sys.stdout.write(raw.decode("utf-8", "replace").strip() + "\n")
        else:
            sys.stdout.write(("\x1b[H\x1b[2J" if live else "") + render_table(st) + "\n" + ("" if live else "\n"))
        sys.stdout.flush()
        if args.once:
            return 0
        while (got := watch.next(1.0)) is None:
            if live:
                sys.stdout.write(f"\rno status for {time.monotonic() - last_s:.0f} s")
                sys.stdout.flush()
        last_s = time.monotonic()
