"""The fuzzy engine against scikit-fuzzy (the reference oracle), and its input checks."""

from itertools import product
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.fuzzy import (
    MamdaniEngine,
    NonFiniteInputError,
    RuleFileError,
    SurfaceTable,
    load_rulebase,
    memberships,
    rulebase_from_dict,
)
from gcs.control.skfuzzy_ref import evaluate_reference, make_simulation

RULES = Path(__file__).resolve().parents[1] / "gcs" / "control" / "rules"
CONTROLLERS = ["leader", "follower"]


def _oracle_points(rb, n_random, rng):
    """Random points (some outside [-1, 1]), every combination of membership
    peaks, and points exactly on the universe bounds and beyond."""
    names = rb.input_names
    pts = {k: list(rng.uniform(-1.5, 1.5, n_random)) for k in names}
    peak_sets = [np.linspace(-1, 1, len(v.terms)) for v in rb.inputs]
    for combo in product(*peak_sets):
        for k, x in zip(names, combo):
            pts[k].append(x)
    for combo in product([-7.0, -1.0, 1.0, 3.5], repeat=len(names)):
        for k, x in zip(names, combo):
            pts[k].append(x)
    return {k: np.array(v) for k, v in pts.items()}


@pytest.mark.parametrize("name", CONTROLLERS)
def test_engine_equals_scikit_fuzzy_on_1000_points(name):
    rb = load_rulebase(RULES / f"{name}.toml")
    pts = _oracle_points(rb, 1000, np.random.default_rng(42))
    assert len(next(iter(pts.values()))) >= 1000
    sim = make_simulation(rb)
    for k in rb.input_names:
        sim.input[k] = pts[k]  # scikit-fuzzy clips to the universe itself
    sim.compute()
    got = MamdaniEngine(rb).evaluate(pts)
    for out in rb.output_names:
        np.testing.assert_allclose(got[out], sim.output[out], rtol=0, atol=1e-9)
        # the outputs actually vary (a constant engine would not pass)
        assert np.ptp(got[out]) > 0.3


@pytest.mark.parametrize("name", CONTROLLERS)
def test_engine_equals_scikit_fuzzy_point_by_point(name):
    """One compute() per point, the way scikit-fuzzy's documentation uses it."""
    rb = load_rulebase(RULES / f"{name}.toml")
    rng = np.random.default_rng(7)
    pts = {k: rng.uniform(-1.2, 1.2, 40) for k in rb.input_names}
    ref = evaluate_reference(rb, pts)
    got = MamdaniEngine(rb).evaluate(pts)
    for out in rb.output_names:
        np.testing.assert_allclose(got[out], ref[out], rtol=0, atol=1e-9)


def test_plain_discrete_centroid_would_not_pass():
    """Guard that the oracle test is sharp: a plain discrete centroid on the
    same universe differs from scikit-fuzzy by far more than 1e-9."""
    rb = load_rulebase(RULES / "leader.toml")
    eng = MamdaniEngine(rb)
    rng = np.random.default_rng(3)
    pts = {k: rng.uniform(-1, 1, 200) for k in rb.input_names}
    exact = eng.evaluate(pts)["actuator_angle"]
    cuts = eng.cuts(pts)[0]
    grid = np.linspace(-1, 1, rb.universe_points)
    tri = memberships(grid, 7)  # (M, K)
    agg = np.max(np.minimum(cuts[:, None, :], tri[None, :, :]), axis=2)
    plain = (agg * grid).sum(axis=1) / agg.sum(axis=1)
    assert np.max(np.abs(plain - exact)) > 1e-4


@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises_and_names_it(name, bad):
    rb = load_rulebase(RULES / f"{name}.toml")
    eng = MamdaniEngine(rb)
    target = rb.input_names[-1]
    pts = {k: np.zeros(5) for k in rb.input_names}
    pts[target][3] = bad
    with pytest.raises(NonFiniteInputError, match=target):
        eng.evaluate(pts)


def test_inputs_outside_universe_are_clipped():
    rb = load_rulebase(RULES / "leader.toml")
    eng = MamdaniEngine(rb)
    a = eng.evaluate({"angle_error": np.array([5.0, -9.0]), "change_of_error": np.array([0.0, 0.0])})
    b = eng.evaluate({"angle_error": np.array([1.0, -1.0]), "change_of_error": np.array([0.0, 0.0])})
    np.testing.assert_array_equal(a["actuator_angle"], b["actuator_angle"])


def test_leader_table_is_odd_symmetric_and_zero_at_origin():
    rb = load_rulebase(RULES / "leader.toml")
    eng = MamdaniEngine(rb)
    rng = np.random.default_rng(0)
    e, de = rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500)
    pos = eng.evaluate({"angle_error": e, "change_of_error": de})["actuator_angle"]
    neg = eng.evaluate({"angle_error": -e, "change_of_error": -de})["actuator_angle"]
    np.testing.assert_allclose(pos, -neg, atol=1e-12)
    z = eng.evaluate({"angle_error": np.zeros(1), "change_of_error": np.zeros(1)})
    assert abs(z["actuator_angle"][0]) < 1e-12


