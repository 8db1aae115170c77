"""`gcs run` configuration: one validated object built from a TOML file.

    [fleet]   the fleet: its Zenoh name, the scenario, gains, clocks, outputs (FleetSection)
    [frame]   where world (0, 0) is on Earth and metres per world unit (FrameSection)
    [zenoh]   optional: the Zenoh session, mode "peer" | "client", endpoints (ZenohSettings)
    [security] the Zenoh credentials: secrets_dir (from `gcs secrets init`), role, or
              insecure = true (loudly); required with [zenoh] (SecuritySettings)
    [[rovers]] role (a scenario robot name), url, sysid (required unless zenoh://F/N)
    [[rover_range]] compact form for big simulated fleets: ``count`` Zenoh rovers
              zenoh://<fleet>/<first_sysid + k> with roles <role_prefix><first_index + k>,
              k = 0..count-1 (RoverRange); ``host = "H"``: they are rover host H's
              (zenoh://<fleet>/<sysid>?host=H: one sample per tick and direction, protocols.hostwire)
    [map]     optional: build the occupancy map T from the rovers' sensor reports (see
              gcs/io/mapservice.py; MapSettings). Without [map] no map is built.
    [telemetry] optional: plausibility checks of positions and sensor reports
              (gcs.fleet.plausibility; TelemetrySettings)
    [signing] optional: MAVLink 2 signing with every rover: key_file, require (SigningSettings)
    [mission] optional: kind = "formation" (default: the scenario's path in formation) or
              "explore" (sweep the scenario's [world.explore] area on the live map; needs [map];
              MissionSettings) or "none" (a service: rovers discovered and HELD, not armed;
              missions start and end by `gcs ctl start` / `abort`; gcs.fleet.operations)
    [limits]  optional: memory / disk bounds and fault retry (gcs/io/limits.py, LimitsSettings)
    [standby] optional: hot standby, two `gcs run` with this config, one active (gcs/io/standby.py;
              StandbySettings)

Each table is a frozen dataclass below: its fields are the keys, with their
units, meanings and defaults (written there only). Paths are relative to the
config file. fleetbase.config checks the file against them: unknown keys and
bad values raise ConfigError (a UserError) naming the key and the file.

Sysid spaces: a MAVLink sysid is 1..255, so a fleet of more than 255 rovers spans
several Zenoh fleets. Direct links (udp/tcp/serial) and zenoh://<fleet.name>/N share
one sysid space (a bridged rover may also be reached directly: the duplicate check
sees it); every other Zenoh fleet named in a URL is a sysid space of its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Literal

from fleetbase.config import InvalidConfigError, load_table, read_toml, setting
from fleetbase.urls import Endpoint, UrlError, ZenohUrl, parse_url
from gcs.fleet.pacing import PacingParams
from gcs.mapping.grid import GridSpec
from protocols import keys

from .limits import LimitsSettings


class ConfigError(InvalidConfigError):
    """Invalid fleet config; the message names the file and the key."""


@dataclass(frozen=True)
class RoverEntry:
    role: str
    url: Endpoint
    sysid: int
    #: sysid space ("" = direct links and the config's own Zenoh fleet; else another Zenoh fleet)
    network: str = ""


def _endpoints(eps: tuple[str, ...]) -> None:
    for ep in eps:
        proto, sep, addr = ep.partition("/")
        if not sep or not proto or not addr:
            raise ValueError(f"Zenoh endpoint {ep!r} must look like tcp/HOST:PORT")


@dataclass(frozen=True)
class ZenohSettings:
    """The [zenoh] section."""

    mode: Literal["peer", "client"] | None = None  # default: client with connect, else peer (listen only)
    connect: tuple[str, ...] = setting((), check=_endpoints)
    listen: tuple[str, ...] = setting((), check=_endpoints)
    open_timeout_s: float = setting(10.0, gt=0)

    def __post_init__(self) -> None:
        if self.mode is None:
            object.__setattr__(self, "mode", "client" if self.connect else "peer")
        if self.mode == "client" and not self.connect:
            raise ValueError('mode = "client" needs zenoh.connect (a router)')


@dataclass(frozen=True)
class MapSettings:
    """The [map] section. Geometry in world units (metres_per_unit apart) unless the name says
    _m (metres); _s: wall-clock seconds."""

    area_size: float | None = setting(None, gt=0)   # None: the scenario's [world] size
    cell_size: float = setting(1.0, gt=0)
    origin_x: float = 0.0            # the area's south-west corner
    origin_y: float = 0.0
    state: Path | None = None        # the persistent map state (.npz); None: not persisted
    save_every_s: float = setting(0.5, gt=0)        # save throttle
    publish: bool = True             # MAPWIRE on fleet/<name>/map (needs [zenoh])
    rovers_every_s: float = setting(0.5, gt=0)      # rover positions for watchers
    hit_threshold: int = setting(2, ge=1)
    max_range_m: float = setting(100.0, gt=0)       # sensor reach believed
    max_detector_radius_m: float = setting(10.0, gt=0)
    avoid: bool = False              # blend gcs.control.avoidance repulsion from the live map into the setpoints
    avoid_rebuild_s: float = setting(0.5, gt=0)     # the repulsion field is rebuilt at most this often (on change)
    fresh: bool = setting(False, in_file=False)     # ignore a saved state (gcs run --fresh-map)

    def __post_init__(self) -> None:
        if self.area_size is not None:
            from gcs.mapping.grid import check_allocatable

            check_allocatable(GridSpec(self.area_size, self.cell_size, self.origin_x, self.origin_y))


@dataclass(frozen=True)
class SigningSettings:
    """The [signing] section: MAVLink 2 signing (protocols.codec.signing) on every rover link.
    The GCS signs every frame it sends; with ``require`` it accepts from the rovers only frames
    signed with the key (unsigned, wrong-key, replayed: dropped, counted per link in the status)."""

    key_file: Path                   # 64 hex digits on one line (`gcs secrets init DIR`: DIR/mavlink-signing.key)
    require: bool = True             # false: unsigned frames from rovers are accepted too (migration only)
    link_id: int = setting(0, ge=0, le=255)         # our link id in the signature block
    #: the key read from key_file when the config is loaded (never in a repr: configs get logged)
    key: bytes | None = field(default=None, repr=False, compare=False, metadata={"in_file": False})


@dataclass(frozen=True)
class MissionSettings:
    """The [mission] section. ``explore`` takes its settings from the scenario's [world.explore] and
    [world.sensors] (gcs.control.explore_config) and needs [map] (its map is the live map)."""

    kind: Literal["formation", "explore", "none"] = "formation"  # none: a service, missions by `gcs ctl start`
    # a formation's path instead of the scenario's: a scenario [path] table (kinds line, arc, segments,
    # waypoints; latlon waypoints default to the [frame] home); checked at load (gcs.scenario.path_section)
    path: dict | None = None
    disarm_at_end: bool = False      # a configured mission's end: HOLD, then disarm (default: HOLD, armed)
    # vehicle parameters that conflict with the scenario's limits (gcs/fleet/vehicle.py): "warn" in the
    # log and status, or "refuse": such a rover is not armed
    param_policy: Literal["warn", "refuse"] = "warn"


@dataclass(frozen=True)
class TelemetrySettings:
    """The [telemetry] section: plausibility checks (gcs.fleet.plausibility). _s: wall seconds."""

    plausibility: bool = True        # false: accept any position / report (debugging only; logged loudly)
    speed_factor: float = setting(1.5, gt=0)    # x the scenario's [vehicle] max_speed
    gps_noise_m: float = setting(5.0, ge=0)     # jitter two fixes of a standing rover may show
    latency_s: float = setting(0.1, ge=0)       # arrival-time jitter allowed per fix
    anchor_s: float = setting(2.0, gt=0)        # the older reference fix is renewed this often
    report_margin_m: float = setting(5.0, ge=0)  # beyond the sensor's range from the rover: report rejected


@dataclass(frozen=True)
class StandbySettings:
    """The [standby] section: one of the `gcs run` with this config is active, the others follow
    (gcs/io/standby.py, docs/standby.md). _s: wall seconds. Needs [zenoh] and zenoh:// rovers."""

    takeover_s: float = setting(1.0, gt=0, lt=3.0)   # silence of the active before a standby takes over (< 3 s)
    state: Path | None = None        # the mission state file (this host's; atomic writes); None: not persisted
    publish_every_s: float = setting(0.1, gt=0)     # mission state on fleet/<name>/gcs/state
    save_every_s: float = setting(0.5, gt=0)        # ... and to the state file (fsync'ed)
    instance: str | None = None      # this ground station's name (unique per host); None: hostname-pid


