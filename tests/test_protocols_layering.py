"""Layering: protocols imports neither gcs nor sim; sim never imports gcs; no
module of ours imports pymavlink.mavutil (it mutates os.environ on import).
Each check runs in a fresh interpreter so other tests' imports do not mask it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROTOCOL_MODULES = ["protocols.profile", "protocols.codec", "protocols.frames", "protocols.keys",
                    "protocols.mapwire", "protocols.mavlink.fleet_v20"]
SIM_MODULES = ["sim.rover_modes", "sim.rover_endpoint", "sim.rover"]


def imported_after(module: str) -> set[str]:
    code = (
        "import os, sys, json; env = dict(os.environ); "
        f"import {module}; "
        "assert dict(os.environ) == env, 'environment changed on import'; "
        "print(json.dumps(sorted(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    import json

    return set(json.loads(out.stdout))


@pytest.mark.parametrize("module", PROTOCOL_MODULES)
def test_protocols_is_the_bottom_layer(module):
    mods = imported_after(module)
    assert not {m for m in mods if m == "gcs" or m.startswith(("gcs.", "sim."))} and "sim" not in mods
    assert "pymavlink.mavutil" not in mods
    # no transport below fleetbase: the Zenoh session policy lives in fleetbase.zenoh_session
    assert "zenoh" not in mods and "fleetbase" not in mods


@pytest.mark.parametrize("module", SIM_MODULES)
def test_sim_never_imports_gcs(module):
    mods = imported_after(module)
    assert not {m for m in mods if m == "gcs" or m.startswith("gcs.")}
    assert "pymavlink.mavutil" not in mods
