"""Transports shared by gcs and sim: one Link per connection URL (the only code
here that touches sockets), and the one ``LinkError``.

Every link delivers received bytes through ``deliver(data, rx_monotonic_s)``,
called on the link's own thread (a reader thread, or a Zenoh callback thread):
the consumer hands them to its loop through a queue and keeps one parser per
link on that loop (pymavlink parsers are not thread-safe). ``send(data)`` may be
called from the loop thread. ``close()`` is idempotent and joins the threads.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable

from fleetbase.urls import Endpoint, SerialUrl, TcpUrl, UdpInUrl, UdpOutUrl, ZenohUrl
from protocols import keys

log = logging.getLogger("fleetbase.links")

Deliver = Callable[[bytes, float], None]


class LinkError(Exception):
    """A transport could not be set up at run time: a port in use, a device that
    is not there, no Zenoh router answering (exit code 1). Not a UserError: a
    URL that cannot be parsed is a ``fleetbase.urls.UrlError`` (exit code 2)."""


# ------------------------------------------------------------------ Zenoh


class ZenohRoverLink:
    """``zenoh://F/N``: subscribe to the rover's up key, publish (BLOCK) on its down key.
    ``zenoh://F/N?host=H``: what is sent goes into rover host H's next sample (``host_out``, a
    ``fleetbase.zenoh_fleet.ZenohHostSender`` set before ``start``; its owner flushes it), what
    the rover sends comes in H's samples (``ZenohHostReceiver``); the liveliness token is the rover's own."""

    datagrams = True

    def __init__(self, url: ZenohUrl, session) -> None:
        self.url = url
        self._session = session
        self._sub = self._pub = self._live = None
        self.present: bool | None = None  # from the rover's liveliness token
        #: called (on a Zenoh thread) with False when the rover's token disappears
        self.on_presence: Callable[[bool, float], None] | None = None
        #: attached to every sample sent (a hot-standby GCS's fencing token, fleetbase.fence); None: none
        self.attachment: bytes | None = None
        #: the rover host's sender (``?host=H``), set by the owner before ``start``
        self.host_out = None
        #: the fleet's one liveliness subscriber (``fleetbase.presence.FleetPresence``), set by the owner
        #: before ``start``; None: this link declares its own (a thread of its own in zenoh-python)
        self.presence = None

    def start(self, deliver: Deliver | None) -> None:
        """Publish on the down key; with ``deliver``, subscribe to the up key with a
        callback (on Zenoh's threads). ``None``: the rover's up key is received by a
        ``ZenohFleetReceiver`` of its fleet instead."""
        import zenoh

        up, down = keys.mavlink_up(self.url.fleet, self.url.sysid), keys.mavlink_down(self.url.fleet, self.url.sysid)
        if self.url.host is not None:
            if self.host_out is None or deliver is not None:
                raise LinkError(f"{self.url}: a rover-host link is sent through its host's sender and received "
                                "by its fleet's host receiver")
        else:
            self._pub = self._session.declare_publisher(down, congestion_control=zenoh.CongestionControl.BLOCK)

        if deliver is not None:
            def on_sample(sample):
                deliver(sample.payload.to_bytes(), time.monotonic())

            self._sub = self._session.declare_subscriber(up, on_sample)

        if self.presence is not None:
            self.presence.add(self)
            return

        def on_token(sample):
            self.presence_changed(sample.kind == zenoh.SampleKind.PUT, time.monotonic())

        self._live = self._session.liveliness().declare_subscriber(keys.alive(self.url.fleet, self.url.sysid),
                                                                   on_token, history=True)

    def presence_changed(self, present: bool, rx_monotonic_s: float) -> None:
        """The rover's liveliness token appeared (True) or vanished (False); on a Zenoh thread."""
        self.present = present
        if self.on_presence is not None:
            self.on_presence(present, rx_monotonic_s)

    def send(self, data: bytes) -> None:
        h = self.host_out
        if h is not None:
            h.attachment = self.attachment
            h.add(self.url.sysid, data)
            return
        if self._pub is not None:
            if self.attachment is None:
                self._pub.put(data)
            else:
                self._pub.put(data, attachment=self.attachment)

    @property
    def state(self) -> str:
        return {None: "unknown", True: "present", False: "absent"}[self.present]

    def close(self) -> None:
        for d in (self._sub, self._live, self._pub):
            if d is not None:
                try:
                    d.undeclare()
                except Exception:  # the session may already be closed; nothing left to free
                    pass
        self._sub = self._live = self._pub = None


# -------------------------------------------------------------- sockets


class _ThreadLink:
    """A link with one reader thread."""

    def __init__(self, url: Endpoint) -> None:
        self.url = url
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.state = "starting"

    def start(self, deliver: Deliver) -> None:
        self._thread = threading.Thread(target=self._run, args=(deliver,), name=f"link {self.url}", daemon=True)
        self._thread.start()

    def _run(self, deliver: Deliver) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:
        self._stop.set()
        self._close_io()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _close_io(self) -> None:
        pass


class UdpLink(_ThreadLink):
    """``udp://HOST:PORT`` (we send there from a local address, 127.0.0.1 for a
    loopback HOST unless ``?bind=`` says otherwise; only datagrams from HOST:PORT
    are taken) or ``udpin://HOST:PORT`` (we bind there and answer our peer).

    ``udpin`` with ``expect_sysid``: the link locks to the first address whose
    datagram carries a HEARTBEAT of that sysid (signed with ``signing_key`` when
    given); datagrams from any other address are dropped and counted and never
    move our sends. A locked peer silent for ``relock_after_s`` (wall) may be
    replaced by a new one that passes the same test (a rover that restarted on a
    new port). Without ``expect_sysid`` it answers whoever sent last (a vehicle's
    behaviour, as the simulated rover's udpin)."""

    datagrams = True

    def __init__(self, url: UdpOutUrl | UdpInUrl, *, expect_sysid: int | None = None,
                 signing_key: bytes | None = None, relock_after_s: float = 3.0) -> None:
        super().__init__(url)
        self.expect_sysid, self.signing_key, self.relock_after_s = expect_sysid, signing_key, relock_after_s
        #: datagrams dropped, by reason: from another address than the peer's; before any peer qualified
        self.counts = {"other_peer": 0, "no_peer_yet": 0, "relocked": 0}
        self._last_peer_rx = 0.0
        self._logged: set = set()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.2)
        try:
            if isinstance(url, UdpInUrl):
                self.sock.bind((url.host, url.port))
                self.peer = None
            else:
                self.peer = (socket.gethostbyname(url.host), url.port)
                self.sock.bind((_bind_host(url, self.peer[0]), 0))
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"{url}: {exc}") from None
        self.state = "listening" if self.peer is None else "sending"

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def _accept(self, data: bytes, addr, now: float) -> bool:
        """Is this datagram from our peer (locking to it if it qualifies)? Counts the rest."""
        if addr == self.peer:
            self._last_peer_rx = now
            return True
        if isinstance(self.url, UdpOutUrl):
            return self._drop("other_peer", addr)
        if self.expect_sysid is None:  # unlocked udpin: answer whoever sent last
            self.peer = addr
            return True
        from protocols.codec.peer import has_heartbeat_of

        vacant = self.peer is None or now - self._last_peer_rx > self.relock_after_s
        if vacant and has_heartbeat_of(data, self.expect_sysid, self.signing_key):
            if self.peer is not None:
                self.counts["relocked"] += 1
                log.warning("%s: peer %s silent for %.1f s; now locked to %s:%d", self.url, self.peer,
                            now - self._last_peer_rx, *addr)
            else:
                log.info("%s: locked to %s:%d (HEARTBEAT of sysid %d)", self.url, *addr, self.expect_sysid)
            self.peer, self._last_peer_rx = addr, now
            return True
        return self._drop("no_peer_yet" if self.peer is None else "other_peer", addr)

    def _drop(self, reason: str, addr) -> bool:
        self.counts[reason] += 1
        if self.peer is None:
            self.state = f"listening (dropped {self.counts['no_peer_yet']}: no HEARTBEAT of sysid {self.expect_sysid}" \
                         f"{' signed with our key' if self.signing_key else ''} yet)"
        if addr not in self._logged and len(self._logged) < 64:
            self._logged.add(addr)
            log.warning("%s: datagrams from %s:%d dropped (%s)", self.url, addr[0], addr[1], reason)
        return False

    def _run(self, deliver: Deliver) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                return
            now = time.monotonic()
            if not self._accept(data, addr, now):
                continue
            dropped = self.counts["other_peer"] + self.counts["no_peer_yet"]
            self.state = f"peer {addr[0]}:{addr[1]}" + (f" (dropped {dropped} from others)" if dropped else "")
            deliver(data, now)

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(data, self.peer)
        except OSError as exc:  # ECONNREFUSED after an earlier datagram: nobody there yet
            log.debug("%s: send failed: %s", self.url, exc)

    def _close_io(self) -> None:
        self.sock.close()


