"""The web station in a real browser: headless Chromium (Debian's chromium + chromium-driver, installed
with apt-get when missing; Selenium Manager never runs: the driver path is given) against one live
three-rover fleet for the module: a secure router, the sim rovers on the map_small world (a mine on
the leader's path), `gcs run` with [map] publish, and `gcs web` with the operator credential.

The page loads and shows the three rovers; their markers move between two reads of the page's state;
the mine the leader reports appears in the page's map; the Hold buttons put each rover in HOLD and
Release takes them back (checked from fleet status over Zenoh, not from the page); Pause puts every
rover in HOLD (checked the same way); after `gcs run` (then `gcs web`) is restarted the page says so and is live again; requests
from another site's page or for another host name are refused; a `gcs web --role watcher` page is
read-only. A screenshot goes to out/web-station.png.
Run alone: ``pytest -m integration tests/test_web_browser.py``.
"""

from __future__ import annotations

import http.client
import json
import queue
import shutil
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from gcs.commands.demo import GAINS, GCS, HOME, stop_process
from protocols import keys
from tests.helpers import SECURE_FLEET, Processes, secure_args, secure_toml, wait_for

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "deploy/scenarios/map_small.toml"
FACTOR = 2.0
FLEET = SECURE_FLEET
CHROMIUM, DRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
pytestmark = pytest.mark.integration


def ensure_chromium() -> None:
    """Debian's chromium and chromium-driver, installed with apt-get when missing (we run as root)."""
    if Path(CHROMIUM).exists() and Path(DRIVER).exists():
        return
    if shutil.which("apt-get") is None:
        pytest.skip("chromium / chromium-driver missing and no apt-get to install them")
    lock = ["-o", "DPkg::Lock::Timeout=300"]
    for cmd in (["apt-get", *lock, "update"], ["apt-get", *lock, "install", "-y", "chromium", "chromium-driver"]):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            pytest.skip(f"`{' '.join(cmd)}` failed ({r.returncode}): {r.stderr.strip()[-300:]}")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory, fleet_secrets):
    """Router, sim rovers, `gcs run` (restartable: fleet["restart"]()), `gcs web`; a watcher's status queue."""
    from fleetbase.zenoh_security import load_role
    from fleetbase.zenoh_session import open_zenoh

    tmp = tmp_path_factory.mktemp("web")
    ep, web_port = f"tls/127.0.0.1:{free_port()}", free_port()
    cfg = tmp / "fleet.toml"
    rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://{FLEET}/{i + 1}"\n'
                     for i, n in enumerate(("leader", "right", "left")))
    cfg.write_text(f'[fleet]\nname = "{FLEET}"\nscenario = "{SCEN}"\ngains = "{GAINS}"\ntime_factor = {FACTOR}\n'
                   f'duration_s = 400.0\nstatus_rate_hz = 5.0\naudit_log = "{tmp / "commands.jsonl"}"\n'
                   f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                   f'[zenoh]\nmode = "client"\nconnect = ["{ep}"]\n{secure_toml(fleet_secrets)}'
                   f'[map]\nstate = "{tmp / "map_state.npz"}"\npublish = true\n{rovers}')
    with ExitStack() as stack:
        procs = Processes(stack, tmp, ROOT)
        procs.router(ep, fleet_secrets)
        procs.start("sim", [sys.executable, "-m", "sim.rover", "--fleet", FLEET, "--sysid", "1", "--sysid", "2",
                            "--sysid", "3", "--start=8,30,0", "--start=3,24,0", "--start=3,36,0", "--world", str(SCEN),
                            "--time-factor", str(FACTOR), "--rate-hz", str(round(10 * FACTOR)),
                            "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level", "WARNING",
                            "--zenoh-mode", "client", "--zenoh-connect", ep, *secure_args(fleet_secrets, "sim")])
        gcs = {"p": procs.start("gcs", [*GCS, "run", "--config", str(cfg)]), "n": 0}

        def restart():
            stop_process(gcs["p"])
            gcs["n"] += 1
            gcs["p"] = procs.start(f"gcs{gcs['n']}", [*GCS, "run", "--config", str(cfg)])

        webs = {"n": 0}

        def start_web(name=None, port=web_port, role="operator"):
            name = name or f"web{webs['n'] or ''}"
            p = procs.start(name, [*GCS, "web", "--fleet", FLEET, "--connect", ep, "--listen", f"127.0.0.1:{port}",
                                   *secure_args(fleet_secrets, role)], stdout=subprocess.PIPE, text=True)
            line = p.stdout.readline()
            assert "ready" in line, f"gcs web: {line!r} {procs.log(name)}"
            webs["p" if role == "operator" else name] = p

        def restart_web():
            stop_process(webs["p"])
            webs["n"] += 1
            start_web()

        start_web()
        session = open_zenoh("client", [ep], (), 10.0, security=load_role(fleet_secrets, "watcher"))
        stack.callback(session.close)
        q: queue.SimpleQueue = queue.SimpleQueue()
        sub = session.declare_subscriber(keys.status(FLEET), lambda s: q.put(s.payload.to_bytes()))
        stack.callback(sub.undeclare)
        def watcher_station():
            port = free_port()
            start_web("web-watcher", port, "watcher")
            return f"http://127.0.0.1:{port}/"

        yield {"url": f"http://127.0.0.1:{web_port}/", "watcher_station": watcher_station, "port": web_port, "status": q, "restart": restart,
               "restart_web": restart_web, "gcs": gcs,
               "audit": tmp / "commands.jsonl", "logs": procs.log}


