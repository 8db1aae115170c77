"""Error criteria, scenario sets and the batched fitness of the GA (pure, no I/O).

Criterion J of one gain set on one scenario (to be minimised):

    J = W_LEADER * C(e_ct) + W_FOLLOWERS * mean_i C(d_i)

where C is IAE, ISE, ITAE or ITSE (:func:`gcs.metrics.integrals`) over the run,
e_ct the leader's cross-track error to the desired path and d_i the distance
of follower i to its slot (:func:`gcs.metrics.formation_distance`, eq. 8).
Both errors are in world units, so one unit of leader cross-track error counts
as much as one unit of formation error (W_LEADER = W_FOLLOWERS = 1). The
fitness of a gain set over a scenario set is the mean of J over the
scenarios; pygad maximises, so the GA's fitness is -J.

Batching: B = S x P formations (S scenarios x P gain sets) are simulated in
ONE :func:`gcs.lab.closedloop.run` call. Row r = s * P + p carries scenario s's
start poses and path and gain set p. Scenarios with different paths (the
straight paper line and the arc) share a run through :class:`RowPaths`, which
dispatches every path query to the path of each row. All scenarios of a set
must have the same robots (offsets), speed, time step and vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gcs.lab.closedloop import run
from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import GAIN_BOUNDS, GAIN_NAMES, Gains
from gcs.metrics import formation_distance, integrals
from gcs.scenario import Scenario

CRITERIA = ("iae", "ise", "itae", "itse")
W_LEADER = 1.0
W_FOLLOWERS = 1.0


@dataclass(frozen=True)
class Case:
    """One training or evaluation run: a scenario with explicit start poses (R,) each."""

    label: str
    scenario: Scenario
    start: tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class CaseSet:
    cases: tuple[Case, ...]
    duration_s: float

    def __post_init__(self):
        if not self.cases:
            raise ValueError("a case set needs at least one case")
        a = self.cases[0].scenario
        for c in self.cases[1:]:
            s = c.scenario
            if (s.dt_s, s.v_d, s.actuator, s.ref_lead) != (a.dt_s, a.v_d, a.actuator, a.ref_lead) or not (
                np.array_equal(s.formation().offsets_x, a.formation().offsets_x)
                and np.array_equal(s.formation().offsets_y, a.formation().offsets_y)
            ):
                raise ValueError(f"case {c.label!r}: scenarios of one set must share robots, v_d, dt and vehicle")


class RowPaths:
    """The paths of a batch, one per row, behind the path interface the harness uses.

    ``paths`` are the distinct path objects, ``rows`` the index into ``paths``
    of every row (B,). Queries with arrays whose last axis is B are answered by
    each row's own path."""

    def __init__(self, paths, rows):
        self.paths = tuple(paths)
        self.rows = np.asarray(rows, dtype=np.intp)
        self._groups = [np.flatnonzero(self.rows == k) for k in range(len(self.paths))]
        self._single = len(self.paths) == 1

    def _map(self, fn, *args, n_out=1):
        if self._single:
            return getattr(self.paths[0], fn)(*args)
        args = [np.broadcast_to(np.asarray(a, dtype=float), np.shape(args[0])) for a in args]
        outs = [np.empty(np.shape(args[0])) for _ in range(n_out)]
        for path, idx in zip(self.paths, self._groups):
            res = getattr(path, fn)(*(a[..., idx] for a in args))
            res = res if n_out > 1 else (res,)
            for o, r in zip(outs, res):
                o[..., idx] = r
        return tuple(outs) if n_out > 1 else outs[0]

    def point(self, s):
        return self._map("point", s, n_out=2)

    def curvature(self, s):
        return self._map("curvature", s)

    def heading(self, s):
        return self._map("heading", s)

    def project(self, x, y):
        return self._map("project", x, y)

    def cross_track(self, x, y):
        return self._map("cross_track", x, y)


def gains_matrix(solutions) -> Gains:
    """(P, 10) gene rows -> Gains of (P,) arrays (GAIN_NAMES order)."""
    sol = np.atleast_2d(np.asarray(solutions, dtype=float))
    if sol.shape[1] != len(GAIN_NAMES):
        raise ValueError(f"expected {len(GAIN_NAMES)} genes per solution, got {sol.shape[1]}")
    return Gains.from_vector(sol)


def batch_scenario(cases: CaseSet, p: int):
    """The scenario the batched run uses (per-row paths) and the start poses (B, R)."""
    paths, rows = [], []
    for c in cases.cases:
        k = next((i for i, q in enumerate(paths) if q == c.scenario.path), None)
        if k is None:
            paths.append(c.scenario.path)
            k = len(paths) - 1
        rows += [k] * p
    sc = replace(cases.cases[0].scenario, path=RowPaths(paths, rows))
    start = tuple(np.repeat(np.stack([c.start[i] for c in cases.cases]), p, axis=0) for i in range(3))
    return sc, start


def _gain_rows(gains: Gains) -> np.ndarray:
    return np.stack([np.atleast_1d(np.asarray(getattr(gains, k), float)) for k in GAIN_NAMES], axis=1)


