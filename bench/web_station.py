"""The web station (`gcs web`) with 1000 rovers and three browsers: its CPU and the bytes it pushes.

    .venv/bin/python bench/web_station.py [--rovers 1000] [--clients 3] [--seconds 20] [--status-hz 2] [--browsers]

The source is synthetic (said so in the output): this process publishes, on a local insecure
router, a fleet-status/1 payload of N moving rovers (every field `gcs run` puts there, formation
errors included) at --status-hz and a MAPWIRE delta of 20 swept cells at 5 Hz (after a snapshot
served from the map queryable). `gcs web --insecure` runs as its own process, and --clients
WebSocket clients in this process read every frame (--browsers: headless Chromium pages of the
real page instead, which also report the frames they handled and their script time per second;
the first page's screenshot goes to out/web-station-bench.png). Measured over --seconds after a warm-up:
`gcs web`'s CPU (user + system, /proc), the bytes per second each client receives, and, as the
same-run baseline, the bytes per second of the fleet-status/1 JSON a page would get if the status
were forwarded every time (the ratio is what the compact frames save). Where the compact
fleet-status/2 exists (what `gcs run` publishes for 50+ rovers) that is what is published, and
its rate is reported too. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fleetbase.ports import free_port  # noqa: E402
from protocols import keys  # noqa: E402
from protocols import mapwire as mw  # noqa: E402

FLEET = "bweb"
#: publish the compact fleet-status/2 where protocols.keys has it (what `gcs run` sends for 50+ rovers)
COMPACT = "compact" in keys.encode_status.__code__.co_varnames
GRID = 300


def synthetic_status(n: int, t: float, rng) -> dict:
    x = np.arange(n) % 40 * 7.0 + t
    y = np.arange(n) // 40 * 7.0 + np.sin(t + np.arange(n))
    rovers = [{"sysid": i % 250 + 1, "name": f"r{i}", "slot": i, "url": f"zenoh://{FLEET}/{i % 250 + 1}",
               "phase": "ACTIVE", "link": "up", "heartbeat_age_s": round(float(rng.uniform(0, 1)), 3), "mode": 15,
               "mode_name": "GUIDED", "armed": True,
               "pose": {"x": round(float(x[i]), 3), "y": round(float(y[i]), 3), "theta_deg": round(float(rng.uniform(-180, 180)), 2),
                        "v": round(float(rng.uniform(1.8, 2.2)), 3), "age_s": round(float(rng.uniform(0, 0.2)), 3)},
               "local_ned_m": [round(float(y[i]), 3), round(float(x[i]), 3)], "last_statustext": None, "sys_status": None,
               "reason": None, "rejoining": False, "reboots": 0, "pose_age_s": round(float(rng.uniform(0, 0.2)), 3),
               "drops": {"dropped": 0, "bad_crc": 0, "unknown": 0}} for i in range(n)]
    err = [None] + np.round(rng.uniform(0, 2, n - 1), 3).tolist()
    return {"time_s": round(t, 3), "mission": {"started": True, "t_s": round(t, 3), "duration_s": None},
            "rovers": rovers, "alarms": [], "fleet": FLEET,
            "formation": {"leader": 0, "order": list(range(n)), "offsets": [[0.0] * n, [0.0] * n], "error": err,
                          "path": [np.linspace(0, 300, 49).round(2).tolist(), [150.0] * 49]}}


def cpu_s(pid: int) -> float:
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


async def clients(url: str, n: int, seconds: float, warmup: float) -> list[int]:
    import aiohttp

    counts = [0] * n
    measuring = asyncio.Event()

    async def one(k: int):
        async with aiohttp.ClientSession() as s, s.ws_connect(url) as ws:
            async for msg in ws:
                if measuring.is_set():
                    counts[k] += len(msg.data)

    tasks = [asyncio.create_task(one(k)) for k in range(n)]
    await asyncio.sleep(warmup)
    measuring.set()
    await asyncio.sleep(seconds)
    for t in tasks:
        t.cancel()
    return counts


def chromium_pages(url: str, n: int, profile_root: Path):
    """n headless Chromium pages on url (Debian's chromium + chromium-driver, as tests/test_web_browser.py)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    drivers = []
    for k in range(n):
        opts = webdriver.ChromeOptions()
        opts.binary_location = "/usr/bin/chromium"
        for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                     "--disable-background-networking", "--disable-component-update", "--disable-sync",
                     f"--user-data-dir={profile_root / f'p{k}'}", "--window-size=1400,900"):
            opts.add_argument(flag)
        d = webdriver.Chrome(service=Service(executable_path="/usr/bin/chromedriver"), options=opts)
        d.get(url)
        drivers.append(d)
    return drivers


def page_counters(drivers) -> list[dict]:
    return [d.execute_script("const s = window.station; return {bytes: s.bytes, frames: s.frames, "
                             "handle_ms: s.handleMs, draw_ms: s.drawMs, draws: s.draws};") for d in drivers]


