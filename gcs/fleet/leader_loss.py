"""What a formation does when its leader cannot be commanded (issue 11 item 5). Pure, vectorised.

``on_leader_loss`` (fleet config, or ``gcs ctl leader-loss``):

* ``"hold"`` (default): the followers are held (commanded 0 m/s, so they stop at once) and the
  reference point stands still until the leader is commandable again;
* ``"promote"``: the follower best placed takes over the leader's path from its own progress:
  the one with the least along-path gap to the leader's last known position, plus its distance
  from the path (:func:`successor`); the reference point restarts at that follower's projection
  on the path plus ``ref_lead``. The other followers (and the old leader, which joins as a
  follower when it returns) are given the formation's follower slots around the new leader by
  the assignment of least total squared distance (:func:`assign_slots`, the Hungarian method):
  in a V each follower keeps its side, in a column the next one moves up.

:class:`FormationRoles` keeps the role order (``order[k]`` = the fleet slot of the rover in
formation position k; position 0 leads) and the policy; ``FormationMission`` calls
:meth:`FormationRoles.update` every step, before the controller, with the commandable mask.
"""

from __future__ import annotations

import math

import numpy as np

POLICIES = ("hold", "promote")


def successor(path, lead_xy, x, y, candidates) -> int | None:
    """The fleet slot among ``candidates`` (int array) best placed to take over the path: least
    |s_leader - s_i| + |cross-track_i| (world units), s by projection on ``path``; None if none."""
    cand = np.asarray(candidates, dtype=np.intp)
    if cand.size == 0:
        return None
    s_lead = float(path.project(lead_xy[0], lead_xy[1]))
    s = np.atleast_1d(path.project(x[cand], y[cand]))
    d = np.abs(np.atleast_1d(path.cross_track(x[cand], y[cand])))
    return int(cand[int(np.argmin(np.abs(s_lead - s) + d))])


def slot_positions(lead_x: float, lead_y: float, heading_rad: float, offsets_x, offsets_y):
    """World positions (F,) of follower slots (offsets in the leader's body frame, x ahead, y left)."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    ox, oy = np.asarray(offsets_x, dtype=float), np.asarray(offsets_y, dtype=float)
    return lead_x + ox * c - oy * s, lead_y + ox * s + oy * c


def assign_slots(px, py, sx, sy) -> np.ndarray:
    """Rover k (positions px, py (K,)) -> slot index (K,) among slots (sx, sy) (F,), F >= K, each slot
    used once, least total squared distance."""
    from scipy.optimize import linear_sum_assignment

    px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
    cost = (px[:, None] - np.asarray(sx)[None, :]) ** 2 + (py[:, None] - np.asarray(sy)[None, :]) ** 2
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(len(px), dtype=np.intp)
    out[rows] = cols
    return out


class FormationRoles:
    """Role order of one formation of ``n`` rovers and its leader-loss policy."""

    def __init__(self, n: int, offsets_x, offsets_y, policy: str = "hold") -> None:
        self.n = int(n)
        self.offsets_x = np.asarray(offsets_x, dtype=float)
        self.offsets_y = np.asarray(offsets_y, dtype=float)
        self.order = np.arange(self.n)
        self.policy = check_policy(policy)
        self.state = "ok"          # "ok" | "holding" (leader lost, followers held) | "promoted"
        self.promotions: list[tuple[float, int, int]] = []  # (mission t_s, old leader slot, new leader slot)

    @property
    def leader(self) -> int:
        return int(self.order[0])

    def update(self, t_s: float, path, x, y, th, commandable) -> tuple[bool, bool]:
        """Check the leader; promote under "promote". Returns (roles changed, hold the formation)."""
        lead = self.leader
        if commandable[lead]:
            if self.state == "holding":
                self.state = "promoted" if self.promotions else "ok"
            return False, False
        followers = self.order[1:]
        cand = followers[np.asarray(commandable, dtype=bool)[followers]]
        new = successor(path, (x[lead], y[lead]), x, y, cand) if self.policy == "promote" else None
        if new is None:
            self.state = "holding"
            return False, True
        rest = np.r_[followers[followers != new], lead].astype(np.intp)
        s_new = float(path.project(x[new], y[new]))
        sx, sy = slot_positions(float(x[new]), float(y[new]), float(np.atleast_1d(path.heading(s_new))[0]),
                                self.offsets_x[1:], self.offsets_y[1:])
        live = rest[:-1]  # the old leader (last) takes the slot left over
        slot_of = np.empty(len(rest), dtype=np.intp)
        if len(live):
            slot_of[:-1] = assign_slots(x[live], y[live], sx, sy)
        slot_of[-1] = np.setdiff1d(np.arange(len(rest)), slot_of[:-1])[0]
        order = np.empty(self.n, dtype=np.intp)
        order[0] = new
        order[1 + slot_of] = rest
        self.order = order
        self.state = "promoted"
        self.promotions.append((float(t_s), lead, new))
        return True, False

    def status(self, names) -> dict:
        return {"on_leader_loss": self.policy, "leader": names[self.leader], "state": self.state,
                "order": [names[k] for k in self.order.tolist()], "promotions": len(self.promotions)}


def check_policy(policy: str) -> str:
    if policy not in POLICIES:
        raise ValueError(f"on_leader_loss must be one of {list(POLICIES)}, got {policy!r}")
    return policy
