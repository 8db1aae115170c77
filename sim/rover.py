"""The simulated rover process: ``python -m sim.rover``.

Runs N rovers (one ``RoverFleet``) at a fixed real-time rate and connects them
to the outside world:

- over Zenoh (default): per rover a publisher (congestion control BLOCK) on
  ``fleet/<F>/rover/<sysid>/mavlink/up`` and a liveliness token ``.../alive``;
  one wildcard subscriber on ``fleet/<F>/rover/*/mavlink/down`` whose samples
  wait in a Zenoh FIFO that the main loop drains (every POLL_S while idle). Multicast
  scouting is off; endpoints are explicit (``--zenoh-connect`` /
  ``--zenoh-listen``); a client of the router by default, secure by default
  (``--secrets DIR --role HOST``: TLS, mTLS, user/password; the router's ACL
  lets HOST speak only for its sysids), ``--insecure`` for plain tcp;
- optionally over plain UDP (``--mavlink udpout:HOST:PORT`` or
  ``udpin:HOST:PORT``), one socket for all rovers, so any MAVLink ground station
  (MAVProxy, QGroundControl, MAVSDK) can talk to them.

The URL parser, the links and the Zenoh session policy are the project's one
transport layer (``fleetbase.urls``, ``fleetbase.links``,
``fleetbase.zenoh_session``, ``fleetbase.zenoh_fleet``), shared with gcs.
This is the only sim module that uses sockets, sessions, signals and the
clock. The UDP reader runs on its own thread and only puts ``(via, bytes)``
into a queue; the main thread drains that queue and the Zenoh FIFO and owns
the endpoint and its parsers. The loop is deadline-based (tick k is due at t0 + k / rate; a late
tick never shifts the later ones) and waits on the queue, so commands are
handled as they arrive, not at the next tick. SIGINT/SIGTERM end it cleanly.

With ``--world FILE.toml`` (the ``[world]`` section of a scenario, format in
``sim/world.py``) every rover also carries a distance fan, reported as
OBSTACLE_DISTANCE, and the rovers in ``--detector-sysid`` (default: all) a mine
detector, reported as MINE_DETECTOR_SCAN (``sim/rover_sensors.py``). Without
``--world`` nothing changes.

Sim time is ``now_s = t0 + time_factor * (time.monotonic() - t0)``; with
``--time-factor 1`` it *is* ``time.monotonic()``, which the latency receipts
(``--receipts FILE``) rely on.
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import signal
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fleetbase.errors import UserError
from fleetbase.links import LinkError, UdpLink
from fleetbase.signing_key import load_key_file
from fleetbase.queues import BoundedQueue
from fleetbase.urls import UdpInUrl, UdpOutUrl, UrlError, parse_url
from fleetbase.zenoh_fleet import HostVehicles, ZenohVehicles
from fleetbase import zenoh_security
from fleetbase.zenoh_session import open_zenoh
from protocols import keys
from protocols.frames import WorldFrame
from sim.kinematics import VehicleLimits
from sim.plant import PLANTS
from sim.rover_endpoint import Faults, RoverFleet, parse_starts
from sim.rover_batch import receive_many
from sim.rover_sensors import DEFAULT_SENSOR_INTERVAL_S, SensorRovers
from sim.sensors import DistanceFan, MineDetector
from sim.world import World, world_from_toml

log = logging.getLogger("sim.rover")

POLL_S = 0.001  # with Zenoh: how often the idle loop looks at the down-key FIFO
INBOX_MAX = 65536  # datagrams waiting for the loop (UDP); more are dropped and counted

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2


# ------------------------------------------------------------------ config


def parse_mavlink_url(text: str) -> UdpOutUrl | UdpInUrl:
    """``--mavlink``: ``udpout:HOST:PORT`` (send to a GCS listening there; replies
    come back to our ephemeral port) or ``udpin:HOST:PORT`` (bind there; answer
    whoever sent last), parsed by the project's one URL parser
    (``fleetbase.urls``, which also takes ``udp://`` and ``udpin://``)."""
    try:
        url = parse_url(text)
    except UrlError as exc:
        raise UrlError(f"--mavlink: {exc}") from None
    if not isinstance(url, (UdpOutUrl, UdpInUrl)):
        raise UrlError(f"--mavlink {text!r}: the simulated rovers speak MAVLink over UDP only: "
                       "expected udpout:HOST:PORT or udpin:HOST:PORT")
    return url


@dataclass(frozen=True)
class RoverConfig:
    fleet: str
    sysids: tuple[int, ...]
    starts: tuple[tuple[float, float, float], ...]
    zenoh_mode: str | None  # None = no Zenoh
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_open_timeout_s: float = 10.0
    zenoh_secrets: Path | None = None  # --secrets DIR (credentials of --role); checked when the session opens
    zenoh_role: str | None = None
    zenoh_insecure: bool = False       # --insecure: plain tcp, no auth (loud)
    zenoh_allow_wildcard_listen: bool = False
    host: str | None = None  # --host H: one sample per tick and direction on fleet/F/host/H (protocols.hostwire)
    mavlink: UdpOutUrl | UdpInUrl | None = None
    rate_hz: float = 50.0
    time_factor: float = 1.0
    duration_s: float | None = None
    frame: WorldFrame = field(default_factory=WorldFrame)
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    faults: Faults = field(default_factory=Faults)
    seed: int = 0
    receipts: Path | None = None
    world: World | None = None  # None: no sensors (behaviour as before --world existed)
    fan: DistanceFan | None = None
    detector: MineDetector | None = None
    detector_sysids: tuple[int, ...] | None = None  # None = every rover
    obstacle_interval_s: float = DEFAULT_SENSOR_INTERVAL_S
    detector_interval_s: float = DEFAULT_SENSOR_INTERVAL_S
    signing_key: bytes | None = None  # MAVLink 2 signing as ArduPilot with a key set (--signing-key-file)
    plant: str = "unicycle"            # --plant: "unicycle" (ideal) | "ardupilot" (sim/plant.py)


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim.rover",
        description="Simulated ArduPilot-like rovers speaking MAVLink over Zenoh (default) and/or UDP.",
    )
    p.add_argument("--fleet", required=True, help="fleet name (Zenoh key space fleet/<fleet>/...)")
    who = p.add_argument_group("which rovers (give --sysid ... or --count)")
    who.add_argument("--sysid", type=int, action="append", default=[], help="a rover's MAVLink system id; repeat")
    who.add_argument("--count", type=int, help="number of rovers with consecutive sysids")
    who.add_argument("--first-sysid", type=int, default=1, help="first sysid with --count (default 1)")
    p.add_argument("--start", action="append", default=[], metavar="X,Y,THETA_DEG",
                   help="start pose in world units and degrees CCW from +x (east); one per rover, in sysid order. "
                        "A negative first value works as --start=-300,-200,20 or --start -300,-200,20. "
                        "Default: a row along +x, --spacing apart, facing east")
    p.add_argument("--spacing", type=float, default=5.0, help="spacing of the default start row (world units)")
    z = p.add_argument_group("Zenoh (multicast scouting is always off)")
    z.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="e.g. tls/127.0.0.1:7447; repeat. Default when no --zenoh-* option: tls/127.0.0.1:7447 "
                        "(tcp/ with --insecure)")
    z.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="e.g. tls/127.0.0.1:7448 (peer mode; never a wildcard address unless allowed)")
    z.add_argument("--zenoh-mode", choices=("peer", "client"),
                   help="default client (through a router); peer when only --zenoh-listen is given")
    z.add_argument("--zenoh-open-timeout-s", type=float, default=10.0, help="keep retrying zenoh.open() this long")
    z.add_argument("--no-zenoh", action="store_true", help="UDP only")
    z.add_argument("--host", metavar="NAME",
                   help="be rover host NAME: ONE sample per tick carries the frames of all these rovers "
                        "(fleet/F/host/NAME/mavlink/up), one per GCS tick the frames for them (.../down); the GCS "
                        "lists them as zenoh://F/SYSID?host=NAME. Secure: NAME is the --role. Default: per-rover keys")
    zenoh_security.add_arguments(p)
    p.add_argument("--mavlink", metavar="udpout:HOST:PORT|udpin:HOST:PORT",
                   help="also speak MAVLink over UDP (one socket for all rovers)")
    t = p.add_argument_group("time")
    t.add_argument("--rate-hz", type=float, default=50.0, help="physics/telemetry tick rate in wall time")
    t.add_argument("--time-factor", type=float, default=1.0, help="sim seconds per wall second")
    t.add_argument("--duration-s", type=float, help="stop after this many wall seconds (default: run until signalled)")
    w = p.add_argument_group("world <-> MAVLink mapping")
    w.add_argument("--metres-per-unit", type=float, default=1.0)
    w.add_argument("--home-lat", type=float, default=0.0, help="latitude of world (0, 0), degrees")
    w.add_argument("--home-lon", type=float, default=0.0, help="longitude of world (0, 0), degrees")
    w.add_argument("--home-alt", type=float, default=0.0, help="altitude, metres")
    v = p.add_argument_group("vehicle limits (world units)")
    d = VehicleLimits()
    v.add_argument("--max-speed", type=float, default=d.max_speed)
    v.add_argument("--min-speed", type=float, default=d.min_speed, help="negative allows reversing")
    v.add_argument("--max-turn-rate", type=float, default=d.max_turn_rate, help="rad/s")
    v.add_argument("--max-accel", type=float, default=d.max_accel)
    v.add_argument("--plant", choices=PLANTS, default="unicycle",
                   help="unicycle: the command is the motion (within the limits above); ardupilot: ArduPilot "
                        "Rover's speed and turn-rate loops and its SITL vehicle with stock parameters "
                        "(sim/plant.py, SI, mapped by --metres-per-unit; the limits above are not used)")
    f = p.add_argument_group("faults (for tests)")
    f.add_argument("--fault-rx-loss", type=float, default=0.0, help="probability to drop an incoming datagram")
    f.add_argument("--fault-tx-loss", type=float, default=0.0, help="probability to drop an outgoing frame")
    f.add_argument("--fault-delay-ms", type=float, default=0.0, help="added one-way delay, both directions")
    f.add_argument("--fault-tx-bad-bytes", type=float, default=0.0, help="probability to send junk instead of a frame")
    f.add_argument("--fault-rx-bad-bytes", type=float, default=0.0, help="probability to corrupt an incoming datagram")
    f.add_argument("--seed", type=int, default=0, help="seed of the fault generator")
    s = p.add_argument_group("sensors (only with --world)")
    s.add_argument("--world", type=Path, metavar="FILE.toml",
                   help="scenario/world TOML with a [world] section (sim/world.py); turns the sensors on")
    fd = DistanceFan()
    s.add_argument("--fan-fov-deg", type=float, default=float(np.rad2deg(fd.fov_rad)), help="distance fan field of view")
    s.add_argument("--fan-beams", type=int, default=fd.beam_count, help="beams in the fan (<= 72)")
    s.add_argument("--fan-range", type=float, default=fd.max_range_m, help="fan max range, world units")
    s.add_argument("--fan-noise-std", type=float, default=0.0, help="Gaussian range noise, world units")
    s.add_argument("--fan-outlier-prob", type=float, default=0.0, help="chance per beam of a spurious return")
    s.add_argument("--no-fan", action="store_true", help="no distance fan (no OBSTACLE_DISTANCE)")
    s.add_argument("--detector-radius", type=float, default=MineDetector().radius_m, help="mine detector radius, units")
    s.add_argument("--detector-noise-std", type=float, default=0.0, help="detection position noise, world units")
    s.add_argument("--detector-sysid", type=int, action="append", default=[],
                   help="a rover that carries a mine detector; repeat (default: every rover)")
    s.add_argument("--no-detector", action="store_true", help="no rover carries a mine detector")
    s.add_argument("--obstacle-rate-hz", type=float, default=1.0 / DEFAULT_SENSOR_INTERVAL_S)
    s.add_argument("--detector-rate-hz", type=float, default=1.0 / DEFAULT_SENSOR_INTERVAL_S)
    p.add_argument("--signing-key-file", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex digits on one line): the rovers behave like ArduPilot with "
                        "that key set: sign what they send, drop unsigned, wrong-key and replayed frames (counted). "
                        "Without it they accept unsigned frames until a SETUP_SIGNING sets a key")
    p.add_argument("--receipts", type=Path, help="append setpoint receipts (sysid,stamp_ms,rx_s) to this CSV file")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def parse_args(argv: list[str] | None = None) -> tuple[RoverConfig, str]:
    """Parse and validate the command line; exits with code 2 and a message on
    bad arguments. Returns the config and the log level."""
    parser = _build_parser()
    a = parser.parse_args(_join_start_values(sys.argv[1:] if argv is None else list(argv)))
    try:
        cfg = _config_from(a)
    except (ValueError, UserError) as exc:  # a bad argument or --world file
        parser.error(str(exc))  # exit 2, no traceback
    return cfg, a.log_level