@dataclass(frozen=True, kw_only=True)
class FleetSection:
    """The [fleet] section. _s: wall-clock seconds unless said otherwise."""

    name: str = setting(check=keys.validate_fleet)  # the Zenoh fleet name
    scenario: Path
    gains: Path | None = None        # None: the fleet's default gains
    tick_rate_hz: float = setting(10.0, gt=0)       # fleet clock
    lost_timeout_s: float = setting(3.0, gt=0)
    stale_timeout_s: float = setting(1.0, gt=0)     # no accepted position this long: STALE (held); < lost_timeout_s
    retry_s: float = setting(1.0, gt=0)
    time_factor: float = setting(1.0, gt=0)         # fleet-clock seconds per wall second (= the rovers' --time-factor)
    duration_s: float | None = setting(None, gt=0)  # mission length (fleet clock); None: until Ctrl-C
    status_rate_hz: float = setting(2.0, gt=0)
    tlog: Path | None = None
    stats: Path | None = None        # loop timings JSON at exit
    out: Path | None = None          # directory for metrics.json + figures
    predict: bool = True             # dead-reckon poses to the tick time
    telemetry_interval_s: float = setting(0.1, gt=0)          # GLOBAL_POSITION_INT, which the controller runs on
    slow_telemetry_interval_s: float = setting(1.0, gt=0)     # ATTITUDE, LOCAL_POSITION_NED, SYS_STATUS (status)
    # vehicle-state authority (gcs/fleet/authority.py): after a rover was disarmed, taken out of GUIDED or
    # rebooted by someone else, "operator" waits for `gcs ctl readmit`, "auto" re-arms it at once
    rearm: Literal["operator", "auto"] = "operator"
    rejoin_speed_max_m_s: float | None = setting(None, gt=0)  # speed cap while rejoining; None: 1.5 x v_d
    on_leader_loss: Literal["hold", "promote"] = "hold"        # gcs/fleet/leader_loss.py
    controller: Literal["fuzzy", "baseline"] = "fuzzy"        # baseline: the classical comparison (docs/sitl.md)
    audit_log: Path | None = None    # operator commands (JSON lines); None: commands.jsonl next to tlog / out
    pacing: PacingParams = field(default_factory=PacingParams)  # [fleet.pacing]: the bring-up's (gcs.fleet.pacing)


