"""What the web station's page shows, without I/O: fleet status and the map in, compact update
frames out. The shell (gcs.io.web) feeds it from Zenoh and pushes its frames to every browser.

    on_status(status, now_s)       a fleet-status/1 dict (parsed), at the shell's clock now_s
    on_map(snapshot | delta)       a protocols.mapwire message -> "ok" | "gap" (ask for a snapshot)
    full(now_s) -> dict            everything, for a browser that just connected
    frame(now_s) -> dict | None    what changed since the last frame (the same for every browser)

A frame is small on purpose (sized for 1000 rovers): poses, speeds, pose ages and formation errors
go as flat number arrays (one per field, rover slot order) and only when a new status came; table
rows (phase, link, mode, armed, drops, alarm) only for the rovers whose row changed; map cells as
(flat index, BIT_* value) pairs of the deltas since the last frame; the formation's offsets, the
path and the alarms only when they changed. A status whose ``time_s`` went backwards, or with other
rovers, is a restarted `gcs run`: the next frame says ``restart`` and carries the whole state.
"""

from __future__ import annotations

import numpy as np

from protocols import mapwire as mw

#: the table's changing columns, in the order of a row (name and sysid are in the full message)
ROW_FIELDS = ("phase", "link", "mode", "armed", "drops", "alarm")
HEARTBEAT_S = 1.0  # a frame at least this often, so the page can show the status age


def _phase(r: dict):
    reason = r.get("reason")
    return f"{r.get('phase')} ({reason})" if reason else r.get("phase")


def _drops(r: dict):
    d = r.get("drops")
    return d.get("dropped") if isinstance(d, dict) else d


def rle(values: np.ndarray) -> list[int]:
    """Run-length code of a flat uint8 array: [value, count, value, count, ...]."""
    v = np.asarray(values, dtype=np.uint8).ravel()
    if v.size == 0:
        return []
    edges = np.flatnonzero(np.diff(v)) + 1
    starts = np.r_[0, edges]
    counts = np.diff(np.r_[starts, v.size])
    return np.column_stack([v[starts], counts]).ravel().tolist()


def unrle(codes) -> np.ndarray:
    c = np.asarray(codes, dtype=np.int64).reshape(-1, 2)
    return np.repeat(c[:, 0].astype(np.uint8), c[:, 1])


