"""gcs.fleet.mission_state: a ground station that takes over (or restarts) resumes the same mission
at the same progress, driven in memory against sim's rover fleet with a fake clock (StationPair)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs.fleet.bringup import Phase
from gcs.fleet.core import fleet_from_scenario
from gcs.fleet.mission_state import MissionStateError, check_fits, decode, encode
from gcs.station import Station

from test_station import FRAME, SC, StationPair


def fresh_station(pair: StationPair) -> Station:
    """A second ground station for the same rovers (same config), knowing nothing yet."""
    return Station(fleet_from_scenario(SC, pair.slots, frame=FRAME, params=pair.params), [True] * len(pair.slots))


def take_over(pair: StationPair, new: Station) -> None:
    pair.station, pair.fleet = new, new.fleet


def follow(pair: StationPair, standby: Station, seconds: float) -> None:
    """Run the pair while ``standby`` hears what the rovers send too (and says nothing: what it would
    send is dropped, as gcs.io.standby's gate does)."""
    real = pair.from_rovers

    def both(frames):
        standby.receive_batch([(pair.slot_of[sysid], frame, pair.t) for sysid, frame in frames])
        return real(frames)

    pair.from_rovers = both
    try:
        pair.run(pair.t + seconds)
    finally:
        pair.from_rovers = real


@pytest.fixture(scope="module")
def mid_mission():
    pair = StationPair()
    pair.run(4.0)
    pair.standby = fresh_station(pair)
    follow(pair, pair.standby, 1.0)
    assert pair.fleet.mission_start_s is not None and pair.standby.fleet.mission_start_s is None
    return pair


def test_export_is_read_only(mid_mission):
    """Exporting is read-only: the exporter's own mission goes on untouched."""
    pair = mid_mission
    before = (pair.fleet.mission_start_s, pair.fleet.phase.copy(), pair.fleet.last_cmd_v.copy())
    pair.station.export_mission(pair.t)
    assert pair.fleet.mission_start_s == before[0]
    assert (pair.fleet.phase == before[1]).all() and (pair.fleet.last_cmd_v == before[2]).all()


def test_a_taking_over_station_resumes_the_same_mission_at_the_same_progress(mid_mission):
    pair = mid_mission
    t_export = pair.t
    state = json.loads(json.dumps(pair.station.export_mission(t_export, epoch=7)))  # as it travels: JSON
    assert state["t_s"] == pytest.approx(t_export - pair.fleet.mission_start_s)
    last_v = pair.fleet.last_cmd_v.copy()
    assert np.all(last_v > 1.0)  # driving
    new = pair.standby
    new.import_mission(state, t_export + 0.5, advance_s=0.5)  # 0.5 s later: the rovers coasted meanwhile
    take_over(pair, new)
    assert [new.fleet.phase_of(i) for i in range(3)] == [Phase.ACTIVE] * 3  # no new bring-up, no re-arming
    prog = new.mission.progress(t_export + 0.5)
    assert prog["t_s"] == pytest.approx(state["t_s"] + 0.5)
    assert prog["s_ref"] == pytest.approx(state["s_ref"] + SC.v_d * 0.5)
    pair.t = t_export + 0.4  # the next tick at t_export + 0.5
    sp = pair.step()
    assert sp.send_mask.all()  # the first tick after the import already commands every rover
    # the acceleration limits continue from what the rovers were commanded, not from standstill
    np.testing.assert_allclose(new.fleet.last_cmd_v, last_v, atol=SC.actuator.max_accel * 0.5 + 0.5)
    err_0 = _max_slot_error(new)
    pair.run(pair.t + 5.0)
    assert new.fleet.mission_time_s == pytest.approx(state["t_s"] + 0.5 + 5.0, abs=0.2)
    # the formation goes on converging from where it was (the paper's start: far from the slots)
    assert _max_slot_error(new) < err_0


def test_without_the_state_a_restarted_station_starts_a_new_mission(mid_mission):
    """The counterfactual: the same fresh station without an import brings the rovers up again and
    starts mission time from zero at the rovers' current poses."""
    pair = mid_mission
    t_before = pair.fleet.mission_time_s
    take_over(pair, fresh_station(pair))
    pair.run(pair.t + 3.0)
    assert pair.fleet.mission_start_s is None or pair.fleet.mission_time_s < 3.0 < t_before


def _max_slot_error(station: Station) -> float:
    from gcs.fleet.formation_status import formation_status

    return max(e for e in formation_status(station.fleet)["error"] if e is not None)


def test_a_state_of_another_fleet_or_mission_is_refused(mid_mission):
    st = mid_mission.station.export_mission(mid_mission.t)
    fleet = mid_mission.fleet
    check_fits(fleet, st)
    for bad, what in [(st | {"schema": "x/1"}, "schema"), (st | {"kind": "explore"}, "explore"),
                      (st | {"rovers": st["rovers"][:2]}, "rovers differ"),
                      (st | {"t_s": float("nan")}, "finite"),
                      (st | {"rovers": [r | {"phase": "FLYING"} for r in st["rovers"]]}, "FLYING")]:
        with pytest.raises(MissionStateError, match=what):
            check_fits(fleet, bad)


def test_encode_decode_and_junk():
    st = {"schema": "mission-state/1", "epoch": 3, "kind": "formation", "t_s": None, "s_ref": None, "rovers": []}
    got = decode(encode(st, 12.5, "gcs-a"))
    assert got["wall_s"] == 12.5 and got["instance"] == "gcs-a" and got["epoch"] == 3
    for junk in (b"\xff", b"[]", b'{"schema": "mission-state/1"}', b"{"):
        with pytest.raises(MissionStateError):
            decode(junk)