@dataclass(frozen=True)
class FrameSection:
    """The [frame] section."""

    home_lat_deg: float = 0.0        # world (0, 0) on Earth
    home_lon_deg: float = 0.0
    home_alt_m: float = 0.0
    metres_per_unit: float = setting(1.0, gt=0)


@dataclass(frozen=True, kw_only=True)
class RoverTable:
    """One [[rovers]] entry."""

    role: str
    url: str
    sysid: int | None = None         # required unless the url is zenoh://F/N


@dataclass(frozen=True, kw_only=True)
class RoverRange:
    """One [[rover_range]] entry."""

    fleet: str
    count: int = setting(ge=1)
    role_prefix: str
    first_sysid: int = 1
    first_index: int = 1
    host: str | None = None          # the rover host serving them: zenoh://F/N?host=H (protocols.hostwire)


@dataclass(frozen=True)
class SecuritySettings:
    """The [security] section: whose Zenoh credentials `gcs run` uses (fleetbase.zenoh_security).
    Secure by default: a config with [zenoh] needs secrets_dir (or insecure = true, loudly)."""

    secrets_dir: Path | None = None  # relative to the config file; made by `gcs secrets init DIR`
    role: str = "gcs"
    insecure: bool = False
    allow_wildcard_listen: bool = False


