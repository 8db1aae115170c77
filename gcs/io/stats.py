"""Where the service loop's time goes: a few ``perf_counter`` deltas per tick.

The loop owns one ``LoopStats``. Per tick it records the time spent on inputs
since the previous tick (parsing and ingesting everything that arrived:
``Station.feed`` + ``Station.flush``), control (``Station.tick``: the fleet's
tick with its avoidance stage), encoding (setpoints and heartbeats to bytes,
while the station's Outgoing is iterated), sending (link ``send`` + tlog) and
status publishing, and
the number of events and setpoints. Costs a handful of clock reads per tick
and two per inbox batch; samples are kept in a bounded deque.

``summary()`` covers the mission window (ticks after all rovers became active),
with the process CPU time (all threads: Zenoh's included) over that window.
"""

from __future__ import annotations

import json
import time
from collections import deque
from pathlib import Path

import numpy as np

PARTS = ("inputs", "control", "encode", "send", "status")


class LoopStats:
    def __init__(self, max_samples: int = 100_000) -> None:
        self.inputs_s = 0.0  # accumulated since the previous tick
        self.events = 0
        self.batches = 0
        #: per tick: (monotonic tick start, inputs, control, encode, send, status [s], events, setpoints, in_mission)
        self.samples: deque[tuple] = deque(maxlen=max_samples)
        self.window: dict | None = None  # mission window start: monotonic, process CPU, stamp of first tick
        self.window_end: dict | None = None
        self.late = 0

    def add_inputs(self, dt_s: float, events: int) -> None:
        self.inputs_s += dt_s
        self.events += events
        self.batches += 1

    def tick(self, t_mono: float, control: float, encode: float, send: float, status: float, setpoints: int,
             in_mission: bool) -> None:
        if in_mission and self.window is None:
            self.window = {"mono_s": t_mono, "cpu_s": time.process_time()}
        self.samples.append((t_mono, self.inputs_s, control, encode, send, status, self.events, setpoints, in_mission))
        self.inputs_s = 0.0
        self.events = 0

    def close(self, t_mono: float) -> None:
        if self.window is not None and self.window_end is None:
            self.window_end = {"mono_s": t_mono, "cpu_s": time.process_time()}

    def last_ms(self) -> dict:
        """The last tick's parts in ms (for fleet status)."""
        if not self.samples:
            return {}
        s = self.samples[-1]
        return {p: round(1000 * v, 3) for p, v in zip(PARTS, s[1:6])}

    def summary(self) -> dict:
        rows = [s for s in self.samples if s[8]]
        out: dict = {"ticks": len(rows), "late_ticks": self.late}
        if len(rows) < 2 or self.window is None:
            return out
        a = np.array([r[:8] for r in rows], dtype=float)
        end = self.window_end or {"mono_s": time.monotonic(), "cpu_s": time.process_time()}
        wall = end["mono_s"] - self.window["mono_s"]
        total = a[:, 1:6].sum(axis=1)
        out.update({
            "window_start_mono_s": self.window["mono_s"], "window_end_mono_s": end["mono_s"],
            "wall_s": wall,
            "achieved_rate_hz": (len(rows) - 1) / (a[-1, 0] - a[0, 0]) if a[-1, 0] > a[0, 0] else None,
            "cpu_percent": 100.0 * (end["cpu_s"] - self.window["cpu_s"]) / wall if wall > 0 else None,
            "events_per_tick": float(a[:, 6].mean()), "setpoints_per_tick": float(a[:, 7].mean()),
            "ms": {name: _dist(a[:, 1 + k]) for k, name in enumerate(PARTS)} | {"total": _dist(total)},
            # every mission tick: monotonic start (s), the parts (ms), events; to line up with receipts
            "per_tick": [[round(r[0], 4), *(round(1000 * v, 2) for v in r[1:6]), int(r[6])] for r in a.tolist()],
        })
        return out

    def write(self, path: Path, extra: dict | None = None) -> None:
        path.write_text(json.dumps(self.summary() | (extra or {}), indent=2) + "\n")


def _dist(v: np.ndarray) -> dict:
    ms = 1000.0 * v
    return {"mean": round(float(ms.mean()), 3), "p50": round(float(np.percentile(ms, 50)), 3),
            "p99": round(float(np.percentile(ms, 99)), 3), "max": round(float(ms.max()), 3)}
