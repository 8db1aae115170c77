"""`gcs map watch`: live map from Zenoh in the terminal (refreshing in place), optional PNG snapshots.

Legend: ``#`` rock, ``M`` mine, ``.`` swept, space unknown, ``0``-``9`` rovers (leader 0).
--dump FILE writes the reconstructed layers + seq (npz, atomic) whenever the map changed.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from fleetbase import zenoh_security


def register(sub):
    p = sub.add_parser("map", help="map tools")
    s2 = p.add_subparsers(dest="map_command", required=True)
    w = s2.add_parser("watch", help="subscribe to fleet/<F>/map and render it")
    w.add_argument("--fleet", required=True)
    w.add_argument("--connect", action="append", default=[], help="Zenoh endpoint (the router), e.g. tls/127.0.0.1:7447")
    w.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on (never a wildcard)")
    w.add_argument("--png", type=Path, default=None, help="write a PNG snapshot here on each refresh")
    w.add_argument("--dump", type=Path, default=None, help="write the reconstructed map (npz) on change")
    w.add_argument("--once", action="store_true", help="get the snapshot, render once, exit")
    w.add_argument("--width", type=int, default=80, help="terminal columns for the map")
    w.add_argument("--refresh-s", type=float, default=0.5)
    w.add_argument("--no-term", action="store_true", help="do not draw in the terminal")
    zenoh_security.add_arguments(w, default_role="watcher")
    w.set_defaults(func=run_command)


def render_text(rock, mine, swept, rovers, cell_size_m: float, width: int) -> str:
    n_r, n_c = rock.shape
    f = max(1, int(math.ceil(n_c / width)))
    h = int(math.ceil(n_r / f)) // 2 * 2 or 1
    fy = max(1, int(math.ceil(n_r / max(1, (h // 2)))))       # terminal cells are ~2x taller than wide

    def pool(a, fr, fc):
        rr, cc = int(math.ceil(n_r / fr)) * fr, int(math.ceil(n_c / fc)) * fc
        p = np.zeros((rr, cc), bool)
        p[:n_r, :n_c] = a.astype(bool)
        return p.reshape(rr // fr, fr, cc // fc, fc).any(axis=(1, 3))

    R, M, S = pool(rock, fy, f), pool(mine, fy, f), pool(swept, fy, f)
    g = np.full(R.shape, " ")
    g[S] = "."
    g[R] = "#"
    g[M] = "M"
    for i, r in enumerate(rovers):
        col = int(r["x_m"] / cell_size_m / f)
        row = int(r["y_m"] / cell_size_m / fy)
        if 0 <= row < g.shape[0] and 0 <= col < g.shape[1]:
            g[row, col] = str(i % 10)
    return "\n".join("".join(row) for row in g[::-1])      # north up


def run_command(a) -> int:
    from gcs.cli import UsageError
    from gcs.io.mapzenoh import MapSubscriber
    from gcs.mapping.render import render_png
    from gcs.mapping.store import atomic_write_bytes
    from protocols import keys

    try:
        keys.validate_fleet(a.fleet)
    except ValueError as e:
        raise UsageError(str(e)) from None
    security = zenoh_security.from_args(a, "gcs map watch")
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    sub = MapSubscriber(a.fleet, a.connect, a.listen, security)
    try:
        last_draw, dirty = 0.0, False
        while not stop["flag"]:
            dirty |= sub.poll(timeout_s=0.1)
            if sub.rock is None:
                if a.once and stop["flag"]:
                    break
                continue
            now = time.monotonic()
            if dirty and (a.once or now - last_draw >= a.refresh_s):
                last_draw, dirty = now, False
                if a.dump is not None:
                    import io
                    buf = io.BytesIO()
                    np.savez(buf, rock=sub.rock, mine=sub.mine, swept=sub.swept, seq=np.int64(sub.seq),
                             stats=np.array(json.dumps(sub.stats)))
                    atomic_write_bytes(a.dump, buf.getvalue())
                if a.png is not None:
                    xy = np.array([[r["x_m"], r["y_m"]] for r in sub.rovers]).reshape(-1, 2)
                    atomic_write_bytes(a.png, render_png(sub.rock, sub.mine, sub.swept,
                                                         cell_size_m=sub.snap.cell_size_m, rover_xy=xy,
                                                         title=f"fleet {a.fleet} seq {sub.seq}"))
                if not a.no_term:
                    txt = render_text(sub.rock, sub.mine, sub.swept, sub.rovers, sub.snap.cell_size_m, a.width)
                    sys.stdout.write(("" if a.once else "\x1b[H\x1b[2J") + txt +
                                     f"\nfleet {a.fleet} seq {sub.seq} rock {int(sub.rock.sum())} "
                                     f"mine {int(sub.mine.sum())} swept {int(sub.swept.sum())} {sub.stats}\n")
                    sys.stdout.flush()
                if a.once:
                    break
        return 0
    finally:
        sub.close()
