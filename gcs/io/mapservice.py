"""The map inside `gcs run`, its I/O half: load the saved state, save it, publish MAPWIRE on Zenoh.

The pure half is gcs.mapping.live.LiveMap, owned by the station (gcs.station):
sensor events reach it there, paired with the rover's pose when they arrived,
and avoidance from it is a stage of the tick (gcs.station.MapAvoidance). Owned
by the service loop thread (gcs.io.service); two calls from it:

* :meth:`MapService.poll` once per tick (wall clock ``now_mono``): when deltas are
  pending and ``save_every_s`` has passed (or a snapshot query waits) the state is
  saved atomically **first**, then the deltas are published, so a SIGKILL never
  loses a cell anyone has seen; snapshot queries are answered only with nothing
  pending (the snapshot never shows unsaved cells); rover positions every
  ``rovers_every_s``;
* :meth:`MapService.close` at shutdown: a last save + publish, then the session.

Reload: with ``[map] state`` set and the file present, the saved map is loaded
(unless ``fresh``) and must have the configured grid, else ConfigError.
The publisher is gcs.io.mapzenoh.MapPublisher (its own peer session, connected to
the [zenoh] endpoints).
"""

from __future__ import annotations

import logging
import math
import os
import time
from pathlib import Path

from gcs.mapping import GridSpec, MapParams, OccupancyMap
from gcs.mapping.live import LiveMap
from gcs.mapping.mavlink_adapter import AdapterLimits

from .config import ConfigError, RunConfig

log = logging.getLogger("gcs.io.mapservice")


def map_grid(cfg: RunConfig, scenario) -> GridSpec:
    m = cfg.map
    size = m.area_size
    if size is None:
        size = (scenario.world or {}).get("size")
        if not isinstance(size, (int, float)) or isinstance(size, bool):
            raise ConfigError(f"{cfg.source}: [map] needs area_size (the scenario {scenario.source} "
                              f"has no [world] size)")
    try:
        return GridSpec(float(size), m.cell_size, m.origin_x, m.origin_y)
    except ValueError as exc:
        raise ConfigError(f"{cfg.source}: [map]: {exc}") from None


def move_aside(path: Path, cfg: RunConfig) -> Path:
    """``gcs run --fresh-map``: rename the saved state to ``<name>.bad-<UTC time>`` (it does not load)
    or ``<name>.old-<UTC time>`` (it does); never deleted."""
    from gcs.mapping.store import MapStoreError, load_map

    try:
        load_map(path)
        tag = "old"
    except MapStoreError:
        tag = "bad"
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    target = path.with_name(f"{path.name}.{tag}-{stamp}")
    k = 1
    while target.exists():
        target = path.with_name(f"{path.name}.{tag}-{stamp}-{k}")
        k += 1
    try:
        os.rename(path, target)
    except OSError as exc:
        raise ConfigError(f"{path}: --fresh-map cannot move the old map state aside ({exc.strerror or exc}); "
                          f"make {path.parent} writable ({cfg.source} [map] state)") from None
    return target


