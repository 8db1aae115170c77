"""The follower's symmetrised surface table, shipped precomputed (package data).

Building the 81^3 table takes 531k exact engine evaluations (several seconds at every start of
`gcs run`). Its symmetries (gcs.control.follower.FOLLOWER_SYMMETRY) determine it from the quarter
Ex2 >= 0, theta_e2 >= 0, so ``rules/follower_table.npz`` holds that quarter (float32, ~1 MB) with a
key of the rule base it was built from; a different rule base (or node count) is built at start as
before. Regenerate after changing rules/follower.toml: ``python -m gcs.control.follower_table``
(tests/test_fuzzy_engine.py fails while the shipped table is stale).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from .follower import FOLLOWER_INPUTS, FOLLOWER_OUTPUTS, FOLLOWER_SYMMETRY
from .fuzzy import MamdaniEngine, SurfaceTable

TABLE_FILE = Path(__file__).resolve().parent / "rules" / "follower_table.npz"

#: Nodes per axis of the follower's symmetrised surface table: 81 puts a node on +-0.5 (where the
#: N/Z/P memberships cross) and keeps its max error against the exact map under 5e-3 (61: 6.4e-3).
FOLLOWER_TABLE_POINTS = 81


def rules_key(engine: MamdaniEngine) -> str:
    """A digest of what the table depends on: variables, terms, rules, universe points."""
    rb = engine.rulebase
    desc = repr(([(v.name, v.terms) for v in rb.inputs + rb.outputs], rb.antecedents.tolist(),
                 rb.consequents.tolist(), rb.universe_points))
    return hashlib.sha256(desc.encode()).hexdigest()


def build(engine: MamdaniEngine, points: int) -> SurfaceTable:
    return SurfaceTable(engine, points).group_average(FOLLOWER_SYMMETRY, FOLLOWER_INPUTS, FOLLOWER_OUTPUTS)


def _from_quarter(engine: MamdaniEngine, points: int, quarters: dict) -> SurfaceTable:
    h = points // 2
    tables = {}
    for k, s_m, s_ex in (("delta2", -1.0, 1.0), ("v2", 1.0, -1.0)):  # signs of M and of -M (Ex2 -> -Ex2)
        full = np.empty((points,) * 3)
        full[h:, :, h:] = quarters[k]
        full[h:, :, :h] = s_m * full[h:, ::-1, points - 1:h:-1]
        full[:h] = s_ex * full[points - 1:h:-1]
        tables[k] = full
    t = object.__new__(SurfaceTable)
    t._init(engine, points, tables, odd=True)
    t.group = (FOLLOWER_SYMMETRY, FOLLOWER_INPUTS, FOLLOWER_OUTPUTS)
    return t


def load_or_build(engine: MamdaniEngine, points: int) -> SurfaceTable:
    """The shipped table when it was built from this rule base with ``points`` nodes, else a new one."""
    rb = engine.rulebase
    if rb.input_names == FOLLOWER_INPUTS and rb.output_names == FOLLOWER_OUTPUTS and points % 2 and TABLE_FILE.exists():
        with np.load(TABLE_FILE) as data:
            if str(data["key"]) == rules_key(engine) and int(data["points"]) == points:
                return _from_quarter(engine, points, {k: data[k].astype(float) for k in FOLLOWER_OUTPUTS})
    return build(engine, points)


def write(path: Path, engine: MamdaniEngine, points: int) -> None:
    t = build(engine, points)
    h = points // 2
    np.savez_compressed(path, key=np.array(rules_key(engine)), points=np.array(points),
                        **{k: t.tables[k][h:, :, h:].astype(np.float32) for k in FOLLOWER_OUTPUTS})


if __name__ == "__main__":
    from .fuzzy import load_rulebase

    write(TABLE_FILE, MamdaniEngine(load_rulebase(TABLE_FILE.parent / "follower.toml")), FOLLOWER_TABLE_POINTS)
    print(f"wrote {TABLE_FILE}")
