"""Connection URLs, parsed once into typed endpoints (no transport sniffing later).

The one URL parser of the project: the ground station's rover URLs (``[[rovers]]
url``), ``gcs bridge --mavlink`` and the simulated rover's ``--mavlink`` all go
through :func:`parse_url`; each caller then checks which endpoint kinds it can use.

    zenoh://<fleet>/<sysid>          the rover's MAVLink keys on the Zenoh key space
    zenoh://<fleet>/<sysid>?host=H   the rover is one of rover host H's: its frames travel in H's one
                                     sample per tick and direction (fleet/F/host/H/mavlink/up|down)
    udp://HOST:PORT[?bind=ADDR]      we send to HOST:PORT (the vehicle listens there), from ADDR
                                     (default 127.0.0.1 for a loopback HOST); only its replies count
    udpin://HOST:PORT                we listen on HOST:PORT (the vehicle sends to us; the link locks
                                     to the first peer whose HEARTBEAT has the rover's sysid)
    tcp://HOST:PORT                  we connect to a TCP server (ArduPilot SITL, a telemetry radio bridge)
    serial:///dev/ttyUSB0?baud=57600 a serial port (telemetry radio, USB)

The MAVProxy spelling without ``//`` (``udpin:0.0.0.0:14550``, ``udp:h:p``,
``tcp:h:p``) is accepted too. ``udpout`` is a synonym of ``udp``. Anything
else raises :class:`UrlError` naming the URL and what is wrong with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import parse_qs

from fleetbase.errors import UserError
from protocols import keys


class UrlError(UserError, ValueError):
    """A connection URL that cannot be used (a user's mistake, exit code 2);
    the message names the URL and what is wrong with it."""


@dataclass(frozen=True)
class ZenohUrl:
    fleet: str
    sysid: int
    #: the rover host whose samples carry this rover (protocols.hostwire); None: the rover's own keys
    host: str | None = None
    datagrams = True

    def __str__(self) -> str:
        return f"zenoh://{self.fleet}/{self.sysid}" + ("" if self.host is None else f"?host={self.host}")


@dataclass(frozen=True)
class UdpOutUrl:
    host: str
    port: int
    #: local address to send from (``?bind=ADDR``); None: 127.0.0.1 for a loopback host, else any
    bind: str | None = None
    datagrams = True

    def __str__(self) -> str:
        return f"udp://{self.host}:{self.port}" + ("" if self.bind is None else f"?bind={self.bind}")


@dataclass(frozen=True)
class UdpInUrl:
    host: str
    port: int
    datagrams = True

    def __str__(self) -> str:
        return f"udpin://{self.host}:{self.port}"


@dataclass(frozen=True)
class TcpUrl:
    host: str
    port: int
    datagrams = False

    def __str__(self) -> str:
        return f"tcp://{self.host}:{self.port}"


@dataclass(frozen=True)
class SerialUrl:
    device: str
    baud: int
    datagrams = False

    def __str__(self) -> str:
        return f"serial://{self.device}?baud={self.baud}"


Endpoint = ZenohUrl | UdpOutUrl | UdpInUrl | TcpUrl | SerialUrl

_SCHEMES = ("zenoh", "udp", "udpout", "udpin", "tcp", "serial")
DEFAULT_BAUD = 57600


def _host_port(url: str, rest: str, *, allow_port0: bool = False) -> tuple[str, int]:
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise UrlError(f"connection URL {url!r}: expected HOST:PORT after the scheme")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if "/" in host or "?" in port_s or "/" in port_s:
        raise UrlError(f"connection URL {url!r}: unexpected path or query after HOST:PORT")
    try:
        port = int(port_s)
    except ValueError:
        raise UrlError(f"connection URL {url!r}: port {port_s!r} is not a number") from None
    if not (0 < port < 65536 or (allow_port0 and port == 0)):
        raise UrlError(f"connection URL {url!r}: port {port} out of range 1..65535")
    return host, port


def parse_url(url: str) -> Endpoint:
    """Parse a connection URL into a typed endpoint, or raise UrlError."""
    if not isinstance(url, str) or not url.strip():
        raise UrlError(f"connection URL {url!r}: empty")
    scheme, sep, rest = url.partition(":")
    if not sep or scheme.lower() not in _SCHEMES:
        raise UrlError(f"connection URL {url!r}: unknown scheme {scheme!r} "
                       "(use zenoh://FLEET/SYSID, udp://, udpin://, tcp://HOST:PORT or serial:///dev/...)")
    scheme = scheme.lower()
    slashed = rest.startswith("//")
    if slashed:
        rest = rest[2:]
    if scheme == "zenoh":
        if not slashed:
            raise UrlError(f"connection URL {url!r}: expected zenoh://FLEET/SYSID")
        rest, _, query = rest.partition("?")
        fleet, sep, sysid_s = rest.partition("/")
        if not sep:
            raise UrlError(f"connection URL {url!r}: expected zenoh://FLEET/SYSID")
        host = None
        if query:
            q = parse_qs(query, keep_blank_values=True)
            if set(q) != {"host"} or len(q["host"]) != 1:
                raise UrlError(f"connection URL {url!r}: unexpected query (only ?host=NAME)")
            host = q["host"][0]
        try:
            return ZenohUrl(keys.validate_fleet(fleet), keys.parse_sysid(sysid_s),
                            None if host is None else keys.validate_host(host))
        except ValueError as exc:
            raise UrlError(f"connection URL {url!r}: {exc}") from None
    if scheme == "serial":
        device, _, query = rest.partition("?")
        if not device.startswith("/") and not device.upper().startswith("COM"):
            raise UrlError(f"connection URL {url!r}: expected serial:///dev/DEVICE?baud=N")
        baud = DEFAULT_BAUD
        if query:
            q = parse_qs(query, strict_parsing=False, keep_blank_values=True)
            unknown = set(q) - {"baud"}
            if unknown:
                raise UrlError(f"connection URL {url!r}: unknown option(s) {sorted(unknown)} (only baud=N)")
            try:
                baud = int(q["baud"][-1])
            except (ValueError, KeyError):
                raise UrlError(f"connection URL {url!r}: baud must be a positive integer") from None
            if baud <= 0:
                raise UrlError(f"connection URL {url!r}: baud must be a positive integer")
        return SerialUrl(device, baud)
    if scheme in ("udp", "udpout"):
        rest, _, query = rest.partition("?")
        bind = None
        if query:
            q = parse_qs(query, keep_blank_values=True)
            if set(q) != {"bind"} or not q["bind"][-1]:
                raise UrlError(f"connection URL {url!r}: unexpected path or query after HOST:PORT (only ?bind=ADDR)")
            bind = q["bind"][-1]
        return UdpOutUrl(*_host_port(url, rest), bind)
    if scheme == "udpin":
        return UdpInUrl(*_host_port(url, rest, allow_port0=True))
    return TcpUrl(*_host_port(url, rest))
