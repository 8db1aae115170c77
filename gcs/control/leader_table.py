"""The leader's surface table (Table I sampled on 361^2 nodes), shipped precomputed (package data).

Building it takes 130k exact engine evaluations: ~0.4 CPU s at every start of `gcs tune`, `gcs simulate`
and `gcs run` (~5 % of the GA's 50 x 20 in bench/tuning.py). ``rules/leader_table.npz`` holds the built
table in float64 (bit for bit what a build gives, so results do not change) with a key of the rule base it
was built from (gcs.control.follower_table.rules_key); a different rule base or node count is built at start
as before. Regenerate after changing rules/leader.toml: ``python -m gcs.control.leader_table``
(tests/test_fuzzy_engine.py fails while the shipped table is stale).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .follower_table import rules_key
from .fuzzy import MamdaniEngine, SurfaceTable

TABLE_FILE = Path(__file__).resolve().parent / "rules" / "leader_table.npz"

#: Nodes per axis of the leader's surface table.
LEADER_TABLE_POINTS = 361


def load_or_build(engine: MamdaniEngine, points: int = LEADER_TABLE_POINTS) -> SurfaceTable:
    """The shipped table when it was built from this rule base with ``points`` nodes, else a new one."""
    outputs = engine.rulebase.output_names
    if TABLE_FILE.exists():
        with np.load(TABLE_FILE) as data:
            if (str(data["key"]) == rules_key(engine) and int(data["points"]) == points
                    and tuple(data["outputs"]) == tuple(outputs)):
                t = object.__new__(SurfaceTable)
                t._init(engine, points, {k: np.array(data[k], dtype=float) for k in outputs}, odd=False)
                return t
    return SurfaceTable(engine, points)


def write(path: Path, engine: MamdaniEngine, points: int) -> None:
    t = SurfaceTable(engine, points)
    np.savez_compressed(path, key=np.array(rules_key(engine)), points=np.array(points),
                        outputs=np.array(list(t.tables)), **t.tables)


if __name__ == "__main__":
    from .fuzzy import load_rulebase

    write(TABLE_FILE, MamdaniEngine(load_rulebase(TABLE_FILE.parent / "leader.toml")), LEADER_TABLE_POINTS)
    print(f"wrote {TABLE_FILE}")
