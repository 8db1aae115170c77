"""Where the time goes after the repair of a cut (issue 14, docs/multihost.md): reads what
``bench/netstall.py --zenoh-log debug --keep DIR`` kept and prints, per cut, the seconds after the
repair at which each step of the recovery happened, from every side's own record:

- ``links``: the rover site's router has its transports to both peer routers again (its zenoh log:
  "New transport opened ... whatami: router");
- ``gcs_pos``: the first rover position at the GCS site (``probe-gcs.jsonl``, a probe there; runs of
  netstall with ``--keep`` since this file exists) and ``gcs_cmd``: the first bring-up command or
  setpoint of the GCS at the rover site (``probe-rovers.jsonl`` ``cmd`` / ``sp``; before this file,
  the probe printed setpoints only);
- ``back``: the GCS's log "is back after" (the rover leaves LOST), per rover the last one;
  ``retries``: its "no answer while ..." lines in the window; ``active``: the last "-> ACTIVE";
- ``sp``: every rover received a setpoint again (the probe on host ``rovers``);
- ``resumed``: the bench's own "formation running again".

    python bench/resume_timeline.py DIR [--cuts cuts.jsonl] [--offset S]

``--offset``: wall-clock minus monotonic clock (s) of the run (default: now; logs are wall clock
UTC, the probes monotonic; the same boot). Ends with one JSON line (the rows).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import re
import sys
import time
from pathlib import Path

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _wall(stamp: str) -> float:
    """'2026-12-15T11:28:32.851695Z' or '2026-12-15 11:28:18,747' (UTC) -> epoch seconds."""
    s = stamp.replace("Z", "").replace(",", ".").replace("T", " ")
    return dt.datetime.fromisoformat(s).replace(tzinfo=dt.timezone.utc).timestamp()


def router_opens(path: Path) -> list[float]:
    """Wall times at which the router opened a transport to a peer router."""
    out = []
    for line in _ANSI.sub("", path.read_text(errors="replace")).splitlines():
        if "New transport opened" in line and "whatami: router" in line:
            out.append(_wall(line.split()[0]))
    return out


def gcs_lines(path: Path) -> list[tuple[float, str]]:
    out = []
    for line in path.read_text(errors="replace").splitlines():
        m = re.match(r"(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d+) (.*)", line)
        if m:
            out.append((_wall(m.group(1)), m.group(2)))
    return out


def jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


def _after(ts, t0, t1):
    return [t for t in ts if t0 <= t <= t1]


def per_rover_last_first(events, kind, t0, t1, sysids=(1, 2, 3)):
    """The time by which every rover had a ``kind`` event in [t0, t1] (None: not all)."""
    first = {}
    for e in events:
        if e["k"] == kind and t0 <= e["t"] <= t1:
            first.setdefault(e["s"], e["t"])
    return max(first.values()) if set(first) >= set(sysids) else None


def one_cut(c: dict, offset: float, opens: list[float], lines, probe, gprobe) -> dict:
    t_rep = c.get("t_rep") or c["t_cut"] + c.get("cut_s", 6.0)
    t_end = t_rep + (c.get("resumed_s") or 10.0) + 2.0
    w_rep, w_end = t_rep + offset, t_end + offset
    rel = lambda t: None if t is None else round(t - t_rep, 2)  # noqa: E731
    o = sorted(_after(opens, w_rep, w_end))
    row = {"t_rep": round(t_rep, 3), "links": rel(o[1] - offset) if len(o) >= 2 else None}
    gp = [e["t"] for e in gprobe if e["k"] == "pos" and t_rep <= e["t"] <= t_end]
    row["gcs_pos"] = rel(min(gp)) if gp else None
    cm = [e["t"] for e in probe if e["k"] in ("cmd", "sp") and t_rep <= e["t"] <= t_end]
    row["gcs_cmd"] = rel(min(cm)) if cm else None
    win = [(t - offset, msg) for t, msg in lines if w_rep <= t <= w_end]
    back = [t for t, m in win if "is back after" in m]
    row["back"] = rel(max(back)) if back else None
    row["retries"] = sum("no answer while" in m for _, m in win)
    act = [t for t, m in win if "-> ACTIVE" in m]
    row["active"] = rel(max(act)) if act else None
    row["resumed_on_position"] = sum("resumed on its first position" in m for _, m in win)
    row["sp"] = rel(per_rover_last_first(probe, "sp", t_rep, t_end))
    row["resumed"] = c.get("resumed_s") and round(c["resumed_s"], 2)
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir", type=Path)
    p.add_argument("--cuts", type=Path, default=None, help="the cuts (default DIR/cuts.jsonl)")
    p.add_argument("--offset", type=float, default=None, help="wall minus monotonic clock of the run (s)")
    a = p.parse_args(argv)
    clock = a.dir / "clock.json"
    offset = (a.offset if a.offset is not None else json.loads(clock.read_text())["wall_minus_monotonic_s"]
              if clock.exists() else time.time() - time.monotonic())
    cuts = []
    for ln in (a.cuts or a.dir / "cuts.jsonl").read_text().splitlines():
        ln = ln.split(" ", 2)[2] if ln.startswith("cut ") else ln
        if ln.strip().startswith("{") and "t_cut" in (c := json.loads(ln)):  # not the bench's last line
            cuts.append(c)
    opens = router_opens(a.dir / "router-rovers.log")
    lines = gcs_lines(a.dir / "gcs.log")
    probe, gprobe = jsonl(a.dir / "probe-rovers.jsonl"), jsonl(a.dir / "probe-gcs.jsonl")
    rows = [one_cut(c, offset, opens, lines, probe, gprobe) for c in cuts]
    keys = ("links", "gcs_pos", "gcs_cmd", "back", "retries", "active", "sp", "resumed")
    print("cut  " + "  ".join(f"{k:>8}" for k in keys))
    for i, r in enumerate(rows, 1):
        print(f"{i:3d}  " + "  ".join(f"{'-' if r[k] is None else r[k]:>8}" for k in keys))
    summary = {}
    for k in keys:
        v = sorted(r[k] for r in rows if r[k] is not None)
        summary[k] = {"min": v[0], "median": v[len(v) // 2], "max": v[-1]} if v else None
        print(f"{k:>8}: " + ("-" if not v else f"{v[0]} .. {v[-1]} (median {v[len(v) // 2]})"))
    print(json.dumps({"bench": "resume_timeline", "summary": summary, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