def _join_start_values(argv: list[str]) -> list[str]:
    """``--start -300,-200,20`` -> ``--start=-300,-200,20``: argparse reads a value that
    starts with '-' and is not a plain negative number as an option, so a pose with a
    negative x would be rejected ("expected one argument")."""
    out: list[str] = []
    it = iter(range(len(argv)))
    for i in it:
        if argv[i] == "--start" and i + 1 < len(argv) and argv[i + 1].startswith("-") and "," in argv[i + 1]:
            out.append(f"--start={argv[i + 1]}")
            next(it, None)
        elif argv[i] == "--":
            out.extend(argv[i:])
            break
        else:
            out.append(argv[i])
    return out


def _positive(name: str, v: float) -> float:
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive number, got {v}")
    return v


def _config_from(a: argparse.Namespace) -> RoverConfig:
    fleet = keys.validate_fleet(a.fleet)
    if a.sysid and a.count is not None:
        raise ValueError("give either --sysid (repeatable) or --count, not both")
    if a.count is not None:
        if a.count < 1:
            raise ValueError(f"--count must be >= 1, got {a.count}")
        sysids = tuple(range(a.first_sysid, a.first_sysid + a.count))
    elif a.sysid:
        sysids = tuple(a.sysid)
    else:
        raise ValueError("no rovers: give --sysid N (repeatable) or --count N")
    for s in sysids:
        keys.validate_sysid(s)
    if len(set(sysids)) != len(sysids):
        raise ValueError(f"duplicate --sysid values: {sorted(s for s in set(sysids) if sysids.count(s) > 1)}")
    if a.start:
        starts = parse_starts(a.start)
        if len(starts) != len(sysids):
            raise ValueError(f"{len(starts)} --start poses for {len(sysids)} rovers: give one per rover or none")
    else:
        starts = [(i * a.spacing, 0.0, 0.0) for i in range(len(sysids))]
    if a.no_zenoh and (a.zenoh_connect or a.zenoh_listen):
        raise ValueError("--no-zenoh contradicts --zenoh-connect/--zenoh-listen")
    if a.no_zenoh and not a.mavlink:
        raise ValueError("--no-zenoh without --mavlink leaves the rovers unreachable")
    connect, listen = tuple(a.zenoh_connect), tuple(a.zenoh_listen)
    if not a.no_zenoh and not connect and not listen:
        connect = (f"{'tcp' if a.insecure else 'tls'}/127.0.0.1:7447",)
    for ep in connect + listen:
        proto, sep, addr = ep.partition("/")
        if not sep or not proto or not addr:
            raise ValueError(f"Zenoh endpoint {ep!r} must look like tcp/HOST:PORT")
    a.zenoh_mode = a.zenoh_mode or ("peer" if listen and not connect else "client")
    if a.zenoh_mode == "client" and not connect and not a.no_zenoh:
        raise ValueError("--zenoh-mode client needs --zenoh-connect (a router to connect to)")
    if a.duration_s is not None:
        _positive("--duration-s", a.duration_s)
    limits = VehicleLimits(min_speed=a.min_speed, max_speed=a.max_speed, max_turn_rate=a.max_turn_rate,
                           max_accel=a.max_accel)
    faults = Faults(rx_loss=a.fault_rx_loss, tx_loss=a.fault_tx_loss, delay_s=a.fault_delay_ms / 1000.0,
                    tx_bad_bytes=a.fault_tx_bad_bytes, rx_bad_bytes=a.fault_rx_bad_bytes)
    sensors = _sensors_from(a, sysids)
    return RoverConfig(
        **sensors,
        fleet=fleet,
        sysids=sysids,
        starts=tuple(starts),
        zenoh_mode=None if a.no_zenoh else a.zenoh_mode,
        zenoh_connect=connect,
        zenoh_listen=listen,
        zenoh_secrets=Path(a.secrets) if a.secrets else None,
        zenoh_role=a.role,
        zenoh_insecure=a.insecure,
        zenoh_allow_wildcard_listen=a.allow_wildcard_listen,
        host=_host(a),
        zenoh_open_timeout_s=_positive("--zenoh-open-timeout-s", a.zenoh_open_timeout_s),
        mavlink=parse_mavlink_url(a.mavlink) if a.mavlink else None,
        rate_hz=_positive("--rate-hz", a.rate_hz),
        time_factor=_positive("--time-factor", a.time_factor),
        duration_s=a.duration_s,
        frame=WorldFrame(home_lat_deg=a.home_lat, home_lon_deg=a.home_lon, home_alt_m=a.home_alt,
                         metres_per_unit=a.metres_per_unit),
        limits=limits,
        faults=faults,
        seed=a.seed,
        receipts=a.receipts,
        signing_key=_signing_key(a),
        plant=a.plant,
    )


