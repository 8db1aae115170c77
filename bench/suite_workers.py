"""Per-worker busy time and the top durations of one `make test` log.

Run the suite with ``PYTEST_ADDOPTS="-vv --durations=0"`` (e.g. ``CI=true PYTEST_ADDOPTS=... bash
.ci/run > LOG``), then ``python bench/suite_workers.py LOG [--top N]``: each xdist worker's test count
and summed setup + call + teardown time (balanced workers end together; an idle tail shows as a gap),
the top N tests, and one JSON line with the same numbers."""

from __future__ import annotations

import argparse
import collections
import json
import re
from pathlib import Path

DURATION = re.compile(r"([\d.]+)s (setup|call|teardown)\s+(\S.*?)\s*$")
RESULT = re.compile(r"\[(gw\d+)\] \[\s*\d+%\] (?:PASSED|FAILED|ERROR|SKIPPED|XFAIL|XPASS) (\S+)")


def analyse(lines: list[str], top: int) -> dict:
    dur: dict[str, float] = collections.defaultdict(float)
    workers: dict[str, list[str]] = collections.defaultdict(list)
    for line in lines:
        if m := DURATION.match(line):
            dur[m.group(3)] += float(m.group(1))
        elif m := RESULT.match(line):
            workers[m.group(1)].append(m.group(2))
    busy = {w: round(sum(dur.get(t, 0.0) for t in ids), 1) for w, ids in sorted(workers.items())}
    return {"workers": {w: {"tests": len(workers[w]), "busy_s": busy[w]} for w in busy},
            "summed_s": round(sum(dur.values()), 1),
            "top": [[round(s, 2), t] for t, s in sorted(dur.items(), key=lambda kv: -kv[1])[:top]]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--top", type=int, default=20)
    a = ap.parse_args(argv)
    r = analyse(a.log.read_text(errors="replace").splitlines(), a.top)
    for w, v in r["workers"].items():
        print(f"{w}: {v['tests']} tests, busy {v['busy_s']} s")
    for s, t in r["top"]:
        print(f"{s:8.2f} s  {t}")
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
