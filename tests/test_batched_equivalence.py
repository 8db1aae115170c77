"""The world-batched exploration helpers give the same floats as the per-world code they replace
(gcs.control.polyline.PolylineStack vs one Polyline call per formation; avoidance.FieldStack /
repulsion_components_stacked vs one repulsion_components / nearest_obstacle_cells call per world),
on random paths, maps, poses and fan readings (NaN poses and readings included)."""

import numpy as np
import pytest

from gcs.control.avoidance import (AvoidanceParams, FieldStack, build_field, repulsion_components,
                                   repulsion_components_stacked)
from gcs.control.brakes import nearest_obstacle_cells
from gcs.control.polyline import (Polyline, PolylineStack, points_at, points_at_loop, project_each,
                                  project_each_loop)


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True) and np.array_equal(np.signbit(a), np.signbit(b))


def test_polyline_stack_equals_one_call_per_path():
    rng = np.random.default_rng(1)
    for _ in range(200):
        B = int(rng.integers(1, 8))
        paths = [Polyline(rng.uniform(0, 50, (int(rng.integers(2, 9)), 2))) for _ in range(B)]
        x, y = rng.uniform(-10, 60, B), rng.uniform(-10, 60, B)
        lo = rng.uniform(-5, 60, B)
        hi = lo + rng.uniform(0, 80, B)
        st = PolylineStack(paths)
        assert st.holds(paths) and not st.holds(paths[:-1] + [Polyline(paths[-1].pts)])
        for got, ref in zip(project_each(st, x, y, lo, hi), project_each_loop(paths, x, y, lo, hi)):
            assert _same(got, ref)
        s = rng.uniform(-10, 200, B)
        for got, ref in zip(points_at(st, s), points_at_loop(paths, s)):
            assert _same(got, ref)
        ref = np.array([p.distance(x[b:b + 1], y[b:b + 1])[0] for b, p in enumerate(paths)])
        assert _same(st.distance(x, y), ref)


def _random_stack(rng, B, n=20, c=1.0):
    st = FieldStack(B)
    org = rng.uniform(0, 10, (B, 2)) + np.arange(B)[:, None] * 100.0
    for b in range(B):
        rock = rng.uniform(size=(n, n)) < rng.choice([0.0, 0.02, 0.1])
        mine = rng.uniform(size=(n, n)) < rng.choice([0.0, 0.01])
        swept = rng.uniform(size=(n, n)) < rng.choice([0.0, 0.5, 1.0])
        st.set(b, build_field(rock, mine, swept, c, tuple(org[b]), area_size_m=n * c))
    return st, org


def test_stacked_repulsion_equals_one_call_per_world():
    rng = np.random.default_rng(3)
    p = AvoidanceParams()
    for trial in range(100):
        B, R, nb = int(rng.integers(1, 7)), int(rng.integers(1, 5)), 5
        st, org = _random_stack(rng, B)
        x = org[:, :1] + rng.uniform(-2, 22, (B, R))
        y = org[:, 1:] + rng.uniform(-2, 22, (B, R))
        x[:, :2] = x[:, :1] + rng.uniform(-1, 1, (B, min(2, R)))      # rover pairs within reach
        th = rng.uniform(-4, 4, (B, R))
        if trial % 7 == 0:
            x[0, 0] = np.nan
        ang = np.linspace(-1, 1, nb)
        rr = rng.uniform(-1, 12, (B, R, nb))
        rr[rng.uniform(size=rr.shape) < 0.1] = np.nan
        w = np.repeat(np.arange(B), R)
        got = repulsion_components_stacked(st, w, x, y, th, p, beam_ranges_m=rr.reshape(B * R, nb),
                                           beam_angles_rad=ang, beam_max_range_m=10.0)
        for b in range(B):
            ref = repulsion_components(st.fields[b], x[b], y[b], th[b], p, beam_ranges_m=rr[b],
                                       beam_angles_rad=ang, beam_max_range_m=10.0)
            assert list(got) == list(ref)                # same keys, same order (the sum's order)
            for k in ref:
                assert _same(got[k][b * R:(b + 1) * R], ref[k]), (trial, b, k)


def test_stacked_nearest_cells_equal_one_call_per_world():
    rng = np.random.default_rng(4)
    for _ in range(50):
        B, R = int(rng.integers(1, 7)), 3
        st, org = _random_stack(rng, B)
        x, y = org[:, :1] + rng.uniform(-2, 22, (B, R)), org[:, 1:] + rng.uniform(-2, 22, (B, R))
        w = np.repeat(np.arange(B), R)
        row, col = st.cells(w, x.ravel(), y.ravel())
        for b in range(B):
            ref = nearest_obstacle_cells(st.fields[b], x[b], y[b])
            for k in ("rock", "mine"):
                cx, cy = (a[b * R:(b + 1) * R] for a in st.nearest(k, w, row, col))
                if k in ref:
                    assert _same(cx, ref[k][0]) and _same(cy, ref[k][1])
                else:
                    assert np.isnan(cx).all() and np.isnan(cy).all()


def test_stacked_rovers_of_different_worlds_never_push_each_other():
    st, _ = _random_stack(np.random.default_rng(5), 2)
    p = AvoidanceParams()
    x, y, th = np.array([5.0, 5.5]), np.array([5.0, 5.0]), np.zeros(2)    # 0.5 m apart, worlds 0 and 1
    assert not repulsion_components_stacked(st, [0, 1], x, y, th, p)["rover"].any()
    assert repulsion_components_stacked(st, [0, 0], x, y, th, p)["rover"].any()


def test_field_stack_rejects_a_field_of_another_shape():
    st = FieldStack(2)
    z = np.zeros((4, 4), np.uint8)
    st.set(0, build_field(z, z, z, 1.0))
    z5 = np.zeros((5, 5), np.uint8)
    with pytest.raises(ValueError, match="same cell size"):
        st.set(1, build_field(z5, z5, z5, 1.0, area_size_m=4.0))


def test_culled_signed_distance_equals_the_dense_one():
    """sim.world.signed_distance skips polygons out of reach of a point's nearest rock; the result is
    the dense evaluation's, float for float: random points over 12 tiled worlds, points inside circles
    and polygons, on polygon vertices, and non-finite points."""
    from gcs.lab.explore import tile_worlds
    from gcs.lab.explore_cases import mined_worlds
    from sim.world import signed_distance, signed_distance_dense

    worlds = mined_worlds(12)
    big, _, side = tile_worlds(worlds, 100.0)
    assert len(big.polygons) and len(big.circles)
    rng = np.random.default_rng(8)
    near = np.vstack([big.circles[:, :2], np.vstack(big.polygons)])       # and points around every rock
    near = np.repeat(near, 20, axis=0) + rng.normal(0, 2.0, (20 * len(near), 2))
    x = np.r_[rng.uniform(0, side, 10000), near[:, 0]]
    y = np.r_[rng.uniform(0, side, 10000), near[:, 1]]
    assert (signed_distance_dense(big, x, y) < 0).sum() > 1000    # many points inside a rock
    assert _same(signed_distance(big, x, y), signed_distance_dense(big, x, y))
    v = np.vstack(big.polygons)
    assert _same(signed_distance(big, v[:, 0], v[:, 1]), signed_distance_dense(big, v[:, 0], v[:, 1]))
    x[:7] = np.nan
    assert _same(signed_distance(big, x[:500], y[:500]), signed_distance_dense(big, x[:500], y[:500]))