def zenoh_security(cfg: "RunConfig"):
    """The Zenoh session policy of ``cfg`` (fleetbase.zenoh_security.ZenohSecurity); SecurityError
    (a UserError, exit 2) when neither secrets nor insecure is configured."""
    from fleetbase.zenoh_security import session_security

    s = cfg.security
    return session_security(s.secrets_dir, s.role, s.insecure, who="gcs run", where=f" ({cfg.source} has [zenoh])",
                            allow_wildcard_listen=s.allow_wildcard_listen)


@dataclass(frozen=True, kw_only=True)
class RunFile:
    """A whole `gcs run` config file."""

    fleet: FleetSection
    frame: FrameSection = field(default_factory=FrameSection)
    zenoh: ZenohSettings | None = None
    rovers: tuple[RoverTable, ...] = ()
    rover_range: tuple[RoverRange, ...] = ()
    map: MapSettings | None = None
    mission: MissionSettings = field(default_factory=MissionSettings)
    security: SecuritySettings = field(default_factory=SecuritySettings)
    telemetry: TelemetrySettings = field(default_factory=TelemetrySettings)
    signing: SigningSettings | None = None
    limits: LimitsSettings = field(default_factory=LimitsSettings)
    standby: StandbySettings | None = None


@dataclass(frozen=True)
class RunConfig:
    """What `gcs run` runs: [fleet] and [frame] flattened (``fleet`` is the fleet name), rovers resolved."""

    source: str
    fleet: str
    scenario: Path
    rovers: tuple[RoverEntry, ...]
    gains: Path | None
    tick_rate_hz: float
    lost_timeout_s: float
    retry_s: float
    time_factor: float
    duration_s: float | None
    status_rate_hz: float
    tlog: Path | None
    stats: Path | None
    out: Path | None
    predict: bool
    telemetry_interval_s: float
    slow_telemetry_interval_s: float
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    metres_per_unit: float
    zenoh: ZenohSettings | None
    map: MapSettings | None
    mission: MissionSettings = field(default_factory=MissionSettings)
    security: SecuritySettings = field(default_factory=SecuritySettings)
    stale_timeout_s: float = 1.0
    telemetry: TelemetrySettings = field(default_factory=TelemetrySettings)
    rearm: str = "operator"
    rejoin_speed_max_m_s: float | None = None
    on_leader_loss: str = "hold"
    controller: str = "fuzzy"
    audit_log: Path | None = None
    signing: SigningSettings | None = None
    limits: LimitsSettings = field(default_factory=LimitsSettings)
    standby: StandbySettings | None = None
    pacing: PacingParams = field(default_factory=PacingParams)
    extra: dict = field(default_factory=dict, compare=False)


def load_config(path: str | Path, **overrides) -> RunConfig:
    path = Path(path)
    return config_from_dict(read_toml(path, error=ConfigError), path, **overrides)