class StationView:
    """The last fleet status and the map of one fleet, and what the page has been sent of them."""

    def __init__(self, fleet: str, read_only: bool = False, role: str = "") -> None:
        self.fleet, self.read_only, self.role = fleet, bool(read_only), role
        self.status: dict | None = None
        self.status_at_s: float | None = None  # shell clock of the last status
        self.names: list[str] = []
        self.restarts = 0
        self.want_snapshot = True  # the shell asks the map queryable for a snapshot and clears this
        self._new_status = False
        self._restart = False
        self._rows: list[tuple] = []
        self._sent_rows: list[tuple] = []
        self._sent = {"formation": None, "path": None, "alarms": None, "mission": None}
        self._last_frame_s = -np.inf
        # the map: one uint8 per cell (BIT_* flags), its geometry and sequence number
        self.cells: np.ndarray | None = None
        self.geometry: dict | None = None
        self.seq = -1
        self._map_full = False
        self._map_idx: list[np.ndarray] = []
        self._map_val: list[np.ndarray] = []
        self.counts = {"statuses": 0, "snapshots": 0, "deltas": 0, "gaps": 0, "frames": 0}

    # ------------------------------------------------------------------ inputs

    def on_status(self, st: dict, now_s: float) -> None:
        rovers = st.get("rovers") or []
        names = [str(r.get("name")) for r in rovers]
        old = self.status
        if old is not None and (names != self.names or (st.get("time_s") or 0) < (old.get("time_s") or 0)):
            self._restart = True
            self.want_snapshot = True  # its map may have started over: deltas with old seqs would be ignored
            self.restarts += 1
        self.status, self.status_at_s, self.names = st, float(now_s), names
        alarmed = {str(a.get("rover")) for a in (st.get("alarms") or ()) if isinstance(a, dict)}
        self._rows = [(_phase(r), r.get("link"), r.get("mode_name", r.get("mode")), r.get("armed"), _drops(r),
                       (",".join(map(str, r["alarms"])) if isinstance(r.get("alarms"), list) else r.get("alarms"))
                       or ("alarm" if (r.get("name") in alarmed or str(r.get("sysid")) in alarmed) else ""))
                      for r in rovers]
        self._new_status = True
        self.counts["statuses"] += 1

    def on_map(self, msg) -> str:
        """A decoded MAPWIRE message (a snapshot always replaces the map: the shell asks for one only when
        it needs it). ``"gap"``: a delta does not follow (or no map yet): get a snapshot."""
        if isinstance(msg, mw.Snapshot):
            rows, cols = msg.shape
            self.cells = (msg.rock | (msg.mine << 1) | (msg.swept << 2)).astype(np.uint8).ravel()
            self.geometry = {"rows": rows, "cols": cols, "cell": msg.cell_size_m, "x0": msg.origin_x_m,
                             "y0": msg.origin_y_m}
            self.seq = msg.seq
            self._map_full, self._map_idx, self._map_val = True, [], []
            self.counts["snapshots"] += 1
            return "ok"
        if self.cells is None or tuple(msg.shape) != (self.geometry["rows"], self.geometry["cols"]):
            return "gap"
        if msg.seq <= self.seq:
            return "ok"
        if msg.seq != self.seq + 1:
            self.counts["gaps"] += 1
            return "gap"
        idx = msg.rows.astype(np.int64) * self.geometry["cols"] + msg.cols
        self.cells[idx] = msg.values
        self.seq = msg.seq
        self._map_idx.append(idx)
        self._map_val.append(msg.values.astype(np.uint8))
        self.counts["deltas"] += 1
        return "ok"

    # ----------------------------------------------------------------- outputs

    def _age(self, now_s: float):
        return None if self.status_at_s is None else round(now_s - self.status_at_s, 2)

    def _dynamic(self) -> dict:
        st = self.status
        rovers = st.get("rovers") or []
        poses = [r.get("pose") or {} for r in rovers]
        col = lambda k: [p.get(k) for p in poses]  # noqa: E731
        form = st.get("formation") or {}
        return {"time_s": st.get("time_s"), "x": col("x"), "y": col("y"), "th": col("theta_deg"), "v": col("v"),
                "page": [r.get("pose_age_s") for r in rovers], "ferr": form.get("error")}

    def _changing(self) -> dict:
        st = self.status or {}
        form = st.get("formation") or None
        return {"formation": None if form is None else {k: form.get(k) for k in ("leader", "order", "offsets")},
                "path": None if form is None else form.get("path"),
                "alarms": st.get("alarms") or [], "mission": st.get("mission")}

    def _map_message(self) -> dict | None:
        if self.cells is None:
            return None
        return {**self.geometry, "seq": self.seq, "rle": rle(self.cells)}

    def full(self, now_s: float) -> dict:
        """The whole state, for a browser that just connected (also after a restart)."""
        msg = {"t": "full", "fleet": self.fleet, "read_only": self.read_only, "role": self.role,
               "restarts": self.restarts, "age": self._age(now_s), "row_fields": ROW_FIELDS}
        if self.status is not None:
            st = self.status
            msg |= {"names": self.names, "sysids": [r.get("sysid") for r in st.get("rovers") or []],
                    "rows": self._rows, **self._dynamic(), **self._changing()}
        msg["map"] = self._map_message()
        return msg

    def frame(self, now_s: float) -> dict | None:
        """What changed since the previous frame; None when nothing did and a heartbeat is not due."""
        if self._restart:
            self._restart = False
            self._mark_sent()
            self._last_frame_s = now_s
            self.counts["frames"] += 1
            return self.full(now_s) | {"t": "full", "restart": True}
        out: dict = {}
        if self._new_status:
            out |= self._dynamic()
            changed = {i: row for i, row in enumerate(self._rows)
                       if i >= len(self._sent_rows) or self._sent_rows[i] != row}
            if changed:
                out["rows"] = changed
            for k, v in self._changing().items():
                if v != self._sent[k]:
                    out[k] = v
            if len(self._rows) != len(self._sent_rows):
                out |= {"names": self.names, "sysids": [r.get("sysid") for r in self.status.get("rovers") or []]}
        if self._map_full:
            out["map"] = self._map_message()
        elif self._map_idx:
            out["cells"] = [np.concatenate(self._map_idx).tolist(), np.concatenate(self._map_val).tolist()]
        if not out and now_s - self._last_frame_s < HEARTBEAT_S:
            return None
        self._mark_sent()
        self._last_frame_s = now_s
        self.counts["frames"] += 1
        return {"t": "u", "age": self._age(now_s), "restarts": self.restarts, **out}

    def _mark_sent(self) -> None:
        self._new_status = False
        self._sent_rows = list(self._rows)
        self._sent = self._changing()
        self._map_full, self._map_idx, self._map_val = False, [], []