def _host(a) -> str | None:
    if a.host is None:
        return None
    if a.no_zenoh:
        raise ValueError("--host needs Zenoh (it names the rover host's keys); drop --no-zenoh")
    return keys.validate_host(a.host)


def _signing_key(a) -> bytes | None:
    """--signing-key-file, else the key of --secrets DIR (DIR/mavlink-signing.key) when it has one
    and --insecure is not given: the credentials that secure Zenoh secure MAVLink too."""
    if a.signing_key_file is not None:
        return load_key_file(a.signing_key_file, "--signing-key-file")
    if a.secrets and not a.insecure:
        from fleetbase.signing_key import DEFAULT_NAME

        path = Path(a.secrets) / DEFAULT_NAME
        if path.exists():
            return load_key_file(path, "the signing key of --secrets")
    return None


_SENSOR_FLAGS = ("fan_fov_deg", "fan_beams", "fan_range", "fan_noise_std", "fan_outlier_prob", "no_fan",
                 "detector_radius", "detector_noise_std", "detector_sysid", "no_detector", "obstacle_rate_hz",
                 "detector_rate_hz")


def load_world(path: Path) -> World:
    """The [world] section of a TOML file (ValueError naming the file on any problem)."""
    import tomllib

    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except OSError as exc:
        raise ValueError(f"--world {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"--world {path}: not valid TOML: {exc}") from None
    section = doc.get("world")
    if not isinstance(section, dict):
        raise ValueError(f"--world {path}: no [world] table")
    # [world.explore] / [world.sensors] of an exploration scenario are the mission's, not the world's
    return world_from_toml({k: v for k, v in section.items() if k not in ("explore", "sensors")}, source=str(path))


def _sensors_from(a: argparse.Namespace, sysids: tuple[int, ...]) -> dict:
    if a.world is None:
        defaults = _build_parser().parse_args(["--fleet", "x", "--count", "1"])
        changed = [k for k in _SENSOR_FLAGS if getattr(a, k) != getattr(defaults, k)]
        if changed:
            raise ValueError(f"sensor options need --world: --{changed[0].replace('_', '-')}")
        return {}
    world = load_world(a.world)
    fan = None
    if not a.no_fan:
        if not 1 <= a.fan_beams <= 72:
            raise ValueError(f"--fan-beams must be 1..72 (OBSTACLE_DISTANCE has 72 slots), got {a.fan_beams}")
        fan = DistanceFan(fov_rad=math.radians(_positive("--fan-fov-deg", a.fan_fov_deg)), beam_count=a.fan_beams,
                          max_range_m=_positive("--fan-range", a.fan_range), noise_std_m=a.fan_noise_std,
                          outlier_prob=a.fan_outlier_prob)
        off, inc = fan.obstacle_distance_layout()
        if fan.beam_count > 1 and a.fan_beams > int(360.0 / abs(inc) + 0.5):
            raise ValueError("--fan-fov-deg / --fan-beams: beams too sparse for OBSTACLE_DISTANCE's slot rule")
    detector = None
    det_ids = None
    if a.no_detector and a.detector_sysid:
        raise ValueError("--no-detector contradicts --detector-sysid")
    if not a.no_detector:
        detector = MineDetector(radius_m=_positive("--detector-radius", a.detector_radius),
                                position_noise_std_m=a.detector_noise_std)
        if a.detector_sysid:
            unknown = sorted(set(a.detector_sysid) - set(sysids))
            if unknown:
                raise ValueError(f"--detector-sysid {unknown[0]} is not one of the rovers {list(sysids)}")
            det_ids = tuple(a.detector_sysid)
    return dict(world=world, fan=fan, detector=detector, detector_sysids=det_ids,
                obstacle_interval_s=1.0 / _positive("--obstacle-rate-hz", a.obstacle_rate_hz),
                detector_interval_s=1.0 / _positive("--detector-rate-hz", a.detector_rate_hz))


def build_endpoint(cfg: RoverConfig, now_s: float) -> tuple[RoverFleet, RoverFleet | SensorRovers]:
    """The fleet, and what the loop drives: the fleet itself, or the fleet with
    sensors when a world is configured."""
    fleet = RoverFleet(
        cfg.sysids, cfg.starts, now_s=now_s, frame=cfg.frame, limits=cfg.limits, faults=cfg.faults,
        rng=np.random.default_rng(cfg.seed), signing_key=cfg.signing_key, plant=cfg.plant,
    )
    fleet.advance_signing(time.time())
    if cfg.world is None:
        return fleet, fleet
    sensors = SensorRovers(
        fleet, cfg.world, fan=cfg.fan, detector=cfg.detector, detector_sysids=cfg.detector_sysids,
        rng=np.random.default_rng([cfg.seed, 1]), obstacle_interval_s=cfg.obstacle_interval_s,
        detector_interval_s=cfg.detector_interval_s,
    )
    return fleet, sensors


# -------------------------------------------------------------------- run


def run(cfg: RoverConfig, stop: threading.Event | None = None) -> int:
    stop = stop or threading.Event()
    inbox = BoundedQueue(INBOX_MAX)  # the UDP reader's datagrams; a stalled loop drops (counted), never grows
    t0 = time.monotonic()

    def sim_now(wall: float) -> float:
        return t0 + cfg.time_factor * (wall - t0)

    security = None if cfg.zenoh_mode is None else zenoh_security.session_security(
        cfg.zenoh_secrets, cfg.zenoh_role, cfg.zenoh_insecure, who="python -m sim.rover",
        allow_wildcard_listen=cfg.zenoh_allow_wildcard_listen)  # neither secrets nor --insecure: exit 2
    if security is not None:
        zenoh_security.check_rover_host(security, cfg.fleet, cfg.sysids, host=cfg.host)
    fleet, endpoint = build_endpoint(cfg, sim_now(t0))
    session = zlink = udp = None
    receipts_file = open(cfg.receipts, "a", encoding="utf-8") if cfg.receipts else None
    try:
        if cfg.zenoh_mode is not None:
            session = open_zenoh(cfg.zenoh_mode, cfg.zenoh_connect, cfg.zenoh_listen, cfg.zenoh_open_timeout_s, stop,
                                 security=security)
            zlink = ZenohVehicles(session, cfg.fleet, cfg.sysids) if cfg.host is None else \
                HostVehicles(session, cfg.fleet, cfg.host, cfg.sysids)
        if cfg.mavlink is not None:
            udp = UdpLink(cfg.mavlink)  # one socket for all rovers; its reader thread feeds the inbox
            udp.start(lambda data, rx: inbox.put((None, data, rx)))
        log.info("%d rover(s) sysid %s fleet %r%s up: zenoh %s connect=%s listen=%s; udp %s%s; %.0f Hz x%.2f; "
                 "MAVLink signing %s", len(cfg.sysids), _ids(cfg.sysids), cfg.fleet,
                 "" if cfg.host is None else f" host {cfg.host!r}", cfg.zenoh_mode or "off",
                 list(cfg.zenoh_connect), list(cfg.zenoh_listen), cfg.mavlink if udp else "off",
                 f" (local port {udp.local_port})" if udp else "", cfg.rate_hz, cfg.time_factor,
                 "off" if cfg.signing_key is None else "on (unsigned frames dropped)")

        send = _sender(zlink, udp)

        def on_bytes(via, data, rx) -> None:
            send(endpoint.receive(data, sim_now(rx), via=via))

        period = 1.0 / cfg.rate_hz
        k = 0
        overruns = 0
        end = None if cfg.duration_s is None else t0 + cfg.duration_s
        next_flush = t0 + 1.0
        while not stop.is_set():
            due = t0 + k * period
            now = time.monotonic()
            if end is not None and now >= end:
                break
            if now < due:
                n = _take_down(zlink, fleet, send, sim_now) if zlink is not None else 0
                while True:
                    try:
                        via, data, rx = inbox.get_nowait()
                    except queue.Empty:
                        break
                    on_bytes(via, data, rx)
                    n += 1
                if n:
                    continue
                try:  # with Zenoh: look at its FIFO again after POLL_S
                    via, data, rx = inbox.get(timeout=min(due - now, POLL_S if zlink is not None else 0.1))
                except queue.Empty:
                    continue
                on_bytes(via, data, rx)
                continue
            send(endpoint.tick(sim_now(now)))
            _log_timeouts(fleet)
            # next deadline on the grid; skip missed ticks instead of bursting
            late = int((now - due) / period)
            if late:
                overruns += late
            k += 1 + late
            if now >= next_flush:
                fleet.advance_signing(time.time())
                if receipts_file is not None:
                    _write_receipts(receipts_file, fleet)
                next_flush = now + 1.0
        log.info("stopping: %d tick(s) skipped as late; link counters %s; inbox dropped %d", overruns,
                 fleet.link_counters(), inbox.dropped)
        log.info("setpoint timeouts %d; fence %s; host %s", fleet.stats["in_SETPOINT_TIMEOUT"],
                 None if zlink is None or zlink.fence is None else zlink.fence.counts, getattr(zlink, "counts", None))
        return EXIT_OK
    finally:
        if receipts_file is not None:
            _write_receipts(receipts_file, fleet)
            receipts_file.close()
        if udp is not None:
            udp.close()
        if zlink is not None:
            zlink.close()
        if session is not None:
            session.close()


def _sender(zlink, udp):
    """``send(out)``: the (sysid, frame) pairs of ``out`` joined per rover, on Zenoh (per rover a sample
    on its own key, or with --host one sample for all) and / or the UDP socket."""
    def send(out) -> None:
        if not out:
            return
        batches: dict[int, list[bytes]] = defaultdict(list)
        for sysid, frame in out:
            batches[sysid].append(frame)
        payloads = [b"".join(frames) for frames in batches.values()]
        if zlink is not None:
            zlink.send_many(list(batches), payloads)
        if udp is not None:
            for payload in payloads:
                udp.send(payload)

    return send


def _log_timeouts(fleet: RoverFleet) -> None:
    """One WARNING per setpoint timeout, stamped with its exact entry on the sim clock (= time.monotonic()
    at time factor 1): what an operator at the vehicle sees in its log (and the STATUSTEXT it sends)."""
    for sysid, entry_s, last_s, v in fleet.drain_timeouts():
        log.warning("rover %d: setpoint timeout at t=%.3f s, %.3f s after its last setpoint (t=%.3f s): stopping "
                    "from %.2f units/s", sysid, entry_s, entry_s - last_s, last_s, v)


def _take_down(zlink: ZenohVehicles, fleet: RoverFleet, send, sim_now) -> int:
    """What waits on the down keys, taken at once (one receive time) and applied as one batch
    (sim.rover_batch: the setpoints column-wise); returns the number of samples."""
    vias, datas = zlink.take(4096)
    if datas:
        send(receive_many(fleet, vias, datas, sim_now(time.monotonic())))
    return len(datas)


def _write_receipts(f, fleet: RoverFleet) -> None:
    r = fleet.drain_receipts()
    if len(r):  # one write, Python ints and floats (a loop over numpy rows cost the bench's sims ~10 %)
        ids, stamps = r[:, 0].astype(np.int64).tolist(), r[:, 1].astype(np.int64).tolist()
        f.write("".join(f"{s},{t},{x:.6f}\n" for s, t, x in zip(ids, stamps, r[:, 2].tolist())))
    f.flush()


def _ids(sysids) -> str:
    s = list(sysids)
    if len(s) > 6 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}..{s[-1]}"
    return ",".join(map(str, s))


def main(argv: list[str] | None = None) -> int:
    cfg, level = parse_args(argv)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    stop = threading.Event()

    def on_signal(signum, _frame):
        # only the flag: logging from a signal handler can raise and skip stop.set()
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        return run(cfg, stop)
    except UserError as exc:  # one line, exit 2
        print(f"python -m sim.rover: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except LinkError as exc:
        log.error("%s", exc)
        return EXIT_RUNTIME
    except OSError as exc:  # e.g. --mavlink udpin port already in use
        log.error("I/O error: %s", exc)
        return EXIT_RUNTIME


if __name__ == "__main__":
    sys.exit(main())