def main() -> None:
    import zenoh

    from fleetbase.zenoh_session import open_zenoh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rovers", type=int, default=1000)
    ap.add_argument("--clients", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--status-hz", type=float, default=2.0)
    ap.add_argument("--browsers", action="store_true",
                    help="the clients are headless Chromium pages (also: their frames and JS time per second)")
    a = ap.parse_args()
    ep, http_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    py = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))"]
    procs = [subprocess.Popen([sys.executable, "-m", "gcs.io.router", "--listen", ep, "--insecure"], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)]
    try:
        procs[0].stdout.readline()
        session = open_zenoh("client", [ep], (), 10.0)
        rng = np.random.default_rng(1)
        z = np.zeros((GRID, GRID), dtype=np.uint8)
        snap = mw.encode_snapshot(0, 1.0, 0.0, 0.0, z, z, z)
        qbl = session.declare_queryable(keys.map_key(FLEET), lambda q: q.reply(keys.map_key(FLEET), snap))
        status_pub = session.declare_publisher(keys.status(FLEET))
        map_pub = session.declare_publisher(keys.map_key(FLEET), congestion_control=zenoh.CongestionControl.DROP)
        web = subprocess.Popen([*py, "web", "--fleet", FLEET, "--connect", ep, "--listen", f"127.0.0.1:{http_port}",
                                "--insecure"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(web)
        assert "ready" in web.stdout.readline()
        stop = False
        raw_bytes = [0, 0]  # fleet-status/1 bytes, bytes published

        def publish():
            t0, seq, k = time.monotonic(), 0, 0
            next_status = next_map = t0
            cells = rng.permutation(GRID * GRID)
            while not stop:
                now = time.monotonic()
                if now >= next_status:
                    st = synthetic_status(a.rovers, now - t0, rng)
                    full = keys.encode_status(st)
                    payload = keys.encode_status(st, compact=True) if COMPACT else full
                    status_pub.put(payload)
                    raw_bytes[0] += len(full)
                    raw_bytes[1] += len(payload)
                    next_status += 1.0 / a.status_hz
                if now >= next_map:
                    seq += 1
                    c = cells[k:k + 20]
                    k += 20
                    map_pub.put(mw.encode_delta(seq, (GRID, GRID), c // GRID, c % GRID, np.full(len(c), 4)))
                    next_map += 0.2
                time.sleep(0.005)

        import threading
        th = threading.Thread(target=publish, daemon=True)
        th.start()
        warmup = 3.0
        c0 = [None]

        async def run():
            task = asyncio.create_task(clients(f"http://127.0.0.1:{http_port}/ws", a.clients, a.seconds, warmup))
            await asyncio.sleep(warmup)
            c0[0] = (cpu_s(web.pid), time.monotonic(), *raw_bytes)
            counts = await task
            return counts, (cpu_s(web.pid), time.monotonic(), *raw_bytes)

        pages = {}
        if a.browsers:
            import tempfile

            tmp = Path(tempfile.mkdtemp(prefix="bench-web-"))
            drivers = chromium_pages(f"http://127.0.0.1:{http_port}/", a.clients, tmp)
            try:
                time.sleep(warmup)
                p0, c0[0] = page_counters(drivers), (cpu_s(web.pid), time.monotonic(), *raw_bytes)
                time.sleep(a.seconds)
                p1, c1 = page_counters(drivers), (cpu_s(web.pid), time.monotonic(), *raw_bytes)
                (ROOT / "out").mkdir(exist_ok=True)
                drivers[0].save_screenshot(str(ROOT / "out" / "web-station-bench.png"))
            finally:
                for d in drivers:
                    d.quit()
            counts = [b["bytes"] - q["bytes"] for q, b in zip(p0, p1)]
            span = c1[1] - c0[0][1]
            pages = {"page_frames_per_s": [round((b["frames"] - q["frames"]) / span, 2) for q, b in zip(p0, p1)],
                     "page_handle_ms_per_s": [round((b["handle_ms"] - q["handle_ms"]) / span, 1) for q, b in zip(p0, p1)],
                     "page_draw_ms_per_s": [round((b["draw_ms"] - q["draw_ms"]) / span, 1) for q, b in zip(p0, p1)]}
        else:
            counts, c1 = asyncio.run(run())
        stop = True
        th.join(2)
        wall = c1[1] - c0[0][1]
        raw_per_s = (c1[2] - c0[0][2]) / wall
        published_per_s = (c1[3] - c0[0][3]) / wall
        per_client = [c / wall for c in counts]
        print(json.dumps({"bench": "web_station", "source": "synthetic status + map publisher (this process)",
                          "rovers": a.rovers, "clients": a.clients, "status_hz": a.status_hz, "seconds": a.seconds,
                          "web_cpu_percent": round(100 * (c1[0] - c0[0][0]) / wall, 1),
                          "bytes_per_s_per_client": [round(b) for b in per_client],
                          "raw_status_bytes_per_s": round(raw_per_s),
                          "status_schema_published": "fleet-status/2" if COMPACT else "fleet-status/1",
                          "status_bytes_per_s_published": round(published_per_s),
                          "ratio_pushed_to_raw_status": round(float(np.mean(per_client)) / raw_per_s, 3),
                          "clients_are": "chromium pages" if a.browsers else "aiohttp websocket clients", **pages}))
        qbl.undeclare()
        session.close()
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


if __name__ == "__main__":
    main()