@pytest.mark.parametrize("name", CONTROLLERS)
def test_surface_table_close_to_exact(name):
    rb = load_rulebase(RULES / f"{name}.toml")
    eng = MamdaniEngine(rb)
    # leader: 361 x 361 (bilinear); follower: 61^3 (trilinear, kept small for test time;
    # bench/fuzzy_engine.py measures the error at the default resolutions)
    table = SurfaceTable(eng, points=361 if len(rb.inputs) == 2 else 61)
    err = table.max_error(n_samples=20000, rng=np.random.default_rng(5))
    assert err < (5e-3 if len(rb.inputs) == 2 else 2.5e-2)
    # and exact on its own grid nodes
    g = np.linspace(-1, 1, table.points)[::7]
    mesh = np.meshgrid(*([g] * len(rb.inputs)), indexing="ij")
    pts = {k: m.ravel() for k, m in zip(rb.input_names, mesh)}
    ex, ap = eng.evaluate(pts), table.evaluate(pts)
    for k in ex:
        np.testing.assert_allclose(ap[k], ex[k], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 9), st.lists(st.floats(-1, 1, allow_nan=False), min_size=1, max_size=50))
def test_memberships_sum_to_one(n_terms, xs):
    mu = memberships(np.array(xs), n_terms)
    np.testing.assert_allclose(mu.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(mu >= 0) and np.all(mu <= 1)
    # at most two neighbouring terms are active
    assert np.all((mu > 0).sum(axis=1) <= 2)


def _base(**over):
    d = {
        "universe": {"points": 21},
        "inputs": {"a": ["N", "Z", "P"]},
        "outputs": {"u": ["N", "Z", "P"]},
        "rules": {"columns": ["a", "u"], "rows": ["N P", "Z Z", "P N"]},
    }
    d.update(over)
    return d


def test_rules_file_errors_name_the_problem():
    rulebase_from_dict(_base())
    with pytest.raises(RuleFileError, match="unknown key 'extra'"):
        rulebase_from_dict(_base(extra=1), source="x.toml")
    with pytest.raises(RuleFileError, match="incomplete"):
        rulebase_from_dict(_base(rules={"columns": ["a", "u"], "rows": ["N P", "Z Z"]}))
    with pytest.raises(RuleFileError, match="contradicts"):
        rulebase_from_dict(_base(rules={"columns": ["a", "u"], "rows": ["N P", "Z Z", "P N", "P Z"]}))
    with pytest.raises(RuleFileError, match="unknown term 'Q'"):
        rulebase_from_dict(_base(rules={"columns": ["a", "u"], "rows": ["N P", "Z Z", "Q N"]}))
    with pytest.raises(RuleFileError, match="not a multiple"):
        rulebase_from_dict(_base(universe={"points": 20}))


def test_chunked_evaluation_equals_single_pass():
    rb = load_rulebase(RULES / "follower.toml")
    eng = MamdaniEngine(rb)
    rng = np.random.default_rng(11)
    pts = {k: rng.uniform(-1.2, 1.2, 1000) for k in rb.input_names}
    whole = eng.evaluate(pts)
    eng.chunk = 64
    parts = eng.evaluate(pts)
    for k in whole:
        np.testing.assert_array_equal(whole[k], parts[k])


def test_follower_symmetrised_table_meets_its_error_target():
    """The follower's table as the controller uses it (FOLLOWER_SYMMETRY average, 81 nodes per axis)
    against the exact symmetrised map: max error < 5e-3 (issue 13 item 5; 61 nodes: ~6.4e-3)."""
    from gcs.control.formation import follower_table

    table = follower_table(MamdaniEngine(load_rulebase(RULES / "follower.toml")))
    assert table.points == 81
    err = table.max_error(n_samples=40000, rng=np.random.default_rng(6))
    assert err < 5e-3, err


def test_shipped_follower_table_equals_a_fresh_build():
    """rules/follower_table.npz (what gcs run loads) is the table of today's rule file; a changed
    rule base is never served the shipped table (regenerate: python -m gcs.control.follower_table)."""
    from gcs.control import follower_table as ft

    eng = MamdaniEngine(load_rulebase(RULES / "follower.toml"))
    shipped, fresh = ft.load_or_build(eng, 81), ft.build(eng, 81)
    for k in fresh.tables:
        np.testing.assert_allclose(shipped.tables[k], fresh.tables[k], rtol=0, atol=1e-6)
    other = MamdaniEngine(load_rulebase(RULES / "follower.toml"))
    object.__setattr__(other.rulebase, "universe_points", 61)  # another rule base: another key
    assert ft.rules_key(other) != ft.rules_key(eng)


def test_shipped_leader_table_equals_a_fresh_build():
    """rules/leader_table.npz (what the controller loads) is bit for bit the 361^2 table of today's rule file;
    another node count or rule base is built, never served the shipped table (regenerate:
    python -m gcs.control.leader_table)."""
    from gcs.control import leader_table as lt
    from gcs.control.fuzzy import SurfaceTable

    eng = MamdaniEngine(load_rulebase(RULES / "leader.toml"))
    shipped, fresh = lt.load_or_build(eng), SurfaceTable(eng, 361)
    assert shipped.points == 361 and list(shipped.tables) == list(fresh.tables) == ["actuator_angle"]
    for k in fresh.tables:
        np.testing.assert_array_equal(shipped.tables[k], fresh.tables[k])
    x = np.linspace(-1, 1, 7)
    np.testing.assert_array_equal(shipped.interpolate(x, x[::-1])[0], fresh.interpolate(x, x[::-1])[0])
    assert lt.load_or_build(eng, 41).points == 41  # another node count: built
    other = MamdaniEngine(load_rulebase(RULES / "leader.toml"))
    object.__setattr__(other.rulebase, "universe_points", 61)  # another rule base: another key, built
    assert lt.rules_key(other) != lt.rules_key(eng)
