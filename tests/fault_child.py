"""`gcs ...` with faults injected into named functions (for tests/test_faults.py): a real process,
the production code unchanged, a few functions replaced before the command runs.

    GCS_TEST_FAULTS="map.update,map.rovers" python -m tests.fault_child run --config fleet.toml

Faults (comma-separated in GCS_TEST_FAULTS):
  map.update   gcs.mapping.live.LiveMap.apply raises RuntimeError (every sensor report)
  map.rovers   gcs.io.mapzenoh.MapPublisher.publish_rovers raises RuntimeError
  map.poll     gcs.io.mapservice.MapService.poll raises RuntimeError
"""

from __future__ import annotations

import os
import sys


def _boom(what: str):
    def raiser(*_a, **_k):
        raise RuntimeError(f"injected fault: {what}")
    return raiser


def install(spec: str) -> None:
    for name in filter(None, (s.strip() for s in spec.split(","))):
        if name == "map.update":
            from gcs.mapping.live import LiveMap
            LiveMap.apply = _boom("map update")
        elif name == "map.rovers":
            from gcs.io.mapzenoh import MapPublisher
            MapPublisher.publish_rovers = _boom("map rover positions")
        elif name == "map.poll":
            from gcs.io.mapservice import MapService
            MapService.poll = _boom("map service poll")
        else:
            raise SystemExit(f"fault_child: unknown fault {name!r}")


if __name__ == "__main__":
    install(os.environ.get("GCS_TEST_FAULTS", ""))
    from gcs.cli import main

    sys.exit(main(sys.argv[1:]))
