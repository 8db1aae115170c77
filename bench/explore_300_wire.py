"""Exploration of the 300 x 300 m world over the wire: router + sim rovers + `gcs run` (kind
explore), ~3.5 min wall at time factor FACTOR_300. A scenario run, so a benchmark, not a test: the
suite keeps the small world over the wire (tests/test_gcs_explore_integration.py), which checks the
same properties. Same-run baseline: the in-process exploration of the same world (its map is what
the wire's map is compared to).

    python bench/explore_300_wire.py [--out DIR]

Checks (as the test module's ``check``): no contact, every swept mine found in both maps, rock cells
within one cell of the other map's >= ROCK_AGREEMENT, swept IoU >= SWEPT_IOU, coverage >=
COVERAGE_300 (the mission ends at the end of its sweep path: 0.938 measured, target 0.95). Prints
the measurements and, last, one JSON line; exit 1 when a check fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.test_gcs_explore_integration import (COVERAGE_300, FACTOR_300, ROCK_AGREEMENT, SCEN_300,  # noqa: E402
                                                SWEPT_IOU, check, run_over_the_wire)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, help="keep logs, tlog and map state here (default: a temp dir)")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        r = run_over_the_wire(out, SCEN_300, FACTOR_300, 900.0)
        try:
            check(r, ROCK_AGREEMENT, SWEPT_IOU, COVERAGE_300)
            failed = None
        except AssertionError as exc:
            failed = str(exc) or "a check failed"
    c, (found, swept, false_mines), _ = r["contacts"], r["mines"], r["ref_mines"]
    print(json.dumps({"world": "explore_300", "coverage": round(r["coverage"], 4),
                      "min_clearance_m": {k: round(float(v), 3) for k, v in c.items()},
                      "mines_found": int(found.sum()), "mines": len(found), "false_mine_cells": int(false_mines),
                      "rock_agreement": [round(r["rock_w_in_ref"], 3), round(r["rock_ref_in_w"], 3)],
                      "swept_iou_vs_in_process": round(r["swept_iou"], 3), "ok": failed is None, "failed": failed}))
    return 0 if failed is None else 1


if __name__ == "__main__":
    sys.exit(main())