def _bind_host(url: UdpOutUrl, dest_ip: str) -> str:
    if url.bind is not None:
        return url.bind
    if dest_ip.startswith("127."):
        return "127.0.0.1"
    log.warning("%s: sending from all local addresses (add ?bind=ADDR to choose one); only replies from %s:%d "
                "are taken", url, dest_ip, url.port)
    return "0.0.0.0"


class TcpLink(_ThreadLink):
    """``tcp://HOST:PORT``: connect (and reconnect) to a TCP server."""

    datagrams = False

    def __init__(self, url: TcpUrl) -> None:
        super().__init__(url)
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()

    def _run(self, deliver: Deliver) -> None:
        while not self._stop.is_set():
            try:
                s = socket.create_connection((self.url.host, self.url.port), timeout=1.0)
            except OSError as exc:
                self.state = f"connecting ({exc})"
                self._stop.wait(0.5)
                continue
            s.settimeout(0.2)
            # small frames go out at once (Nagle would hold a setpoint behind an
            # unacknowledged heartbeat); pymavlink's tcp link does the same
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._sock = s
            self.state = "connected"
            log.info("%s: connected", self.url)
            while not self._stop.is_set():
                try:
                    data = s.recv(65536)
                except socket.timeout:
                    continue
                except OSError:
                    break
                if not data:
                    break
                deliver(data, time.monotonic())
            with self._lock:
                self._sock = None
            s.close()
            self.state = "disconnected"

    def send(self, data: bytes) -> None:
        with self._lock:
            s = self._sock
            if s is None:
                return
            try:
                s.sendall(data)
            except OSError as exc:
                log.debug("%s: send failed: %s", self.url, exc)

    def _close_io(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()


class SerialLink(_ThreadLink):
    """``serial:///dev/ttyUSB0?baud=57600`` (pyserial)."""

    datagrams = False

    def __init__(self, url: SerialUrl) -> None:
        super().__init__(url)
        try:
            import serial
        except ImportError:
            raise LinkError(f"{url}: pyserial is not installed (pip install pyserial)") from None
        try:
            self._port = serial.Serial(url.device, url.baud, timeout=0.2)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"{url}: {exc}") from None
        self.state = "open"

    def _run(self, deliver: Deliver) -> None:
        port = self._port
        while not self._stop.is_set():
            try:
                # read(n) with a timeout returns only after n bytes or the timeout: asking
                # for 4096 held every frame back ~0.2 s (a 57600-baud radio never fills
                # 4096 bytes in 0.2 s). Wait for one byte, then take what is buffered.
                data = port.read(1)
                if data and port.in_waiting:
                    data += port.read(port.in_waiting)
            except Exception as exc:  # pyserial raises SerialException or OSError when the device goes away
                self.state = f"error ({exc})"
                return
            if data:
                deliver(bytes(data), time.monotonic())

    def send(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except Exception as exc:  # device gone: reported by state, the loop keeps going
            self.state = f"error ({exc})"

    def _close_io(self) -> None:
        self._port.close()


def open_link(url: Endpoint, zenoh_session=None, *, expect_sysid: int | None = None,
              signing_key: bytes | None = None):
    """The link for a parsed URL (not started yet). ``expect_sysid`` (and
    ``signing_key``): what a ``udpin://`` link's peer must show to be locked to."""
    if isinstance(url, ZenohUrl):
        if zenoh_session is None:
            raise LinkError(f"{url}: no Zenoh session (configure [zenoh])")
        return ZenohRoverLink(url, zenoh_session)
    if isinstance(url, (UdpOutUrl, UdpInUrl)):
        return UdpLink(url, expect_sysid=expect_sysid, signing_key=signing_key)
    if isinstance(url, TcpUrl):
        return TcpLink(url)
    if isinstance(url, SerialUrl):
        return SerialLink(url)
    raise TypeError(f"not an endpoint: {url!r}")  # a bug: urls.parse_url returns only these