@pytest.fixture(scope="module")
def page(fleet, tmp_path_factory):
    ensure_chromium()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tmp_path_factory.mktemp("chromium-profile")  # a new, empty profile
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={profile}", "--window-size=1400,900"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(executable_path=DRIVER), options=opts)
    try:
        driver.get(fleet["url"])
        yield driver
    finally:
        driver.quit()


def js(driver, expr: str):
    return driver.execute_script(f"return {expr};")


def latest_status(q, want=None, timeout_s: float = 20.0):
    """The first status from the queue (drained in order) for which want(status) holds; on a timeout
    the error shows the last status's rovers (phase, mode, armed, link)."""
    last = {}

    def pred():
        while True:
            try:
                st = keys.check_status_schema(q.get_nowait())
            except queue.Empty:
                return None
            last["st"] = st
            if want is None or want(st):
                return st
    try:
        return wait_for(pred, timeout_s, "a fleet status " + (getattr(want, "__doc__", None) or ""))
    except AssertionError as exc:
        rovers = [{k: r.get(k) for k in ("name", "phase", "mode_name", "armed", "link", "reason")}
                  for r in last.get("st", {}).get("rovers", [])]
        raise AssertionError(f"{exc}; the last status's rovers: {rovers or 'no status at all'}") from None


def all_hold(st) -> bool:
    """with every rover in HOLD"""
    return all(r.get("mode_name") == "HOLD" for r in st["rovers"])


def all_active(st) -> bool:
    """with every rover ACTIVE in GUIDED"""
    return all(r.get("phase") == "ACTIVE" and r.get("mode_name") == "GUIDED" for r in st["rovers"])


def test_page_loads_and_the_rover_markers_move(page, fleet):
    wait_for(lambda: js(page, "window.station && window.station.names.length") == 3, 30, "three rovers on the page")
    wait_for(lambda: js(page, "document.getElementById('conn').className") == "conn live", 20, "the page live")
    latest_status(fleet["status"], all_active, 30)
    first = wait_for(lambda: (p := js(page, "window.station.poses()")) and all(r["x"] is not None for r in p) and p,
                     10, "poses on the page")

    def moved():
        now = js(page, "window.station.poses()")
        return max(abs(a["x"] - b["x"]) + abs(a["y"] - b["y"]) for a, b in zip(first, now)) > 0.5
    wait_for(moved, 20, "the rover markers to move between two reads")
    assert [r.text.split()[0] for r in page.find_elements("css selector", "#fleet tbody tr")] == ["leader", "right", "left"]


def test_a_reported_mine_appears_on_the_map(page, fleet):
    wait_for(lambda: js(page, "window.station.mineCells()") > 0, 30, "a mine cell in the page's map")
    # the mine is at (22, 30) (map_small): the page's cell holds it where the map says
    where = js(page, """(() => { const m = window.station.map, out = [];
        m.cells.forEach((v, i) => { if (v & 2) out.push([m.x0 + (i % m.cols + 0.5) * m.cell, m.y0 + (Math.floor(i / m.cols) + 0.5) * m.cell]); });
        return out; })()""")
    assert all(abs(x - 22.0) <= 2.0 and abs(y - 30.0) <= 2.0 for x, y in where), where
    assert js(page, "window.station.path") is not None and js(page, "window.station.ferrHist.length") > 0


