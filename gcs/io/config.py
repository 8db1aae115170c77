"""`gcs run` configuration: one validated object built from a TOML file.

    [fleet]   name (Zenoh fleet name), scenario (path, relative to this file),
              gains (optional path), tick_rate_hz (10, fleet clock), lost_timeout_s (3.0,
              wall clock), retry_s (1.0, wall clock), time_factor (1.0: fleet-clock seconds per wall second;
              must match the simulated rovers' --time-factor), duration_s
              (optional: mission length; default until Ctrl-C), status_rate_hz (2),
              tlog (optional path), stats (optional path: loop timings JSON at exit), out (optional: directory for metrics.json + figures),
              predict (true: dead-reckon poses to the tick time), telemetry_interval_s (0.1:
              GLOBAL_POSITION_INT, which the controller runs on), slow_telemetry_interval_s (1.0:
              ATTITUDE, LOCAL_POSITION_NED, SYS_STATUS, for status; see protocols.profile)
    [frame]   home_lat_deg, home_lon_deg, home_alt_m, metres_per_unit
    [zenoh]   mode ("peer" | "client"), connect = [...], listen = [...], open_timeout_s
    [[rovers]] role (a scenario robot name), url, sysid (required unless zenoh://F/N)
    [[rover_range]] compact form for big simulated fleets: ``count`` Zenoh rovers
              zenoh://<fleet>/<first_sysid + k> with roles <role_prefix><first_index + k>,
              k = 0..count-1 (keys fleet, count, role_prefix, first_sysid = 1, first_index = 1)
    [map]     optional: build the occupancy map T from the rovers' sensor reports (see
              gcs/io/mapservice.py). Geometry in world units (metres_per_unit apart):
              area_size (default: the scenario's [world] size), cell_size (1.0),
              origin_x, origin_y (0.0: the area's south-west corner); state (path of the
              persistent map state .npz, relative to this file; default: not persisted),
              save_every_s (0.5, wall clock: save throttle), publish (true: MAPWIRE on
              fleet/<name>/map, needs [zenoh]), rovers_every_s (0.5, wall clock: rover
              positions for watchers), hit_threshold (2), max_range_m (100.0) and
              max_detector_radius_m (10.0) (sensor reach believed, metres), avoid (false:
              blend gcs.control.avoidance repulsion from the live map into the setpoints),
              avoid_rebuild_s (0.5, wall clock: repulsion field rebuilt at most this often).
              Without [map] no map is built.

Sysid spaces: a MAVLink sysid is 1..255, so a fleet of more than 255 rovers spans
several Zenoh fleets. Direct links (udp/tcp/serial) and zenoh://<fleet.name>/N share
one sysid space (a bridged rover may also be reached directly: the duplicate check
sees it); every other Zenoh fleet named in a URL is a sysid space of its own.

Unknown keys and bad values raise ConfigError naming the key and the file.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from fleetbase.urls import Endpoint, UrlError, ZenohUrl, parse_url
from gcs.mapping.grid import GridSpec
from protocols import keys



class ConfigError(ValueError):
    """Invalid fleet config; the message names the file and the key."""


@dataclass(frozen=True)
class RoverEntry:
    role: str
    url: Endpoint
    sysid: int
    #: sysid space ("" = direct links and the config's own Zenoh fleet; else another Zenoh fleet)
    network: str = ""


@dataclass(frozen=True)
class ZenohSettings:
    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    open_timeout_s: float = 10.0


@dataclass(frozen=True)
class MapSettings:
    """The [map] section. Lengths in world units unless the name says _m (metres) or _s (wall seconds)."""

    area_size: float | None = None   # None: the scenario's [world] size
    cell_size: float = 1.0
    origin_x: float = 0.0
    origin_y: float = 0.0
    state: Path | None = None
    save_every_s: float = 0.5
    publish: bool = True
    rovers_every_s: float = 0.5
    hit_threshold: int = 2
    max_range_m: float = 100.0
    max_detector_radius_m: float = 10.0
    avoid: bool = False              # blend repulsion from the live map into the setpoints
    avoid_rebuild_s: float = 0.5     # wall seconds: the repulsion field is rebuilt at most this often (on change)
    fresh: bool = False              # ignore a saved state (gcs run --fresh-map)


@dataclass(frozen=True)
class RunConfig:
    source: str
    fleet: str
    scenario: Path
    rovers: tuple[RoverEntry, ...]
    gains: Path | None = None
    tick_rate_hz: float = 10.0
    lost_timeout_s: float = 3.0
    retry_s: float = 1.0
    time_factor: float = 1.0
    duration_s: float | None = None
    status_rate_hz: float = 2.0
    tlog: Path | None = None
    stats: Path | None = None
    out: Path | None = None
    predict: bool = True
    telemetry_interval_s: float = 0.1
    slow_telemetry_interval_s: float = 1.0
    home_lat_deg: float = 0.0
    home_lon_deg: float = 0.0
    home_alt_m: float = 0.0
    metres_per_unit: float = 1.0
    zenoh: ZenohSettings | None = None
    map: MapSettings | None = None
    extra: dict = field(default_factory=dict, compare=False)


_FLEET = {"name": str, "scenario": str, "gains": str, "tick_rate_hz": float, "lost_timeout_s": float,
          "retry_s": float, "time_factor": float, "duration_s": float, "status_rate_hz": float, "tlog": str, "stats": str,
          "out": str, "predict": bool, "telemetry_interval_s": float,
          "slow_telemetry_interval_s": float}
_FRAME = {"home_lat_deg": float, "home_lon_deg": float, "home_alt_m": float, "metres_per_unit": float}
_ZENOH = {"mode": str, "connect": list, "listen": list, "open_timeout_s": float}
_ROVER = {"role": str, "url": str, "sysid": int}
_RANGE = {"fleet": str, "count": int, "role_prefix": str, "first_sysid": int, "first_index": int}
_MAP = {"area_size": float, "cell_size": float, "origin_x": float, "origin_y": float, "state": str,
        "save_every_s": float, "publish": bool, "rovers_every_s": float, "hit_threshold": int,
        "max_range_m": float, "max_detector_radius_m": float, "avoid": bool, "avoid_rebuild_s": float}
_POSITIVE = {"area_size", "cell_size", "avoid_rebuild_s", "save_every_s", "rovers_every_s", "max_range_m", "max_detector_radius_m",
             "tick_rate_hz", "lost_timeout_s", "retry_s", "time_factor", "duration_s", "status_rate_hz",
             "telemetry_interval_s", "slow_telemetry_interval_s", "metres_per_unit", "open_timeout_s"}


def _check(tbl, spec, section, src) -> dict:
    if not isinstance(tbl, dict):
        raise ConfigError(f"{src}: [{section}] must be a table")
    for k, v in tbl.items():
        if k not in spec:
            raise ConfigError(f"{src}: unknown key '{section}.{k}' (allowed: {', '.join(spec)})")
        want = spec[k]
        ok = isinstance(v, want) and not (want is int and isinstance(v, bool))
        if want is float:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not ok:
            raise ConfigError(f"{src}: key '{section}.{k}' must be {want.__name__}, got {v!r}")
        if want is float and (not math.isfinite(v) or (k in _POSITIVE and v <= 0)):
            raise ConfigError(f"{src}: key '{section}.{k}' must be a finite{' positive' if k in _POSITIVE else ''} "
                              f"number, got {v!r}")
        if want is list and not all(isinstance(e, str) for e in v):
            raise ConfigError(f"{src}: key '{section}.{k}' must be a list of strings like \"tcp/127.0.0.1:7447\"")
    return tbl


def load_config(path: str | Path, **overrides) -> RunConfig:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return config_from_dict(data, path, **overrides)


def config_from_dict(data: dict, path: Path, **overrides) -> RunConfig:
    src = str(path)
    base = path.parent
    allowed = {"fleet", "frame", "zenoh", "rovers", "rover_range", "map"}
    for k in data:
        if k not in allowed:
            raise ConfigError(f"{src}: unknown key '{k}' (allowed sections: {', '.join(sorted(allowed))})")
    if "fleet" not in data:
        raise ConfigError(f"{src}: missing section [fleet]")
    fl = _check(data["fleet"], _FLEET, "fleet", src)
    fr = _check(data.get("frame", {}), _FRAME, "frame", src)
    for k in ("name", "scenario"):
        if k not in fl:
            raise ConfigError(f"{src}: missing key 'fleet.{k}'")
    try:
        fleet = keys.validate_fleet(fl["name"])
    except ValueError as exc:
        raise ConfigError(f"{src}: key 'fleet.name': {exc}") from None
    zen = None
    if "zenoh" in data:
        z = _check(data["zenoh"], _ZENOH, "zenoh", src)
        mode = z.get("mode", "peer")
        if mode not in ("peer", "client"):
            raise ConfigError(f"{src}: key 'zenoh.mode' must be \"peer\" or \"client\", got {mode!r}")
        for ep in z.get("connect", []) + z.get("listen", []):
            proto, sep, addr = ep.partition("/")
            if not sep or not proto or not addr:
                raise ConfigError(f"{src}: Zenoh endpoint {ep!r} must look like tcp/HOST:PORT")
        if mode == "client" and not z.get("connect"):
            raise ConfigError(f"{src}: zenoh.mode = \"client\" needs zenoh.connect (a router)")
        zen = ZenohSettings(mode, tuple(z.get("connect", [])), tuple(z.get("listen", [])),
                            float(z.get("open_timeout_s", 10.0)))
    rv = data.get("rovers", [])
    ranges = data.get("rover_range", [])
    if not isinstance(rv, list) or not isinstance(ranges, list) or not (rv or ranges):
        raise ConfigError(f"{src}: need at least one [[rovers]] entry (role, url) or [[rover_range]]")
    rv = list(rv)
    for i, g in enumerate(ranges):
        sec = f"rover_range[{i}]"
        _check(g, _RANGE, sec, src)
        for k in ("fleet", "count", "role_prefix"):
            if k not in g:
                raise ConfigError(f"{src}: missing key '{sec}.{k}'")
        if g["count"] < 1:
            raise ConfigError(f"{src}: key '{sec}.count' must be >= 1, got {g['count']}")
        first, first_index = g.get("first_sysid", 1), g.get("first_index", 1)
        last = first + g["count"] - 1
        if not (keys.SYSID_MIN <= first and last <= keys.SYSID_MAX):
            raise ConfigError(f"{src}: [[{sec}]] sysids {first}..{last} leave {keys.SYSID_MIN}..{keys.SYSID_MAX}: "
                              f"split the rovers over more Zenoh fleets")
        rv += [{"role": f"{g['role_prefix']}{first_index + k}", "url": f"zenoh://{g['fleet']}/{first + k}"}
               for k in range(g["count"])]
    rovers = []
    for i, r in enumerate(rv):
        sec = f"rovers[{i}]"
        _check(r, _ROVER, sec, src)
        for k in ("role", "url"):
            if k not in r:
                raise ConfigError(f"{src}: missing key '{sec}.{k}'")
        try:
            url = parse_url(r["url"])
        except UrlError as exc:
            raise ConfigError(f"{src}: key '{sec}.url': {exc}") from None
        sysid = r.get("sysid")
        network = ""
        if isinstance(url, ZenohUrl):
            network = "" if url.fleet == fleet else url.fleet
            if sysid is not None and sysid != url.sysid:
                raise ConfigError(f"{src}: key '{sec}.sysid' = {sysid} contradicts url {r['url']!r}")
            sysid = url.sysid
        elif sysid is None:
            raise ConfigError(f"{src}: missing key '{sec}.sysid' (needed for {r['url']!r}; ArduPilot SYSID_THISMAV)")
        try:
            keys.validate_sysid(sysid)
        except ValueError as exc:
            raise ConfigError(f"{src}: key '{sec}.sysid': {exc}") from None
        rovers.append(RoverEntry(r["role"], url, sysid, network))
    for what, vals in (("role", [r.role for r in rovers]), ("sysid", [(r.network, r.sysid) for r in rovers]),
                       ("url", [str(r.url) for r in rovers])):
        if len(set(vals)) != len(vals):
            raise ConfigError(f"{src}: two [[rovers]] entries share a {what}: {vals}")
    if zen is None and any(isinstance(r.url, ZenohUrl) for r in rovers):
        raise ConfigError(f"{src}: zenoh:// rovers need a [zenoh] section (mode, connect/listen)")

    def rel(p):
        return None if p is None else (base / p if not Path(p).is_absolute() else Path(p))

    values = dict(
        source=src, fleet=fleet, scenario=rel(fl["scenario"]), rovers=tuple(rovers), gains=rel(fl.get("gains")),
        tick_rate_hz=float(fl.get("tick_rate_hz", 10.0)), lost_timeout_s=float(fl.get("lost_timeout_s", 3.0)),
        retry_s=float(fl.get("retry_s", 1.0)), time_factor=float(fl.get("time_factor", 1.0)),
        duration_s=None if "duration_s" not in fl else float(fl["duration_s"]),
        status_rate_hz=float(fl.get("status_rate_hz", 2.0)), tlog=rel(fl.get("tlog")), stats=rel(fl.get("stats")), out=rel(fl.get("out")),
        predict=bool(fl.get("predict", True)), telemetry_interval_s=float(fl.get("telemetry_interval_s", 0.1)),
        slow_telemetry_interval_s=float(fl.get("slow_telemetry_interval_s", 1.0)),
        home_lat_deg=float(fr.get("home_lat_deg", 0.0)), home_lon_deg=float(fr.get("home_lon_deg", 0.0)),
        home_alt_m=float(fr.get("home_alt_m", 0.0)), metres_per_unit=float(fr.get("metres_per_unit", 1.0)),
        zenoh=zen, map=_map_settings(data["map"], src, zen, rel) if "map" in data else None,
    )
    for k, v in overrides.items():
        if v is not None:
            values[k] = v
    return RunConfig(**values)


def _map_settings(tbl, src: str, zen: ZenohSettings | None, rel) -> MapSettings:
    m = _check(tbl, _MAP, "map", src)
    if m.get("hit_threshold", 2) < 1:
        raise ConfigError(f"{src}: key 'map.hit_threshold' must be >= 1, got {m['hit_threshold']}")
    publish = m.get("publish", True)
    if publish and zen is None:
        raise ConfigError(f"{src}: key 'map.publish' = true needs a [zenoh] section (or set map.publish = false)")
    d = MapSettings()
    kw = {k: (float(v) if _MAP[k] is float else v) for k, v in m.items() if k != "state"}
    if "state" in m:
        kw["state"] = rel(m["state"])
    try:
        s = replace(d, **kw)
        if s.area_size is not None:
            GridSpec(s.area_size, s.cell_size, s.origin_x, s.origin_y)
    except ValueError as exc:
        raise ConfigError(f"{src}: [map]: {exc}") from None
    return s