class MapService:
    """``guard`` (gcs.io.guard.Guard): the fault boundary saving, publishing and queries run behind
    (parts ``map.save``, ``map.publish``, ``map.queries``, ``map.rovers``); one of its own if None."""

    def __init__(self, cfg: RunConfig, scenario, fleet, guard=None) -> None:
        from .guard import Guard

        m = cfg.map
        self.cfg, self.settings, self.fleet = cfg, m, fleet
        self.guard = guard if guard is not None else Guard()
        grid = map_grid(cfg, scenario)
        omap = self._load(grid, MapParams(hit_threshold=m.hit_threshold))
        self.live = LiveMap(omap, metres_per_unit=cfg.metres_per_unit,
                            limits=AdapterLimits(m.max_range_m, m.max_detector_radius_m))
        self._names = [s.name for s in fleet.slots]
        self.pub = None
        self.saves = 0
        self.save_failures = 0
        self.save_ms_max = 0.0
        self._last_save = -math.inf
        self._unsaved = False  # the in-memory map has changes no save holds (saving paused)
        self._next_rovers = 0.0
        if m.state is not None:
            try:
                self._save()              # the file exists from the start (and a fresh map replaces an old one)
            except OSError as exc:
                raise ConfigError(f"{m.state}: cannot write the map state ({exc.strerror or exc}); make "
                                  f"{m.state.parent} writable, or remove [map] state from {cfg.source}") from None
        if m.publish:
            from .mapzenoh import MapPublisher

            z = cfg.zenoh
            from .config import zenoh_security

            self.pub = MapPublisher(cfg.fleet, connect=z.connect or z.listen, security=zenoh_security(cfg),
                                    queries_max=cfg.limits.map_queries_max)
        log.info("map: %d x %d cells of %g units, origin (%g, %g); state %s; publish %s", grid.n, grid.n,
                 grid.cell_size_m, grid.origin_x_m, grid.origin_y_m, m.state or "(not persisted)",
                 f"fleet/{cfg.fleet}/map" if self.pub else "off")

    def _load(self, grid: GridSpec, params: MapParams) -> OccupancyMap:
        """The saved map (validated), or a new one: with ``fresh`` an existing file is moved aside."""
        from gcs.mapping.store import MapStoreError, load_map

        m, cfg = self.settings, self.cfg
        if m.state is None or not m.state.exists():
            return OccupancyMap(grid, params)
        if m.fresh:
            moved = move_aside(m.state, cfg)
            log.warning("map: --fresh-map: moved %s aside to %s; starting a new map", m.state, moved.name)
            return OccupancyMap(grid, params)
        try:
            omap = load_map(m.state, params)
        except MapStoreError as exc:
            raise ConfigError(f"{exc} (gcs run --fresh-map moves it aside and starts a new map)") from None
        if omap.grid != grid:
            raise ConfigError(f"{m.state}: saved map grid {omap.grid} does not match [map] of {cfg.source} "
                              f"({grid}); gcs run --fresh-map moves it aside and starts a new map")
        log.info("map: reloaded %s at seq %d (%d rock, %d mine cells)", m.state, omap.seq,
                 int(omap.rock.sum()), int(omap.mine.sum()))
        return omap

    @property
    def map(self) -> OccupancyMap:
        return self.live.map

    def _save(self) -> None:
        if self.settings.state is None:
            return
        from gcs.mapping.store import save_map

        c0 = time.perf_counter()
        save_map(self.settings.state, self.map)
        self.save_ms_max = max(self.save_ms_max, (time.perf_counter() - c0) * 1e3)
        self.saves += 1

    def flush(self, now_mono: float) -> None:
        """Durable first (save), then visible (publish). While saving fails (disk full, read-only)
        the map stays live: kept in memory and published, not durable (an alarm says so); the next
        save that works holds everything again."""
        deltas = self.live.take_pending()
        if deltas and self.settings.state is not None:
            self._unsaved = True
        self._try_save(now_mono)
        if self.pub is not None:
            self.guard.call("map.publish", self._publish, deltas)

    def _try_save(self, now_mono: float) -> None:
        if self.settings.state is None or not self._unsaved or not self.guard.ready("map.save"):
            return
        self._last_save = now_mono
        try:
            self._save()
        except Exception as exc:  # noqa: BLE001 - the boundary (OSError: ENOSPC / EROFS above all)
            self.save_failures += 1
            self.guard.failed("map.save", exc)
            return
        self._unsaved = False
        self.guard.recovered("map.save")

    def _publish(self, deltas) -> None:
        for d in deltas:
            self.pub.publish_delta(d)

    def poll(self, now_mono: float, fleet_time_s: float) -> None:
        pub, guard = self.pub, self.guard
        want_query = pub is not None and guard.call("map.queries", pub.has_queries, default=False)
        if self.live.pending and (now_mono - self._last_save >= self.settings.save_every_s or want_query):
            self.flush(now_mono)
        elif self._unsaved and now_mono - self._last_save >= self.settings.save_every_s:
            self._try_save(now_mono)  # saving paused: retried (with the guard's backoff) without new cells
        if pub is None:
            return
        if want_query and not self.live.pending:
            guard.call("map.queries", pub.serve_queries, self.live.snapshot)
        if now_mono >= self._next_rovers:
            self._next_rovers = now_mono + self.settings.rovers_every_s
            f = self.fleet
            guard.call("map.rovers", pub.publish_rovers, fleet_time_s, self._names, f.x, f.y, f.th)

    def status(self) -> dict:
        """The live map's status and the I/O counters."""
        return self.live.status() | self.io_status()

    def io_status(self) -> dict:
        """Saves and publications (the station reports the map itself)."""
        st = {"saves": self.saves, "save_ms_max": round(self.save_ms_max, 2), "save_failures": self.save_failures,
              "saving": "paused" if self.guard.failing("map.save") else "ok", "unsaved": self._unsaved}
        if self.pub is not None:
            st["deltas_published"] = self.pub.deltas_published
            st["snapshots_served"] = self.pub.snapshots_served
            st["queries_dropped"] = getattr(self.pub, "queries_dropped", 0)
        return st

    def close(self) -> None:
        try:
            if self.live.pending or self._unsaved:
                self.guard.retry_now("map.save")  # at shutdown: one more save attempt, whatever the backoff
                self.flush(time.monotonic())
            log.info("map: seq %d, %d rock / %d mine / %d swept cells; %d reports, rejected %s; %d saves "
                     "(max %.1f ms); %d deltas published", self.map.seq, int(self.map.rock.sum()),
                     int(self.map.mine.sum()), int(self.map.swept.sum()), self.live.reports,
                     dict(self.map.rejected), self.saves, self.save_ms_max,
                     0 if self.pub is None else self.pub.deltas_published)
            if self._unsaved:
                log.error("map: the last changes are NOT saved (%s): the in-memory map ends with this run; %s "
                          "holds the last good state", self.guard.alarms() or "saving failed", self.settings.state)
        finally:
            if self.pub is not None:
                self.pub.close()
