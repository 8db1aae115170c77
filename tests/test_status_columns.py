"""The compact fleet status (fleet-status/2, issue 12 item 5): the rovers column-wise, read back by
every reader (keys.check_status_schema) as fleet-status/1, and gcs.fleet.status_columns giving
exactly what Fleet.status gives (a field added to one and not the other fails here)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from gcs.commands.status import render_table
from gcs.fleet import core
from protocols import keys
from protocols.status_columns import COMPACT_SCHEMA, columns_to_rovers, rovers_to_columns

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from status_cost import make_station  # noqa: E402


@pytest.fixture(scope="module")
def station():
    st = make_station(60)
    f = st.fleet
    f.last_heartbeat_s[5] = -math.inf          # never heard
    f.mode[3] = -1
    f.local_ne[2] = [1.5, -2.0]
    f.authority.reason[0] = "held by the operator"
    f.last_text[4] = "PreArm: bad"
    f.sys_status[6] = {"load": 0.5, "battery_remaining_pct": 80}
    f.checks.gate.rejected[next(iter(f.checks.gate.rejected))][7] = 2    # a sparse field (only rovers with rejections have it)
    st.codecs[8].feed(b"\xfd\x09garbage")     # nonzero link counters on one link
    return st


def test_compact_status_is_the_full_status_column_wise(station):
    ls = {i: "up" if i % 7 else "down" for i in range(station.fleet.n)}
    full = station.status(100.0, ls)
    compact = station.status(100.0, ls, compact=True)
    assert columns_to_rovers(compact.pop("rovers")) == full.pop("rovers")
    assert compact == full
    # a different fleet state gives a different status: the comparison can fail
    station.fleet.phase[1] = core._CODE[core.Phase.LOST]
    assert columns_to_rovers(station.status(100.0, ls, compact=True)["rovers"]) != \
        station.status(99.0, ls)["rovers"]


def test_readers_get_fleet_status_1_back(station):
    full = station.status(100.0, None)
    raw = keys.encode_status(station.status(100.0, None, compact=True), compact=True)
    assert json.loads(raw)["schema"] == COMPACT_SCHEMA
    got = keys.check_status_schema(raw)
    assert got["rovers"] == json.loads(keys.encode_status(full))["rovers"]
    assert len(raw) < len(keys.encode_status(full)) / 3
    assert "r7" in render_table(got)
    # the generic transpose (any list of rover objects) round-trips too, sparse and nested fields included
    rovers = json.loads(keys.encode_status(full))["rovers"]
    assert columns_to_rovers(json.loads(json.dumps(rovers_to_columns(rovers)))) == rovers
    with pytest.raises(ValueError, match="unknown fleet status schema"):
        keys.check_status_schema(b'{"schema": "fleet-status/9"}')
    with pytest.raises(ValueError, match="malformed"):
        keys.check_status_schema(b'{"schema": "fleet-status/2", "rovers": {"columns": {}}}')