def config_from_dict(data: dict, path: Path, **overrides) -> RunConfig:
    """Validate a parsed config file (``path`` names it; relative paths are taken from its directory).

    ``overrides`` (command-line values) replace RunConfig fields when not None.
    """
    src = str(path)
    f = load_table(RunFile, data, where=src, error=ConfigError, base_dir=Path(path).parent)
    rovers = _rovers(f, src)
    if f.zenoh is None and any(isinstance(r.url, ZenohUrl) for r in rovers):
        raise ConfigError(f"{src}: zenoh:// rovers need a [zenoh] section (mode, connect/listen)")
    if f.map is not None and f.map.publish and f.zenoh is None:
        raise ConfigError(f"{src}: key 'map.publish' = true needs a [zenoh] section (or set map.publish = false)")
    if f.mission.kind == "explore" and f.map is None:
        raise ConfigError(f"{src}: key 'mission.kind' = \"explore\" needs a [map] section (the mission sweeps "
                          f"the live map built from the rovers' sensor reports)")
    if f.mission.kind == "none" and f.zenoh is None:
        raise ConfigError(f"{src}: key 'mission.kind' = \"none\" needs a [zenoh] section (missions start by "
                          f"command, on fleet/<name>/cmd)")
    if not f.fleet.stale_timeout_s < f.fleet.lost_timeout_s:
        raise ConfigError(f"{src}: key 'fleet.stale_timeout_s' = {f.fleet.stale_timeout_s!r} must be below "
                          f"'fleet.lost_timeout_s' = {f.fleet.lost_timeout_s!r} (a rover goes STALE before LOST)")
    if not f.fleet.stale_timeout_s > f.fleet.telemetry_interval_s:
        raise ConfigError(f"{src}: key 'fleet.stale_timeout_s' = {f.fleet.stale_timeout_s!r} must be above "
                          f"'fleet.telemetry_interval_s' = {f.fleet.telemetry_interval_s!r}")
    _check_standby(f, rovers, src)
    _check_derived_map(f, src)
    if f.mission.path is not None:
        from gcs.scenario import homed, path_section

        home = (f.frame.home_lat_deg, f.frame.home_lon_deg)
        path_section(homed(f.mission.path, home, f.frame.metres_per_unit), src, "mission.path", error=ConfigError)
    values = {fd.name: getattr(f.fleet, fd.name) for fd in fields(FleetSection)}
    values["fleet"] = values.pop("name")
    values |= {fd.name: getattr(f.frame, fd.name) for fd in fields(FrameSection)}
    values |= dict(source=src, rovers=rovers, zenoh=f.zenoh, map=f.map, mission=f.mission, security=f.security,
                   telemetry=f.telemetry, signing=_signing(f, src), limits=f.limits, standby=f.standby)
    values |= {k: v for k, v in overrides.items() if v is not None}
    wall_hz = values["tick_rate_hz"] * values["time_factor"]
    if wall_hz > MAX_WALL_TICK_HZ:
        raise ConfigError(f"{src}: key 'fleet.tick_rate_hz' = {values['tick_rate_hz']:g} at 'fleet.time_factor' = "
                          f"{values['time_factor']:g} asks for {wall_hz:g} ticks per wall second, more than the loop "
                          f"can meet ({MAX_WALL_TICK_HZ:g})")
    return RunConfig(**values)


MAX_WALL_TICK_HZ = 1000.0  #: ticks per wall second (tick_rate_hz x time_factor) above this are refused


def _check_derived_map(f: RunFile, src: str) -> None:
    """A [map] without area_size takes the scenario's [world] size: refuse at load a map whose grid could not
    be allocated (naming both keys and both files), not when the map is built. A scenario that cannot be read,
    or has no usable size, is left to its own load (which names it)."""
    if f.map is None or f.map.area_size is not None:
        return
    try:
        world = read_toml(Path(f.fleet.scenario), error=ConfigError).get("world")
    except (ConfigError, OSError):
        return
    size = world.get("size") if isinstance(world, dict) else None
    if isinstance(size, bool) or not isinstance(size, (int, float)) or not 0 < size < float("inf"):
        return
    from gcs.mapping.grid import MAX_CELLS

    n = max(1, math.ceil(size / f.map.cell_size - 1e-9))  # GridSpec.n, without building one
    if n * n > MAX_CELLS:
        raise ConfigError(f"{src}: key 'map.cell_size' = {f.map.cell_size:g} with the scenario's key 'world.size' = "
                          f"{size:g} ({f.fleet.scenario}; [map] has no area_size) gives {n} x {n} cells, more than "
                          f"{MAX_CELLS:,}: the map layers could not be allocated")


