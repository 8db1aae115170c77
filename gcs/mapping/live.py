"""The map a running ground station keeps: sensor events in, MAPWIRE deltas out (pure, no I/O, no clock).

:class:`LiveMap` wraps an :class:`OccupancyMap`: :meth:`LiveMap.apply` folds one
decoded sensor event (``protocols.codec.ObstacleDistance`` /
``MineDetectorScan``) into the map with the sending rover's pose, through
:func:`gcs.mapping.mavlink_adapter.apply_sensor_event`, and queues the matching
MAPWIRE delta (one per non-empty :class:`CellChanges`, seq = the map's seq right
after the update). The I/O shell (``gcs.io.mapservice``) decides when to make the
queue durable (save) and then visible (publish): :meth:`take_pending` hands the
queue over and empties it.

Events whose sysid is not the one expected on the link they came from are
rejected as ``R_FOREIGN_SYSID`` (the fleet ignores them too).
"""

from __future__ import annotations

from gcs.mapping.mavlink_adapter import AdapterLimits, Pose, apply_sensor_event
from gcs.mapping.occupancy import OccupancyMap
from protocols import mapwire as mw
from protocols.codec import MineDetectorScan, ObstacleDistance

__all__ = ["LiveMap", "SENSOR_EVENT_TYPES", "R_FOREIGN_SYSID"]

SENSOR_EVENT_TYPES = frozenset({ObstacleDistance, MineDetectorScan})
R_FOREIGN_SYSID = "foreign_sysid"


class LiveMap:
    def __init__(self, omap: OccupancyMap, *, metres_per_unit: float = 1.0,
                 limits: AdapterLimits | None = None) -> None:
        self.map = omap
        self.metres_per_unit = float(metres_per_unit)
        self.limits = limits or AdapterLimits()
        self._pending: list[bytes] = []
        self.reports = 0

    def apply(self, ev, expected_sysid: int, pose: Pose | None) -> int:
        """Fold one sensor event from a link whose rover is ``expected_sysid`` (pose None: unknown yet).

        Returns the number of cells changed (0 for a non-sensor event)."""
        if ev.__class__ not in SENSOR_EVENT_TYPES:
            return 0
        self.reports += 1
        if ev.sysid != expected_sysid:
            self.map.rejected[R_FOREIGN_SYSID] += 1
            return 0
        poses = {} if pose is None else {ev.sysid: pose}
        ch = apply_sensor_event(self.map, ev, poses, metres_per_unit=self.metres_per_unit, limits=self.limits)
        if ch is None or len(ch) == 0:
            return 0
        self._pending.append(mw.encode_delta(self.map.seq, self.map.grid.shape, ch.rows, ch.cols, ch.values))
        return len(ch)

    @property
    def pending(self) -> int:
        return len(self._pending)

    def take_pending(self) -> list[bytes]:
        out, self._pending = self._pending, []
        return out

    def snapshot(self) -> bytes:
        g, m = self.map.grid, self.map
        return mw.encode_snapshot(m.seq, g.cell_size_m, g.origin_x_m, g.origin_y_m, m.rock, m.mine, m.swept)

    def status(self) -> dict:
        m = self.map
        return {"seq": m.seq, "reports": self.reports, "rock_cells": int(m.rock.sum()),
                "mine_cells": int(m.mine.sum()), "swept_cells": int(m.swept.sum()),
                "rejected": dict(m.rejected), "ignored": dict(m.ignored)}
