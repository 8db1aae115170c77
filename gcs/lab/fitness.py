"""Error criteria, scenario sets and the batched fitness of the GA (pure, no I/O).

Criterion J of one gain set on one scenario (to be minimised):

    J = W_LEADER * C(e_ct) + W_FOLLOWERS * mean_i C(d_i)

where C is IAE, ISE, ITAE or ITSE (:func:`gcs.metrics.integrals`) over the run,
e_ct the leader's cross-track error to the desired path and d_i the distance
of follower i to its slot (:func:`slot_distance`, eq. 8).
Both errors are in world units, so one unit of leader cross-track error counts
as much as one unit of formation error (W_LEADER = W_FOLLOWERS = 1). The
fitness of a gain set over a scenario set is the mean of J over the
scenarios; pygad maximises, so the GA's fitness is -J.

Batching: B = S x P formations (S scenarios x P gain sets) are simulated in
ONE :func:`gcs.lab.closedloop.run` call. Row r = s * P + p carries scenario s's
start poses, path, speed and formation and gain set p. Scenarios with different
paths (lines, arcs of either direction) share a run through :class:`RowPaths`,
which dispatches every path query to the path of each row; different speeds
and formations (shapes, 3 to 7 robots) through :class:`BatchScenario`: v_d and
the slot offsets per row, smaller formations padded to the largest one with
copies of their last follower (same slot, same start: an exact duplicate that
the criteria leave out). All scenarios of a set must share the time step and
the vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gcs.lab.closedloop import approach_applies, memo_start_references, run
from gcs.control.formation import Formation, FuzzyFormationController
from gcs.control.gains import GAIN_BOUNDS, GAIN_NAMES, Gains
from gcs.metrics import integral, slot_positions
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
    """``moving_start``: every robot starts at the speed its slot needs (else at rest)."""

    cases: tuple[Case, ...]
    duration_s: float
    moving_start: bool = False

    def __post_init__(self):
        if not self.cases:
            raise ValueError("a case set needs at least one case")
        a = self.cases[0].scenario
        for c in self.cases[1:]:
            s = c.scenario
            if (s.dt_s, s.actuator) != (a.dt_s, a.actuator):
                raise ValueError(f"case {c.label!r}: scenarios of one set must share dt and vehicle")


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


@dataclass(frozen=True)
class BatchScenario:
    """What :func:`gcs.lab.closedloop.run` reads of a Scenario, for a batch of B rows:
    per-row paths (:class:`RowPaths`), speeds v_d (B,), ref_lead (B,) and padded
    slot offsets (B, R); ``real`` (B, R) marks the robots that are not padding."""

    dt_s: float
    duration_s: float
    v_d: np.ndarray
    ref_lead: np.ndarray
    path: RowPaths
    actuator: object
    offsets_x: np.ndarray
    offsets_y: np.ndarray
    real: np.ndarray
    names: tuple[str, ...]
    plant: str = "unicycle"            # one plant for the whole batch (sim/plant.py), as the cases' scenarios
    plant_metres_per_unit: float = 1.0
    speed_plan: None = None            # the batch runs every row at its constant v_d (no per-row speed plan)
    slot_frame: bool = False           # as the cases' scenarios (gcs.control.slot_frame)
    leader_sweep: float | None = None  # as the cases' scenarios (gcs.control.leader_sweep)
    motion_frame: bool = False         # as the cases' scenarios (gcs.control.motion_frame)
    approach: bool = False             # as the cases' scenarios (gcs.control.approach, in the harness)

    def formation(self) -> Formation:
        return Formation(self.offsets_x, self.offsets_y, self.v_d[:, None], self.actuator,
                         slot_frame=self.slot_frame, leader_sweep=self.leader_sweep,
                         motion_frame=self.motion_frame)


def _pad(a: np.ndarray, r: int) -> np.ndarray:
    """(R0,) -> (r,): the last entry repeated (a padded follower duplicates the last one)."""
    return np.concatenate([a, np.repeat(a[-1:], r - len(a))])


def batch_scenario(cases: CaseSet, p: int):
    """The scenario the batched run uses (per-row paths, speeds, formations) and the start poses (B, R)."""
    paths, rows = [], []
    for c in cases.cases:
        k = next((i for i, q in enumerate(paths) if q == c.scenario.path), None)
        if k is None:
            paths.append(c.scenario.path)
            k = len(paths) - 1
        rows += [k] * p
    r = max(len(c.scenario.robots) for c in cases.cases)

    def per_row(values):
        return np.repeat(np.stack(values), p, axis=0)

    fs = [c.scenario.formation() for c in cases.cases]
    first = cases.cases[0].scenario
    names = max((tuple(c.scenario.names) for c in cases.cases), key=len)
    sc = BatchScenario(
        dt_s=first.dt_s, duration_s=cases.duration_s, v_d=per_row([c.scenario.v_d for c in cases.cases]),
        ref_lead=per_row([c.scenario.ref_lead for c in cases.cases]), path=RowPaths(paths, rows),
        actuator=first.actuator, offsets_x=per_row([_pad(f.offsets_x, r) for f in fs]),
        offsets_y=per_row([_pad(f.offsets_y, r) for f in fs]),
        real=per_row([np.arange(r) < len(f.offsets_x) for f in fs]), names=names,
        slot_frame=_batch_slot_frame(cases, fs), leader_sweep=_batch_one(fs, 'leader_sweep'),
        motion_frame=_batch_one(fs, 'motion_frame'), approach=_batch_one([c.scenario for c in cases.cases], 'approach'),
        **_batch_plant(cases))
    start = tuple(per_row([_pad(c.start[i], r) for c in cases.cases]) for i in range(3))
    return sc, start


def _batch_slot_frame(cases: CaseSet, formations) -> bool:
    """The cases' one slot-frame setting (gcs.control.slot_frame): a batch runs one follower law."""
    modes = {f.slot_frame for f in formations}
    if len(modes) != 1:
        raise ValueError(f"a case set mixes slot_frame settings ({cases.cases[0].label!r} ...): batch them separately")
    return modes.pop()


