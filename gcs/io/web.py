"""The web station's shell: a Zenoh client of one fleet plus an HTTP + WebSocket server (aiohttp)
serving one page (gcs/web/static). The state and the frames are gcs.web.view.StationView's.

* Zenoh: a subscriber to ``fleet/<F>/status`` and one to ``fleet/<F>/map`` (MAPWIRE deltas); the
  map snapshot is asked of the map queryable at start, on a gap and after a restarted `gcs run`.
  Zenoh calls back on its own threads: the callbacks only hand the bytes to the asyncio loop
  (``loop.call_soon_threadsafe``); peer junk is counted by reason and logged once.
* Every ``1 / rate_hz`` s one frame (what changed) is encoded once and queued to every browser;
  a browser whose queue is full (it does not keep up) is disconnected: it reconnects and gets the
  whole state again.
* A browser's command ``{"t": "cmd", "id": N, "req": {"cmd": "pause"}}`` goes, as the request
  ``{"v": 1, "cmd": "pause"}`` (protocols.command), to the ``fleet/<F>/cmd`` queryable of
  `gcs run` as a Zenoh query with the attachment ``role=<role> user=<login> via=gcs-web
  page=<browser address>`` (the audit log's credential: what this client says; the router's
  ACL enforces the role); the reply comes back as
  ``{"t": "reply", "id": N, "ok": ..., "reason": ...}``. A read-only station (not the operator
  role) refuses commands itself.
* Browsers: only requests whose Host is one this server listens as (DNS rebinding), and WebSocket
  upgrades whose Origin, when a browser sends one, is this server (another site's page in the same
  browser cannot drive the fleet: WebSockets are not covered by the same-origin policy).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from importlib import resources

from protocols import keys
from protocols import mapwire as mw
from protocols.command import VERSION, command_key

log = logging.getLogger("gcs.web")

#: the commands the page may send (gcs run decides whether it takes them)
PAGE_COMMANDS = ("pause", "resume", "abort", "start", "hold", "release", "readmit", "slots", "speed")
MAX_COMMAND_BYTES = 4096
QUEUE_FRAMES = 16          # frames waiting for one browser before it is dropped
COMMAND_TIMEOUT_S = 5.0
CONTENT_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".png": "image/png"}


def static_files() -> dict[str, tuple[bytes, str]]:
    """name -> (bytes, content type) of every file of the page (package data, read once)."""
    out = {}
    for f in resources.files("gcs.web").joinpath("static").iterdir():
        suffix = "." + f.name.rsplit(".", 1)[-1]
        if f.is_file() and suffix in CONTENT_TYPES:
            out[f.name] = (f.read_bytes(), CONTENT_TYPES[suffix])
    return out


def allowed_hosts(host: str, port: int) -> set[str]:
    hosts = {f"{host}:{port}", f"[{host}]:{port}"}
    if host in ("127.0.0.1", "::1", "localhost"):
        hosts |= {f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"}
    return hosts


def command_payload(req) -> bytes:
    """The protocols.command request for a page's ``req``; ValueError (the refusal) if the page may not send it."""
    if not isinstance(req, dict) or not isinstance(req.get("cmd"), str):
        raise ValueError("a command is a JSON object with a string 'cmd'")
    if req["cmd"] not in PAGE_COMMANDS:
        raise ValueError(f"the web station does not send {req['cmd']!r} (commands: {', '.join(PAGE_COMMANDS)})")
    payload = json.dumps({"v": VERSION, **{k: v for k, v in req.items() if k != "v"}}).encode()
    if len(payload) > MAX_COMMAND_BYTES:
        raise ValueError(f"command of {len(payload)} bytes (limit {MAX_COMMAND_BYTES})")
    return payload


def _user() -> str:
    import getpass

    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "unknown"