def _check_standby(f: RunFile, rovers, src: str) -> None:
    """[standby] needs Zenoh rovers (the fence is on the Zenoh vehicle side) and, for now, a formation
    mission without [map] (the map is not handed over yet)."""
    if f.standby is None:
        return
    if f.zenoh is None or not all(isinstance(r.url, ZenohUrl) for r in rovers):
        raise ConfigError(f"{src}: [standby] needs [zenoh] and zenoh:// rovers only (the fencing epoch travels "
                          f"with the Zenoh samples; put other rovers on Zenoh with `gcs bridge`)")
    if f.mission.kind != "formation" or f.map is not None:
        raise ConfigError(f"{src}: [standby] supports [mission] kind = \"formation\" without [map] only (yet)")
    if f.standby.takeover_s * f.fleet.time_factor >= 3.0:
        raise ConfigError(f"{src}: key 'standby.takeover_s' = {f.standby.takeover_s!r} x fleet.time_factor "
                          f"{f.fleet.time_factor!r} must stay below the rovers' 3 s setpoint timeout (fleet clock)")
    inst = f.standby.instance
    if inst is not None and (not inst or any(c.isspace() or c in "/*$?#" for c in inst)):
        raise ConfigError(f"{src}: key 'standby.instance' = {inst!r}: one word without / * $ ? #")


def _signing(f: RunFile, src: str) -> SigningSettings | None:
    """[signing] with its key read (a missing or malformed key file: one line naming it)."""
    from dataclasses import replace

    from fleetbase.signing_key import load_key_file

    if f.signing is None:
        return None
    return replace(f.signing, key=load_key_file(f.signing.key_file, f"{src}: key 'signing.key_file'"))


def _rovers(f: RunFile, src: str) -> tuple[RoverEntry, ...]:
    """[[rovers]] and the expanded [[rover_range]]s, each url parsed, sysid spaces checked."""
    if not (f.rovers or f.rover_range):
        raise ConfigError(f"{src}: need at least one [[rovers]] entry (role, url) or [[rover_range]]")
    tables = list(f.rovers)
    for i, g in enumerate(f.rover_range):
        last = g.first_sysid + g.count - 1
        if not (keys.SYSID_MIN <= g.first_sysid and last <= keys.SYSID_MAX):
            raise ConfigError(f"{src}: [[rover_range[{i}]]] sysids {g.first_sysid}..{last} leave "
                              f"{keys.SYSID_MIN}..{keys.SYSID_MAX}: split the rovers over more Zenoh fleets")
        host = ""
        if g.host is not None:
            try:
                host = f"?host={keys.validate_host(g.host)}"
            except ValueError as exc:
                raise ConfigError(f"{src}: key 'rover_range[{i}].host': {exc}") from None
        tables += [RoverTable(role=f"{g.role_prefix}{g.first_index + k}",
                              url=f"zenoh://{g.fleet}/{g.first_sysid + k}{host}") for k in range(g.count)]
    rovers = []
    for i, r in enumerate(tables):
        sec = f"rovers[{i}]"
        try:
            url = parse_url(r.url)
        except UrlError as exc:
            raise ConfigError(f"{src}: key '{sec}.url': {exc}") from None
        sysid, network = r.sysid, ""
        if isinstance(url, ZenohUrl):
            network = "" if url.fleet == f.fleet.name else url.fleet
            if sysid is not None and sysid != url.sysid:
                raise ConfigError(f"{src}: key '{sec}.sysid' = {sysid} contradicts url {r.url!r}")
            sysid = url.sysid
        elif sysid is None:
            raise ConfigError(f"{src}: missing key '{sec}.sysid' (needed for {r.url!r}; ArduPilot SYSID_THISMAV)")
        try:
            keys.validate_sysid(sysid)
        except ValueError as exc:
            raise ConfigError(f"{src}: key '{sec}.sysid': {exc}") from None
        rovers.append(RoverEntry(r.role, url, sysid, network))
    for what, vals in (("role", [r.role for r in rovers]), ("sysid", [(r.network, r.sysid) for r in rovers]),
                       ("url", [str(r.url) for r in rovers])):
        if len(set(vals)) != len(vals):
            raise ConfigError(f"{src}: two [[rovers]] entries share a {what}: {vals}")
    return tuple(rovers)