def _batch_one(formations, key: str):
    """The cases' one setting ``key`` of their formations (a batch runs one control law)."""
    modes = {getattr(f, key) for f in formations}
    if len(modes) != 1:
        raise ValueError(f"a case set mixes {key} settings {sorted(modes, key=str)}: batch them separately")
    return modes.pop()


def _batch_plant(cases: CaseSet) -> dict:
    """The cases' one plant (a batch steps every row through the same plant model)."""
    plants = {(c.scenario.plant, c.scenario.plant_metres_per_unit) for c in cases.cases}
    if len(plants) != 1:
        raise ValueError(f"a case set mixes plants {sorted(plants)}: batch them separately")
    (plant, mpu), = plants
    return dict(plant=plant, plant_metres_per_unit=mpu)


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
        controller.formation = sc.formation()
    v0 = start_speeds(sc, start) if cases.moving_start else None
    traj = run(sc, controller, start=start, duration_s=cases.duration_s, record=True, v0=v0,
               plan=case_plan(cases, p))
    return traj, sc, p


def case_plan(cases: CaseSet, p: int):
    """The start plan of :func:`simulate_cases`'s batch (gcs.lab.closedloop.run's ``plan``): planned on one row
    per case (gcs.lab.closedloop.memo_start_references, kept there for the next generation whatever its P), each
    case's row then repeated for its P gain sets. Planning depends on neither gains nor controller, and each
    row's on that row alone, so the batch gets the plan it would make itself, bit for bit. None: run plans none."""
    sc1, (x, y, th) = batch_scenario(cases, 1)
    if not approach_applies(sc1, x.shape[1]):
        return None
    n = int(round(cases.duration_s / sc1.dt_s))
    s0 = sc1.path.project(x[:, 0], y[:, 0]) + sc1.ref_lead
    refs, need = memo_start_references(sc1, x[:, 0], y[:, 0], th[:, 0], s0, n)
    return tuple(None if a is None else np.repeat(a, p, axis=-1) for a in refs), np.repeat(need, p)


def start_speeds(sc, start) -> np.ndarray:
    """(B, R) speeds of the slots at the start: the leader v_d, follower slot (Dx, Dy) of a leader
    turning at omega = v_d * curvature: hypot(v_d - omega Dy, omega Dx)."""
    s0 = sc.path.project(start[0][:, 0], start[1][:, 0])
    v = np.broadcast_to(np.asarray(sc.v_d, float), s0.shape)[:, None]
    w = v * sc.path.curvature(s0)[:, None]
    f = sc.formation()
    ox, oy = np.atleast_2d(f.offsets_x), np.atleast_2d(f.offsets_y)
    return np.hypot(v - w * oy, w * ox)


def _with_gains(controller, gains):
    """A copy of a FuzzyFormationController with other gains (its engines/tables are reused;
    the gains are sliced to columns once, when set)."""
    import copy

    c = copy.copy(controller)
    c.gains = gains
    return c


def slot_distance(traj, sc) -> np.ndarray:
    """Distance of each robot to its slot (T, B, R) (column 0, the leader, is 0); ``sc`` a
    Scenario (offsets (R,)) or a BatchScenario (offsets per row, (B, R))."""
    f = sc.formation()
    sx, sy = slot_positions(traj.x[:, :, :1], traj.y[:, :, :1], traj.th[:, :, :1],
                            np.asarray(f.offsets_x)[None], np.asarray(f.offsets_y)[None])
    return np.hypot(traj.x - sx, traj.y - sy)


def follower_mean(values: np.ndarray, sc) -> np.ndarray:
    """Mean over the real followers of (..., B, F) values (padding left out)."""
    real = getattr(sc, "real", None)
    if real is None or real.all():
        return values.mean(axis=-1)
    m = real[:, 1:]
    return np.where(m, values, 0.0).sum(axis=-1) / m.sum(axis=-1)


def criteria_from_traj(traj, sc, criterion: str) -> dict[str, np.ndarray]:
    """Per row (B,): J, leader part, follower part, formation RMS (second half)."""
    check_criterion(criterion)
    ct = sc.path.cross_track(traj.x[:, :, 0], traj.y[:, :, 0])  # (T, B)
    dist = slot_distance(traj, sc)[:, :, 1:]  # (T, B, F)
    lead = integral(traj.t, ct, criterion)
    foll = follower_mean(integral(traj.t, dist, criterion), sc)
    half = len(traj.t) // 2
    rms = follower_mean(np.sqrt(np.mean(dist[half:] ** 2, axis=0)), sc)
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
            ctrl.formation = c.scenario.formation()
        start = tuple(a[None, :] for a in c.start)
        v0 = start_speeds(c.scenario, start) if cases.moving_start else None
        traj = run(c.scenario, ctrl, start=start, duration_s=cases.duration_s, v0=v0)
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
