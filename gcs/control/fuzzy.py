"""Vectorised Mamdani fuzzy inference, exact against scikit-fuzzy.

Method (the same as scikit-fuzzy 0.5.0's ``ControlSystemSimulation``):

* every variable lives on [-1, 1] with T triangular terms whose peaks are
  evenly spaced (the first and last terms are half-triangles);
* inputs outside [-1, 1] are clipped; NaN or infinite inputs raise
  :class:`NonFiniteInputError` naming the input;
* AND = min, rule activation = min (clipping), aggregation = max;
* centroid defuzzification of the aggregated set *as scikit-fuzzy builds it*:
  the output universe is sampled at ``universe_points`` evenly spaced points,
  the points where each term crosses its cut level are added, and the
  piecewise-linear curve through those points is integrated exactly.

The centroid is computed without sorting or per-rover loops. On the grid the
aggregated curve only involves the two terms whose supports cover a grid
point, and grid area / first moment are dot products with fixed trapezoid
weights. Each interval between two neighbouring peaks receives exactly two
extra points (the right cut-crossing of the left term and the left
cut-crossing of the right term); inserting a point p between neighbours a < b
changes the trapezoid integrals by closed-form amounts, applied in order.

All evaluation takes arrays of shape (N,) and returns arrays of shape (N,).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path

import numpy as np

from fleetbase.config import InvalidConfigError, load_table, read_toml, setting


class RuleFileError(InvalidConfigError):
    """A rules file is malformed; the message names the file and the problem."""


class NonFiniteInputError(ValueError):
    """An input to the fuzzy engine was NaN or infinite."""


@dataclass(frozen=True)
class Variable:
    name: str
    terms: tuple[str, ...]

    @property
    def peaks(self) -> np.ndarray:
        return np.linspace(-1.0, 1.0, len(self.terms))

    @property
    def half_width(self) -> float:
        return 2.0 / (len(self.terms) - 1)

    def index(self, label: str) -> int:
        try:
            return self.terms.index(label)
        except ValueError:
            raise KeyError(label) from None


@dataclass(frozen=True)
class RuleBase:
    """A Mamdani rule base: inputs, outputs, and one rule per input combination.

    ``antecedents[r, i]`` is the term index of input i in rule r, and
    ``consequents[r, o]`` the term index of output o.
    """

    inputs: tuple[Variable, ...]
    outputs: tuple[Variable, ...]
    antecedents: np.ndarray
    consequents: np.ndarray
    universe_points: int
    source: str = "<memory>"
    notes: dict = field(default_factory=dict, compare=False)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.inputs)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.outputs)

    def rule_labels(self) -> list[tuple[tuple[str, ...], tuple[str, ...]]]:
        """Rules as ((input labels...), (output labels...))."""
        out = []
        for a, c in zip(self.antecedents, self.consequents):
            out.append(
                (
                    tuple(v.terms[i] for v, i in zip(self.inputs, a)),
                    tuple(v.terms[i] for v, i in zip(self.outputs, c)),
                )
            )
        return out


@dataclass(frozen=True)
class _Universe:
    points: int = setting(ge=3)      # samples of the output universe [-1, 1] (required)


@dataclass(frozen=True)
class _Rules:
    columns: tuple[str, ...]         # every input and output variable once
    rows: tuple[str, ...]            # one rule per row: a term label per column, space separated


@dataclass(frozen=True)
class _RuleFile:
    """A rules file: [universe], [inputs] and [outputs] (variable = [term labels]), [rules], [completed] (notes)."""

    universe: _Universe
    inputs: dict[str, tuple[str, ...]]
    outputs: dict[str, tuple[str, ...]]
    rules: _Rules
    completed: dict = field(default_factory=dict)


def load_rulebase(path: str | Path) -> RuleBase:
    """Load a rules file (TOML). Errors name the file and the offending key/row."""
    path = Path(path)
    data = read_toml(path, error=RuleFileError, what="rules file")
    return rulebase_from_dict(data, source=str(path))


def rulebase_from_dict(data: dict, source: str = "<memory>") -> RuleBase:
    def err(msg: str) -> RuleFileError:
        return RuleFileError(f"{source}: {msg}")

    f = load_table(_RuleFile, data, where=source, error=RuleFileError)
    points = f.universe.points

    def variables(section: str) -> tuple[Variable, ...]:
        vs = []
        for name, terms in getattr(f, section).items():
            if len(terms) < 2:
                raise err(f"key '{section}.{name}' must be a list of at least two term labels")
            if len(set(terms)) != len(terms):
                raise err(f"key '{section}.{name}' has duplicate term labels")
            if (points - 1) % (len(terms) - 1):
                raise err(
                    f"universe.points - 1 = {points - 1} is not a multiple of "
                    f"{len(terms) - 1}, so the peaks of '{section}.{name}' are not on the grid"
                )
            vs.append(Variable(name, tuple(terms)))
        if not vs:
            raise err(f"[{section}] is empty")
        return tuple(vs)

    inputs = variables("inputs")
    outputs = variables("outputs")
    columns, rows = list(f.rules.columns), f.rules.rows
    names = {v.name: v for v in inputs + outputs}
    if sorted(columns) != sorted(names):
        raise err(f"key 'rules.columns' must list every variable once: {sorted(names)}")
    if not rows:
        raise err("key 'rules.rows' must be a non-empty list of strings")
    in_pos = [columns.index(v.name) for v in inputs]
    out_pos = [columns.index(v.name) for v in outputs]
    seen: dict[tuple[int, ...], tuple[int, ...]] = {}
    for n, row in enumerate(rows):
        cells = row.split()
        if len(cells) != len(columns):
            raise err(f"key 'rules.rows[{n}]' {row!r} has {len(cells)} labels, expected {len(columns)}")
        try:
            ante = tuple(inputs[i].index(cells[p]) for i, p in enumerate(in_pos))
            cons = tuple(outputs[i].index(cells[p]) for i, p in enumerate(out_pos))
        except KeyError as e:
            raise err(f"key 'rules.rows[{n}]' {row!r}: unknown term {e.args[0]!r}") from None
        if ante in seen and seen[ante] != cons:
            raise err(f"key 'rules.rows[{n}]' {row!r} contradicts an earlier rule with the same inputs")
        seen[ante] = cons
    missing = [c for c in product(*(range(len(v.terms)) for v in inputs)) if c not in seen]
    if missing:
        lab = " ".join(inputs[i].terms[t] for i, t in enumerate(missing[0]))
        raise err(f"rule base incomplete: {len(missing)} input combinations have no rule, e.g. {lab}")
    keys = sorted(seen)
    return RuleBase(
        inputs=inputs,
        outputs=outputs,
        antecedents=np.array(keys, dtype=np.intp),
        consequents=np.array([seen[k] for k in keys], dtype=np.intp),
        universe_points=points,
        source=source,
        notes=dict(f.completed),
    )


def memberships(x: np.ndarray, n_terms: int) -> np.ndarray:
    """Degrees of membership of x (N,) in n_terms evenly spaced triangles: (N, T).

    x must already be clipped to [-1, 1]. Rows sum to one.
    """
    peaks = np.linspace(-1.0, 1.0, n_terms)
    h = 2.0 / (n_terms - 1)
    return np.clip(1.0 - np.abs(x[:, None] - peaks[None, :]) / h, 0.0, 1.0)


def _seg_area(a, b, fa, fb):
    return 0.5 * (b - a) * (fa + fb)


def _seg_moment(a, b, fa, fb):
    return (b - a) * (a * (2.0 * fa + fb) + b * (fa + 2.0 * fb)) / 6.0


class _OutputDefuzzifier:
    """Exact scikit-fuzzy-style centroid for one output variable (vectorised)."""

    def __init__(self, var: Variable, points: int):
        k = len(var.terms)
        self.k = k
        self.h = var.half_width
        self.peaks = var.peaks
        grid = np.linspace(-1.0, 1.0, points)
        self.grid = grid
        self.dx = grid[1] - grid[0]
        # For each grid point, the left one of the two terms covering it.
        per = (points - 1) // (k - 1)
        lo = np.minimum(np.arange(points) // per, k - 2)
        self.lo = lo
        self.t_lo = np.clip(1.0 - np.abs(grid - self.peaks[lo]) / self.h, 0.0, 1.0)
        self.t_hi = np.clip(1.0 - np.abs(grid - self.peaks[lo + 1]) / self.h, 0.0, 1.0)
        # Trapezoid weights: area = f @ w_area, moment = f @ w_mom.
        w = np.full(points, self.dx)
        w[0] = w[-1] = 0.5 * self.dx
        self.w_area = w
        # moment of segment = dx/6 * (a(2fa+fb) + b(fa+2fb)); collect per point.
        wm = np.zeros(points)
        a, b = grid[:-1], grid[1:]
        wm[:-1] += self.dx / 6.0 * (2.0 * a + b)
        wm[1:] += self.dx / 6.0 * (a + 2.0 * b)
        self.w_mom = wm

    def _f_at(self, x, cuts, j):
        """Aggregated membership at points x (N, m) lying in peak interval j (m,)."""
        cl = np.take_along_axis(cuts, np.broadcast_to(j, x.shape), axis=1)
        ch = np.take_along_axis(cuts, np.broadcast_to(j + 1, x.shape), axis=1)
        tl = np.clip(1.0 - np.abs(x - self.peaks[j]) / self.h, 0.0, 1.0)
        th = np.clip(1.0 - np.abs(x - self.peaks[j + 1]) / self.h, 0.0, 1.0)
        return np.maximum(np.minimum(cl, tl), np.minimum(ch, th))

    def centroid(self, cuts: np.ndarray) -> np.ndarray:
        """cuts: (N, K) activation level of each output term. Returns (N,)."""
        # Aggregated curve on the grid: only the two covering terms matter.
        f_grid = np.maximum(
            np.minimum(cuts[:, self.lo], self.t_lo), np.minimum(cuts[:, self.lo + 1], self.t_hi)
        )
        area = f_grid @ self.w_area
        mom = f_grid @ self.w_mom
        # Extra points in peak interval j: right crossing of term j, left crossing of j+1.
        c_l = cuts[:, :-1]
        c_r = cuts[:, 1:]
        pj = self.peaks[:-1]
        r = pj + (1.0 - c_l) * self.h  # crossing of term j (falling edge)
        l = pj + c_r * self.h  # crossing of term j+1 (rising edge) = p_{j+1} - (1-c)h
        p1 = np.minimum(r, l)
        p2 = np.maximum(r, l)
        jj = np.arange(self.k - 1)
        f1 = self._f_at(p1, cuts, jj)
        f2 = self._f_at(p2, cuts, jj)
        g = self.grid
        n_seg = len(g) - 1
        i1 = np.clip(np.floor((p1 + 1.0) / self.dx).astype(np.intp), 0, n_seg - 1)
        i2 = np.clip(np.floor((p2 + 1.0) / self.dx).astype(np.intp), 0, n_seg - 1)
        a1, b1 = g[i1], g[i1 + 1]
        fa1 = np.take_along_axis(f_grid, i1, axis=1)
        fb1 = np.take_along_axis(f_grid, i1 + 1, axis=1)
        # Insert p1 into its grid segment.
        d_area = _seg_area(a1, p1, fa1, f1) + _seg_area(p1, b1, f1, fb1) - _seg_area(a1, b1, fa1, fb1)
        d_mom = _seg_moment(a1, p1, fa1, f1) + _seg_moment(p1, b1, f1, fb1) - _seg_moment(a1, b1, fa1, fb1)
        # Insert p2: its left neighbour is p1 if both fell in the same grid segment.
        same = i1 == i2
        a2 = np.where(same, p1, g[i2])
        fa2 = np.where(same, f1, np.take_along_axis(f_grid, i2, axis=1))
        b2 = g[i2 + 1]
        fb2 = np.take_along_axis(f_grid, i2 + 1, axis=1)
        d_area += _seg_area(a2, p2, fa2, f2) + _seg_area(p2, b2, f2, fb2) - _seg_area(a2, b2, fa2, fb2)
        d_mom += _seg_moment(a2, p2, fa2, f2) + _seg_moment(p2, b2, f2, fb2) - _seg_moment(a2, b2, fa2, fb2)
        area = area + d_area.sum(axis=1)
        mom = mom + d_mom.sum(axis=1)
        return mom / np.fmax(area, np.finfo(float).eps)


class MamdaniEngine:
    """Evaluate a :class:`RuleBase` for N rovers at once.

    ``engine(angle_error=a, change_of_error=b)`` or ``engine.evaluate({...})``
    returns ``{output_name: (N,) array}``.
    """

    def __init__(self, rulebase: RuleBase):
        self.rulebase = rulebase
        self._n_terms = [len(v.terms) for v in rulebase.inputs]
        self._defuzz = [_OutputDefuzzifier(v, rulebase.universe_points) for v in rulebase.outputs]
        # Group rules by consequent term for each output (max aggregation).
        self._groups = []
        for o, var in enumerate(rulebase.outputs):
            self._groups.append(
                [np.flatnonzero(rulebase.consequents[:, o] == k) for k in range(len(var.terms))]
            )

    def __call__(self, **inputs) -> dict[str, np.ndarray]:
        return self.evaluate(inputs)

    def cuts(self, inputs: dict) -> list[np.ndarray]:
        """Activation level of every output term: list over outputs of (N, K)."""
        rb = self.rulebase
        missing = [n for n in rb.input_names if n not in inputs]
        extra = [n for n in inputs if n not in rb.input_names]
        if missing or extra:
            raise KeyError(
                f"{rb.source}: inputs {rb.input_names} expected; missing {missing}, unexpected {extra}"
            )
        firing = None
        for i, var in enumerate(rb.inputs):
            x = np.atleast_1d(np.asarray(inputs[var.name], dtype=float))
            if not np.all(np.isfinite(x)):
                bad = int(np.flatnonzero(~np.isfinite(x))[0])
                raise NonFiniteInputError(
                    f"fuzzy input {var.name!r} is not finite ({x[bad]!r} at index {bad})"
                )
            mu = memberships(np.clip(x, -1.0, 1.0), self._n_terms[i])
            m = mu[:, rb.antecedents[:, i]]
            firing = m if firing is None else np.minimum(firing, m)
        out = []
        for groups in self._groups:
            n = firing.shape[0]
            c = np.zeros((n, len(groups)))
            for k, idx in enumerate(groups):
                if idx.size:
                    c[:, k] = firing[:, idx].max(axis=1)
            out.append(c)
        return out

    #: Rovers per chunk: large batches are split so the working set stays in cache.
    chunk = 2048

    def evaluate(self, inputs: dict) -> dict[str, np.ndarray]:
        n = max((np.size(v) for v in inputs.values()), default=0)
        if n > self.chunk:
            arrays = {k: np.broadcast_to(np.asarray(v, dtype=float), (n,)) for k, v in inputs.items()}
            out = {v.name: np.empty(n) for v in self.rulebase.outputs}
            for s in range(0, n, self.chunk):
                part = self._evaluate({k: v[s : s + self.chunk] for k, v in arrays.items()})
                for k, v in part.items():
                    out[k][s : s + self.chunk] = v
            return out
        return self._evaluate(inputs)

    def _evaluate(self, inputs: dict) -> dict[str, np.ndarray]:
        cuts = self.cuts(inputs)
        return {
            var.name: d.centroid(c) for var, d, c in zip(self.rulebase.outputs, self._defuzz, cuts)
        }


class SurfaceTable:
    """Precomputed control surface with (bi/tri)linear interpolation: the fast path.

    Built by sampling the exact engine on a regular grid of ``points`` per
    input axis over [-1, 1]. Its maximum error against the exact engine is
    measured by :meth:`max_error` (see bench/fuzzy_engine.py for the number).
    :meth:`odd_part` gives the table of (F(in) - F(-in)) / 2, built once.
    """

    def __init__(self, engine: MamdaniEngine, points: int = 361):
        rb = engine.rulebase
        names = rb.input_names
        axes = [np.linspace(-1.0, 1.0, points)] * len(names)
        mesh = np.meshgrid(*axes, indexing="ij")
        flat = {n: m.ravel() for n, m in zip(names, mesh)}
        total = points ** len(names)
        res = {k: np.empty(total) for k in rb.output_names}
        for s in range(0, total, 8192):  # chunks keep the working set in cache
            part = engine.evaluate({n: v[s : s + 8192] for n, v in flat.items()})
            for k, v in part.items():
                res[k][s : s + 8192] = v
        shape = (points,) * len(names)
        self._init(engine, points, {k: v.reshape(shape) for k, v in res.items()}, odd=False)

    def _init(self, engine: MamdaniEngine, points: int, tables: dict, odd: bool) -> None:
        self.engine = engine
        self.names = engine.rulebase.input_names
        self.points = points
        self.odd = odd  # True: the table holds (F(in) - F(-in)) / 2 of the engine's F
        self.tables = tables
        self._step = 2.0 / (points - 1)
        # Flattened tables for fast gather.
        self._flat = [v.ravel() for v in tables.values()]
        # Two outputs (the follower's delta2, v2) share one complex table, real + 1j * imag:
        # one gather, product and sum per corner for both (weight * (a + bj) = wa + wbj exactly).
        self._pair = self._flat[0] + 1j * self._flat[1] if len(self._flat) == 2 else None
        self._outputs = tuple(tables)
        self._strides = [points ** (len(self.names) - 1 - i) for i in range(len(self.names))]
        # Corner c of a grid cell: bit a of c selects the upper node on axis a; corner 0 first,
        # axis 0 fastest (the order in which the weights are multiplied out and summed).
        d = len(self.names)
        self._offsets = np.array([sum(s for a, s in enumerate(self._strides) if c >> a & 1) for c in range(2**d)])
        # where axis a's pair (1 - frac, frac) sits among the d leading corner axes (axis 0 last)
        self._pair_axes = [(1,) * (d - 1 - a) + (2,) + (1,) * a for a in range(d)]

    def odd_part(self) -> "SurfaceTable":
        """The table of G(in) = (F(in) - F(-in)) / 2, from this one's nodes (G = (T - T mirrored) / 2).

        Interpolating G once equals interpolating F at in and at -in and halving
        the difference, up to rounding: multilinear interpolation is linear in the
        node values and the grid is symmetric about 0."""
        flip = (slice(None, None, -1),) * len(self.names)
        odd = object.__new__(SurfaceTable)
        odd._init(self.engine, self.points, {k: 0.5 * (t - t[flip]) for k, t in self.tables.items()}, odd=True)
        return odd

    def group_average(self, group, inputs: tuple[str, ...], outputs: tuple[str, ...]) -> "SurfaceTable":
        """The table of G(in) = mean over g in ``group`` of s_out(g) * F(s_in(g) * in), from this
        table's nodes. ``group``: (input signs in the order ``inputs``, output signs in the order
        ``outputs``) per element, each sign +-1 (a -1 flips that axis of the node grid).

        The grid is symmetric about 0, so flipping an axis permutes the nodes, and multilinear
        interpolation is linear in the node values: interpolating G once equals averaging the
        interpolations of F at the transformed inputs, up to rounding. For a group of involutions
        G is exactly invariant (follower: gcs.control.follower.FOLLOWER_SYMMETRY)."""
        if self.odd:
            raise ValueError("group_average of a table that is already averaged")
        axis = [self.names.index(n) for n in inputs]
        acc = {k: np.zeros_like(t) for k, t in self.tables.items()}
        for in_signs, out_signs in group:
            flip = [slice(None)] * len(self.names)
            for a, sgn in zip(axis, in_signs):
                if sgn < 0:
                    flip[a] = slice(None, None, -1)
            for k, sgn in zip(outputs, out_signs):
                acc[k] += sgn * self.tables[k][tuple(flip)]
        avg = object.__new__(SurfaceTable)
        avg._init(self.engine, self.points, {k: v / len(group) for k, v in acc.items()}, odd=True)
        avg.group = (tuple(group), tuple(inputs), tuple(outputs))
        return avg

    def evaluate(self, inputs: dict) -> dict[str, np.ndarray]:
        return dict(zip(self._outputs, self.interpolate(*(inputs[n] for n in self.names))))

    def interpolate(self, *xs) -> list[np.ndarray]:
        """The outputs (in the rule base's output order) at inputs given in its input order;
        the inputs are arrays of one common shape (or broadcastable), and so are the outputs."""
        # Speed: a fixed number of array operations whatever the dimension: all axes in
        # one array, the weights and node indices of all 2^d corners at once, one gather
        # per table (both outputs of a pair in one complex table).
        arrays = [np.asarray(x, dtype=float) for x in xs]
        if len({a.shape for a in arrays}) > 1:
            arrays = np.broadcast_arrays(*arrays)
        x = np.array(arrays)  # (d, ...): all axes at once (np.array of a list: cheaper than np.stack)
        if not math.isfinite(x.sum()):  # one reduction; a NaN or an infinity makes the sum non-finite
            bad = next((n for n, a in zip(self.names, arrays) if not np.isfinite(a).all()), None)
            if bad is not None:  # (else only the sum overflowed: huge but finite inputs, clipped below)
                raise NonFiniteInputError(f"fuzzy input {bad!r} is not finite")
        u = (np.minimum(np.maximum(x, -1.0), 1.0) + 1.0) / self._step  # == np.clip, cheaper
        i = np.minimum(u.astype(np.intp), self.points - 2)
        frac = u - i
        pairs = np.array([1.0 - frac, frac])  # (2, d, ...): per axis, the lower and upper node weights
        base = i[-1]  # stride 1
        for a in range(len(self.names) - 1):
            base = base + i[a] * self._strides[a]
        tail = x.shape[1:]
        # weights of the 2^d corners, (2^d, ...): prod over axes of (1 - frac or frac), axis 0 first
        weights = pairs[:, 0].reshape(self._pair_axes[0] + tail)
        for a in range(1, len(self.names)):
            weights = weights * pairs[:, a].reshape(self._pair_axes[a] + tail)
        weights = weights.reshape((-1,) + tail)
        gather = base + self._offsets.reshape((-1,) + (1,) * len(tail))  # (2^d, ...) node indices
        if self._pair is not None:
            both = (weights * self._pair[gather]).sum(axis=0)  # sums over corners in corner order
            return [both.real, both.imag]
        return [(weights * flat[gather]).sum(axis=0) for flat in self._flat]

    def max_error(self, n_samples: int = 200_000, rng: np.random.Generator | None = None) -> float:
        rng = rng or np.random.default_rng(0)
        pts = {n: rng.uniform(-1.0, 1.0, n_samples) for n in self.names}
        exact = self.engine.evaluate(pts)
        if self.odd and getattr(self, "group", None) is not None:
            exact = _group_exact(self.engine, pts, *self.group)
        elif self.odd:
            neg = self.engine.evaluate({n: -v for n, v in pts.items()})
            exact = {k: 0.5 * (v - neg[k]) for k, v in exact.items()}
        approx = self.evaluate(pts)
        return float(max(np.max(np.abs(exact[k] - approx[k])) for k in exact))


def _group_exact(engine: MamdaniEngine, pts: dict, group, inputs, outputs) -> dict[str, np.ndarray]:
    """The exact engine averaged over ``group`` (see SurfaceTable.group_average) at points ``pts``."""
    out = {k: 0.0 for k in outputs}
    for in_signs, out_signs in group:
        sgn_in = dict(zip(inputs, in_signs))
        r = engine.evaluate({n: sgn_in.get(n, 1) * v for n, v in pts.items()})
        for k, sgn in zip(outputs, out_signs):
            out[k] = out[k] + sgn * r[k]
    return {k: v / len(group) for k, v in out.items()}
