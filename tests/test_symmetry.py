"""Mirror symmetry of the follower map and of the closed loop (docs/symmetry.md).

The geometry is symmetric under the mirror (x, y, heading) -> (x, -y, -heading): a follower at
(Ex2, Ey2, theta_e2) must steer exactly opposite to one at (Ex2, -Ey2, -theta_e2) at the same speed.
"""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gcs.control.follower import FOLLOWER_INPUTS, FOLLOWER_OUTPUTS
from gcs.control.formation import (FuzzyFormationController, fuzzy_function, group_function, odd_function)
from gcs.control.fuzzy import MamdaniEngine, load_rulebase
from gcs.control.gains import Gains, load_gains
from gcs.control.formation import RULES_DIR
from gcs.lab.closedloop import run
from gcs.metrics import summarize
from gcs.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "deploy" / "scenarios"
GAINS_FILES = sorted((ROOT / "deploy" / "gains").glob("*.toml"))


@pytest.fixture(scope="module")
def maps():
    sc = load_scenario(SCEN / "paper.toml")
    exact = FuzzyFormationController(sc.formation()).follower_odd
    table = FuzzyFormationController(sc.formation(), surface=True).follower_odd
    return {"exact": exact, "surface": table}


def _mirror_error(g, ex, ey, th):
    (d, v), (dm, vm) = g(ex, ey, th), g(ex, -ey, -th)
    return np.abs(d + dm).max(), np.abs(v - vm).max()


unit = st.floats(-1.5, 1.5, allow_nan=False)
points = st.lists(st.tuples(unit, unit, unit), min_size=1, max_size=64)


@pytest.mark.parametrize("kind", ["exact", "surface"])
@settings(max_examples=60, deadline=None)
@given(pts=points)
def test_follower_map_is_mirror_symmetric_and_odd(maps, kind, pts):
    ex, ey, th = (np.array(c) for c in zip(*pts))
    g = maps[kind]
    assert max(_mirror_error(g, ex, ey, th)) < 1e-9
    (d, v), (dn, vn) = g(ex, ey, th), g(-ex, -ey, -th)
    assert max(np.abs(d + dn).max(), np.abs(v + vn).max()) < 1e-9


def test_odd_part_of_the_printed_table_alone_is_not_mirror_symmetric():
    """The construction before this fix (the odd part only) fails the same check by ~1."""
    eng = MamdaniEngine(load_rulebase(RULES_DIR / "follower.toml"))
    odd = odd_function(fuzzy_function(eng.evaluate, FOLLOWER_INPUTS, FOLLOWER_OUTPUTS))
    x = [np.random.default_rng(i).uniform(-1, 1, 2000) for i in range(3)]
    err_d, err_v = _mirror_error(odd, *x)
    assert err_d > 0.5 and err_v > 0.3, (err_d, err_v)


def test_group_average_keeps_a_symmetric_map_unchanged():
    """Averaging over the group is a projection: a map that already has the symmetries is its own average."""
    def sym(ex, ey, th):
        return [np.tanh(ey + th) * np.cos(ex), np.sin(ex) * (1 + ey * th)]
    from gcs.control.follower import FOLLOWER_SYMMETRY
    x = [np.random.default_rng(i).uniform(-1, 1, 100) for i in range(3)]
    for a, b in zip(group_function(sym, FOLLOWER_SYMMETRY)(*x), sym(*x)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)


def _pcts(m):
    return {k: f["formation_rms_pct_of_slot"] for k, f in m["followers"].items()}


#: Start poses (x, y, heading rad) near the slots, so that within a short run the fuzzy law, not the
#: (symmetric) rejoin supervisor, is in charge: leader, right, left of arc.toml, and their mirror
#: images for arc_cw.toml (y -> -y, heading -> -heading, right <-> left).
NEAR_SLOTS = ((0.0, 0.0, 0.0), (-460.0, -325.0, 0.1), (-530.0, 265.0, -0.15))
NEAR_SLOTS_MIRRORED = ((0.0, 0.0, 0.0), (-530.0, -265.0, 0.15), (-460.0, 325.0, -0.1))


@pytest.fixture(scope="module")
def mirrored_runs():
    """arc.toml and its mirror image arc_cw.toml, every shipped gains file at once (one batch), 60 s."""
    vec = np.stack([load_gains(p).as_vector() for p in GAINS_FILES])
    out = {}
    for name, poses in (("arc", NEAR_SLOTS), ("arc_cw", NEAR_SLOTS_MIRRORED)):
        sc = load_scenario(SCEN / f"{name}.toml")
        start = tuple(np.tile(np.array(c), (len(vec), 1)) for c in zip(*poses))
        tr = run(sc, FuzzyFormationController(sc.formation(), Gains.from_vector(vec)), start=start,
                 duration_s=60.0)
        out[name] = (sc, tr)
    return out


@pytest.mark.parametrize("b", range(len(GAINS_FILES)), ids=[p.stem for p in GAINS_FILES])
def test_mirror_scenario_gives_mirrored_metrics(mirrored_runs, b):
    (sc, tr), (scm, trm) = mirrored_runs["arc"], mirrored_runs["arc_cw"]
    m, mm = summarize(tr, sc, b), summarize(trm, scm, b)
    pm, pmm = _pcts(m), _pcts(mm)
    assert pm["right"] > 0.1 and pm["left"] > 0.1  # 60 s: not yet converged, so the check has teeth
    np.testing.assert_allclose([pmm["left"], pmm["right"]], [pm["right"], pm["left"]], rtol=1e-6)
    for k in ("cross_track_iae", "cross_track_itae"):
        np.testing.assert_allclose(mm["leader"][k], m["leader"][k], rtol=1e-6)
    np.testing.assert_allclose(-mm["leader"]["final_cross_track"], m["leader"]["final_cross_track"], rtol=1e-6)
    # the trajectories themselves are mirror images: y -> -y, right <-> left
    np.testing.assert_allclose(trm.x[:, b, [0, 2, 1]], tr.x[:, b], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(-trm.y[:, b, [0, 2, 1]], tr.y[:, b], rtol=1e-6, atol=1e-6)