def simulate_cases(cases: CaseSet, gains: Gains, surface: bool = True, controller=None):
    """Simulate every case with every gain set (gains: (P,) arrays or floats) in one batch:
    one :func:`gcs.lab.closedloop.run` of a FuzzyFormationController (``controller`` is
    reused as a template if given, so its surface tables are not rebuilt).
    Returns (traj, scenario, P): B = S*P rows (row = s*P + p)."""
    vec = _gain_rows(gains)
    p = vec.shape[0]
    rows_g = np.tile(vec, (len(cases.cases), 1))
    sc, start = batch_scenario(cases, p)
    rowg = Gains.from_vector(rows_g)
    if controller is None:
        controller = FuzzyFormationController(sc.formation(), rowg, surface=surface)
    else:
        controller = _with_gains(controller, rowg)
    traj = run(sc, controller, start=start, duration_s=cases.duration_s, record=True)
    return traj, sc, p


def _with_gains(controller, gains):
    """A copy of a FuzzyFormationController with other gains (its engines/tables are reused;
    the gains are sliced to columns once, when set)."""
    import copy

    c = copy.copy(controller)
    c.gains = gains
    return c


def criteria_from_traj(traj, sc, criterion: str) -> dict[str, np.ndarray]:
    """Per row (B,): J, leader part, follower part, formation RMS (second half)."""
    check_criterion(criterion)
    ct = sc.path.cross_track(traj.x[:, :, 0], traj.y[:, :, 0])  # (T, B)
    dist = formation_distance(traj, sc.formation())[:, :, 1:]  # (T, B, F)
    lead = integrals(traj.t, ct)[criterion]
    foll = integrals(traj.t, dist)[criterion].mean(axis=-1)
    half = len(traj.t) // 2
    rms = np.sqrt(np.mean(dist[half:] ** 2, axis=0)).mean(axis=-1)
    return {"J": W_LEADER * lead + W_FOLLOWERS * foll, "leader": lead, "followers": foll, "formation_rms": rms}


def check_criterion(criterion: str) -> None:
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r} (choose from {', '.join(CRITERIA)})")


def batch_objective(cases: CaseSet, solutions, criterion: str, surface: bool = True, controller=None) -> np.ndarray:
    """Mean criterion J over the cases for each solution row: (P,). Lower is better."""
    traj, sc, p = simulate_cases(cases, gains_matrix(solutions), surface, controller)
    j = criteria_from_traj(traj, sc, criterion)["J"].reshape(len(cases.cases), p)
    j = np.where(np.isfinite(j), j, np.inf)
    return j.mean(axis=0)


def plain_objective(cases: CaseSet, gains: Gains, criterion: str, surface: bool = True, template=None) -> float:
    """The same J, computed the plain way: one solution and one case per
    gcs.lab.closedloop.run (``template``: a FuzzyFormationController whose tables are reused)."""
    vals = []
    for c in cases.cases:
        if template is None:
            ctrl = FuzzyFormationController(c.scenario.formation(), gains, surface=surface)
        else:
            ctrl = _with_gains(template, gains)
        traj = run(c.scenario, ctrl, start=tuple(a[None, :] for a in c.start), duration_s=cases.duration_s)
        vals.append(float(criteria_from_traj(traj, c.scenario, criterion)["J"][0]))
    return float(np.mean(vals))


# ---------------------------------------------------------------- scenario sets


def jittered_start(sc: Scenario, rng: np.random.Generator, slot_radius: float, leader_offset: float,
                   heading_deg: float):
    """Start poses near the formation: the leader up to ``leader_offset`` off the
    path at its start point, each follower within ``slot_radius`` of its slot,
    headings within +-heading_deg of the path direction."""
    x0, y0, _ = sc.robots[0].start
    s0 = float(sc.path.project(x0, y0))
    px, py = (float(v) for v in sc.path.point(s0))
    hd = float(sc.path.heading(s0))
    side = rng.uniform(-leader_offset, leader_offset)
    lx, ly = px - side * math.sin(hd), py + side * math.cos(hd)
    lth = hd + math.radians(rng.uniform(-heading_deg, heading_deg))
    f = sc.formation()
    xs, ys, ths = [lx], [ly], [lth]
    for dx, dy in zip(f.offsets_x[1:], f.offsets_y[1:]):
        r = slot_radius * math.sqrt(rng.uniform(0.0, 1.0))
        a = rng.uniform(-math.pi, math.pi)
        sx = lx + dx * math.cos(lth) - dy * math.sin(lth)
        sy = ly + dx * math.sin(lth) + dy * math.cos(lth)
        xs.append(sx + r * math.cos(a))
        ys.append(sy + r * math.sin(a))
        ths.append(hd + math.radians(rng.uniform(-heading_deg, heading_deg)))
    return np.array(xs), np.array(ys), np.array(ths)


def case_set(scenarios: dict[str, Scenario], seed: int, n_jitter: int, duration_s: float,
             include_file_starts: bool = True, slot_radius: float = 140.0, leader_offset: float = 150.0,
             heading_deg: float = 30.0) -> CaseSet:
    """The scenarios' own start poses (optional) plus ``n_jitter`` seeded
    jittered starts per scenario (numpy Generator from ``seed``)."""
    rng = np.random.default_rng(seed)
    cases = []
    for name, sc in scenarios.items():
        if include_file_starts:
            cases.append(Case(f"{name}", sc, sc.start_poses()))
        for j in range(n_jitter):
            cases.append(Case(f"{name}#{seed}.{j}", sc,
                              jittered_start(sc, rng, slot_radius, leader_offset, heading_deg)))
    return CaseSet(tuple(cases), duration_s)


def bounds_arrays():
    lo = np.array([GAIN_BOUNDS[k][0] for k in GAIN_NAMES])
    hi = np.array([GAIN_BOUNDS[k][1] for k in GAIN_NAMES])
    return lo, hi