def test_hold_and_release_buttons_reach_every_rover(page, fleet):
    from selenium.webdriver.common.by import By

    n = len(js(page, "window.station.replies"))
    buttons = page.find_elements(By.CSS_SELECTOR, "button.rover-hold")
    assert len(buttons) == 3
    for b in buttons:
        b.click()
    # the station's answers first (a refusal says why), then the rovers' own modes
    replies = wait_for(lambda: len(r := js(page, "window.station.replies")) >= n + 3 and r, 30, "three replies")
    assert all(r["ok"] for r in replies[n:]), replies[n:]
    latest_status(fleet["status"], all_hold, 30)
    audit = [json.loads(line) for line in fleet["audit"].read_text().splitlines()]
    held = [a for a in audit if a["request"].get("cmd") == "hold"]
    assert sorted(a["request"]["rover"] for a in held) == [1, 2, 3] and all(a["ok"] for a in held)
    assert all("role=operator" in a["credential"] and "via=gcs-web" in a["credential"] for a in held), held
    wait_for(lambda: all(r[0].startswith("HELD") and r[2] == "HOLD" for r in js(page, "window.station.rows")), 10, "HELD on the page")
    out = ROOT / "out"
    out.mkdir(exist_ok=True)
    page.save_screenshot(str(out / "web-station.png"))  # the map with the mine, three held rovers, the replies
    for b in page.find_elements(By.CSS_SELECTOR, "button.rover-release"):
        b.click()
    latest_status(fleet["status"], all_active, 30)


def test_pause_button_holds_every_rover(page, fleet):
    n = len(js(page, "window.station.replies"))
    page.find_element("id", "pause").click()
    reply = wait_for(lambda: len(r := js(page, "window.station.replies")) > n and r[-1], 10, "the reply to pause")
    assert reply["ok"], reply
    latest_status(fleet["status"], all_hold, 20)


def test_the_page_recovers_after_gcs_run_restarts(page, fleet):
    fleet["restart"]()
    wait_for(lambda: js(page, "window.station.restarts") >= 1, 40, "the page to see the restarted gcs run")
    wait_for(lambda: js(page, "document.getElementById('conn').className") == "conn live", 20, "the page live again")
    assert "restarted" in page.find_element("id", "conn").text
    assert fleet["gcs"]["p"].poll() is None, fleet["logs"](f"gcs{fleet['gcs']['n']}")
    t0 = js(page, "window.station.frames")
    wait_for(lambda: js(page, "window.station.frames") > t0 + 3, 10, "updates after the restart")


def test_the_page_reconnects_after_gcs_web_restarts(page, fleet):
    opens = js(page, "window.station.wsOpens")
    fleet["restart_web"]()
    wait_for(lambda: js(page, "window.station.wsOpens") > opens, 20, "the page to reconnect to the new gcs web")
    wait_for(lambda: js(page, "document.getElementById('conn').className") == "conn live", 20, "the page live again")


def test_another_site_or_host_name_is_refused(fleet):
    def get(path, headers):
        c = http.client.HTTPConnection("127.0.0.1", fleet["port"], timeout=5)
        try:
            c.request("GET", path, headers=headers)
            return c.getresponse().status
        finally:
            c.close()

    ws = {"Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
          "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="}
    host = f"127.0.0.1:{fleet['port']}"
    assert get("/", {"Host": host}) == 200
    assert get("/ws", {**ws, "Host": host, "Origin": f"http://{host}"}) == 101  # the page's own origin
    assert get("/ws", {**ws, "Host": host, "Origin": "http://evil.example"}) == 403
    assert get("/", {"Host": "evil.example:80"}) == 421


def test_a_watcher_station_is_read_only(page, fleet):
    """The same page from `gcs web --role watcher`: the fleet is there, every button is off, and a
    command sent anyway is refused by the station itself (the router would not forward it either)."""
    page.get(fleet["watcher_station"]())
    wait_for(lambda: js(page, "window.station.names.length") == 3, 20, "three rovers on the watcher's page")
    assert js(page, "window.station.readOnly") is True
    assert page.find_element("id", "readonly").is_displayed()
    buttons = page.find_elements("css selector", "#controls button, button.rover-hold, button.rover-release")
    assert len(buttons) == 9 and not any(b.is_enabled() for b in buttons)
    page.execute_script("send({cmd: 'pause'});")
    reply = wait_for(lambda: (r := js(page, "window.station.replies")) and r[-1], 10, "the refusal")
    assert not reply["ok"] and "read-only" in reply["reason"], reply