class Junk:
    """Peer junk by reason, each reason logged once."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def __call__(self, reason: str, detail) -> None:
        n = self.counts.get(reason, 0)
        self.counts[reason] = n + 1
        if n == 0:
            log.warning("dropping %s: %s (counted, logged once)", reason, detail)


class Client:
    """One connected browser: its WebSocket and the frames waiting for it."""

    def __init__(self, ws, peer: str) -> None:
        self.ws, self.peer = ws, peer
        self.queue: asyncio.Queue = asyncio.Queue(maxsize=QUEUE_FRAMES)


class WebStation:
    """One fleet's Zenoh side and the browsers' side, on one asyncio loop."""

    def __init__(self, session, view, *, host: str, port: int, rate_hz: float = 5.0, role: str = "") -> None:
        self.session, self.view, self.host, self.port = session, view, host, port
        self.period_s, self.role = 1.0 / rate_hz, role
        self.clients: set[Client] = set()
        self.hosts = allowed_hosts(host, port)
        self.files = static_files()
        self.junk = Junk()
        self.bytes_sent = 0
        self.frames_sent = 0
        self._snapshot_task: asyncio.Task | None = None
        self._subs: list = []
        self._tasks: set[asyncio.Task] = set()
        self.credential = f"role={role or 'insecure'} user={_user()}"  # what the audit log records (as gcs ctl)

    # ------------------------------------------------------------------ Zenoh side

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        """Declare the subscribers; their callbacks hand bytes to ``loop``."""
        fleet = self.view.fleet

        def handler(fn):
            return lambda s: loop.call_soon_threadsafe(fn, s.payload.to_bytes())

        self._subs = [self.session.declare_subscriber(keys.status(fleet), handler(self.on_status_bytes)),
                      self.session.declare_subscriber(keys.map_key(fleet), handler(self.on_map_bytes))]

    def on_status_bytes(self, raw: bytes) -> None:
        try:
            st = keys.check_status_schema(raw)
        except ValueError as exc:
            return self.junk("bad status", exc)
        self.view.on_status(st, time.monotonic())

    def on_map_bytes(self, raw: bytes) -> None:
        try:
            msg = mw.decode(raw)
        except mw.MapWireError as exc:
            return self.junk(f"bad map message ({type(exc).__name__})", exc)
        if self.view.on_map(msg) == "gap":
            self.view.want_snapshot = True

    def _query_snapshot(self) -> bytes | None:  # a worker thread: Session.get blocks while replies come
        for reply in self.session.get(keys.map_key(self.view.fleet), timeout=2.0):
            ok = getattr(reply, "ok", None)
            if ok is not None:
                return ok.payload.to_bytes()
        return None

    async def _snapshot(self) -> None:
        self.view.want_snapshot = False
        raw = await asyncio.to_thread(self._query_snapshot)
        if raw is None:
            self.view.want_snapshot = True  # no map (yet): ask again later
            await asyncio.sleep(2.0)
            return
        try:
            msg = mw.decode_snapshot(raw)
        except mw.MapWireError as exc:
            return self.junk("bad map snapshot", exc)
        self.view.on_map(msg)

    def _query_command(self, payload: bytes, attachment: str) -> dict:  # a worker thread
        from protocols.command import CommandError, decode_reply

        for reply in self.session.get(command_key(self.view.fleet), payload=payload, attachment=attachment,
                                      timeout=COMMAND_TIMEOUT_S):
            ok = getattr(reply, "ok", None)
            if ok is None:
                continue
            try:
                r = decode_reply(ok.payload.to_bytes())
            except CommandError as exc:
                self.junk("bad command reply", exc)
                continue
            return {"ok": r.ok, "reason": r.reason, "cmd": r.cmd}
        return {"ok": False, "reason": f"no reply from `gcs run` within {COMMAND_TIMEOUT_S:g} s (is it running for "
                                      f"fleet {self.view.fleet!r}?)"}

    async def command(self, req, peer: str = "?") -> dict:
        if self.view.read_only:
            return {"ok": False, "reason": f"this web station is read-only (role {self.role!r}): only the operator "
                                           f"role sends commands"}
        try:
            payload = command_payload(req)
        except ValueError as exc:
            return {"ok": False, "reason": str(exc)}
        log.info("command from the page at %s: %s", peer, payload.decode())
        return await asyncio.to_thread(self._query_command, payload, f"{self.credential} via=gcs-web page={peer}")

    # ------------------------------------------------------------------ browsers' side

    def broadcast(self, frame: dict) -> None:
        data = json.dumps(frame, separators=(",", ":"), allow_nan=False)
        self.frames_sent += 1
        for c in list(self.clients):
            try:
                c.queue.put_nowait(data)
                self.bytes_sent += len(data)
            except asyncio.QueueFull:  # it does not keep up: drop it; it reconnects with the whole state
                self.clients.discard(c)
                self.junk("a browser that does not keep up", c.peer)
                asyncio.ensure_future(c.ws.close())

    async def pump(self) -> None:
        """Every period: a snapshot when one is wanted, then one frame for every browser."""
        while True:
            if self.view.want_snapshot and (self._snapshot_task is None or self._snapshot_task.done()):
                self._snapshot_task = asyncio.create_task(self._snapshot())
            frame = self.view.frame(time.monotonic())
            if frame is not None:
                self.broadcast(frame)
            await asyncio.sleep(self.period_s)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass

    # ------------------------------------------------------------------ HTTP

    def app(self):
        from aiohttp import web

        @web.middleware
        async def only_our_host(request, handler):
            if request.host not in self.hosts:
                self.junk("a request for another host name (DNS rebinding?)", request.host)
                return web.Response(status=421, text=f"this server answers as {sorted(self.hosts)[0]} only\n")
            return await handler(request)

        app = web.Application(middlewares=[only_our_host])
        app.router.add_get("/", self.index)
        app.router.add_get("/static/{name}", self.static)
        app.router.add_get("/ws", self.websocket)
        return app

    async def index(self, request):
        return self._file("index.html")

    async def static(self, request):
        return self._file(request.match_info["name"])

    def _file(self, name: str):
        from aiohttp import web

        if name not in self.files:
            raise web.HTTPNotFound()
        body, ctype = self.files[name]
        return web.Response(body=body, content_type=ctype, headers={
            "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff",
            "Content-Security-Policy": "default-src 'self'; connect-src 'self'; img-src 'self' data:"})

    async def websocket(self, request):
        from aiohttp import WSMsgType, web

        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] not in self.hosts:
            self.junk("a WebSocket from another site's page", origin)
            return web.Response(status=403, text="WebSocket from another origin refused\n")
        # timeout: how long a close waits for the peer's close frame (a dead peer must not hold up a shutdown)
        ws = web.WebSocketResponse(heartbeat=10.0, timeout=2.0, max_msg_size=MAX_COMMAND_BYTES * 2)
        await ws.prepare(request)
        client = Client(ws, request.remote or "?")
        await ws.send_str(json.dumps(self.view.full(time.monotonic()), separators=(",", ":"), allow_nan=False))
        self.clients.add(client)
        sender = asyncio.create_task(self._send_loop(client))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:  # commands run concurrently; kept until done
                    task = asyncio.create_task(self._on_page_message(client, msg.data))
                    self._tasks.add(task)
                    task.add_done_callback(self._tasks.discard)
        finally:
            self.clients.discard(client)
            sender.cancel()
        return ws

    async def _send_loop(self, client: Client) -> None:
        while True:
            data = await client.queue.get()
            await client.ws.send_str(data)

    async def _on_page_message(self, client: Client, text: str) -> None:
        try:
            m = json.loads(text)
            if not isinstance(m, dict) or m.get("t") != "cmd":
                raise ValueError("not a command message")
        except ValueError as exc:
            return self.junk("a bad message from a page", exc)
        reply = await self.command(m.get("req"), client.peer)
        if not client.ws.closed:
            await client.ws.send_str(json.dumps({"t": "reply", "id": m.get("id"), "req": m.get("req"), **reply}))


async def serve(station: WebStation, stop: asyncio.Event) -> None:
    """Run the station until ``stop`` is set: Zenoh subscribers, the frame pump, the HTTP server."""
    from aiohttp import web

    station.attach(asyncio.get_running_loop())
    runner = web.AppRunner(station.app(), access_log=None)
    await runner.setup()
    try:
        await web.TCPSite(runner, station.host, station.port).start()
        log.warning("gcs web: serving fleet %r on http://%s/ (%s)", station.view.fleet,
                    f"[{station.host}]:{station.port}" if ":" in station.host else f"{station.host}:{station.port}",
                    "read-only" if station.view.read_only else "commands enabled")
        print(f"gcs web: ready on http://{station.host}:{station.port}/", flush=True)
        pump = asyncio.create_task(station.pump())
        try:
            await stop.wait()
        finally:
            pump.cancel()
            # else the server waits for every open page at shutdown
            await asyncio.gather(*(c.ws.close(code=1001, message=b"gcs web is shutting down")
                                   for c in list(station.clients)), return_exceptions=True)
    finally:
        await runner.cleanup()
        station.close()
