"""The formation part of fleet status (``status["formation"]``): what a watcher needs to draw each
follower's slot and plot its formation error, without knowing the scenario. Pure, vectorised.

    {"leader": 0,                        fleet slot of the rover that leads now (role order)
     "order": [0, 1, 2],                 fleet slot of the rover in formation position k
     "offsets": [[0, -5, -5], [0, -6, 6]],   slot offsets (x ahead, y left; world units) per position
     "error": [null, 0.42, 0.37],        per fleet slot: distance to its slot (world units); null for the
                                         leader and for a rover without a pose (or no leader pose)
     "path": [[x...], [y...]]}           the reference path near the leader (49 points), or absent

The slot of the rover in position k is the leader's pose plus ``offsets[:, k]`` rotated by the
leader's heading (as gcs.metrics.formation_distance measures it). ``None`` when the mission is not
a formation (exploration keeps its own formation inside its mission).
"""

from __future__ import annotations

import numpy as np

PATH_POINTS = 49


def formation_status(fleet) -> dict | None:
    mission = fleet.mission
    f = getattr(getattr(mission, "controller", None), "formation", None)
    if f is None or getattr(mission, "kind", None) != "formation":
        return None
    roles = getattr(mission, "roles", None)
    order = np.arange(fleet.n) if roles is None else np.asarray(roles.order)
    ox, oy = np.asarray(f.offsets_x, dtype=float), np.asarray(f.offsets_y, dtype=float)
    if len(ox) != fleet.n or len(order) != fleet.n:
        return None
    lead = int(order[0])
    err = np.full(fleet.n, np.nan)
    if fleet.have_pose[lead]:
        c, s = np.cos(fleet.th[lead]), np.sin(fleet.th[lead])
        sx = fleet.x[lead] + c * ox - s * oy   # per formation position
        sy = fleet.y[lead] + s * ox + c * oy
        e = np.hypot(fleet.x[order] - sx, fleet.y[order] - sy)
        err[order] = np.where(fleet.have_pose[order], e, np.nan)
        err[lead] = np.nan
    st = {"leader": lead, "order": order.tolist(),
          "offsets": [np.round(ox, 3).tolist(), np.round(oy, 3).tolist()],
          "error": [None if not np.isfinite(v) else v for v in np.round(err, 3).tolist()]}
    path = _path_near(mission, fleet, lead, ox, oy)
    if path is not None:
        st["path"] = path
    return st


def _path_near(mission, fleet, lead: int, ox, oy):
    """The path in a window around the leader's projection, the window's centre on a coarse grid so
    the polyline changes only every quarter window (a watcher redraws it rarely)."""
    path = getattr(mission, "path", None)
    if path is None or not fleet.have_pose[lead]:
        return None
    half = max(10.0 * float(np.max(np.hypot(ox, oy), initial=1.0)), 60.0 * float(getattr(mission, "v_d", 1.0)))
    s_lead = float(np.asarray(path.project(fleet.x[lead], fleet.y[lead])))
    centre = round(s_lead / (half / 2)) * (half / 2)
    s = np.linspace(max(centre - half, 0.0), centre + 2 * half, PATH_POINTS)
    px, py = path.point(s)
    return [np.round(np.atleast_1d(px), 2).tolist(), np.round(np.atleast_1d(py), 2).tolist()]
