"""Hot standby (gcs.io.standby, fleetbase.fence): the election and the fence in memory, then one
fleet over the wire: router, three simulated rovers, two `gcs run` with one config (on loopback;
the bed's endpoints are parameters, tests/standby_bed.py, for network namespaces later)."""

from __future__ import annotations

import json
import re
import signal
import time
from contextlib import ExitStack

import pytest

from fleetbase.fence import Fence, decode_token, encode_token
from fleetbase.ports import free_port
from gcs.io.standby import ACTIVE, STANDBY, Election
from tests.helpers import wait_for
from tests.standby_bed import FLEET, SCENARIO, TIMEOUT_S, Bed, Statuses, kill, receipt_gaps


# ------------------------------------------------------------------ in memory

def test_fence_obeys_the_highest_epoch_only():
    f = Fence()
    assert f.accept(1, None)  # no pair has spoken: a plain ground station is obeyed
    a, b = encode_token(5, "gcs-a"), encode_token(6, "gcs-b")
    assert f.accept(1, a) and f.accept(1, b)
    assert not f.accept(1, a)  # the old active, still sending: dropped
    assert not f.accept(1, None)  # and nobody without a token any more
    assert not f.accept(1, b"junk")
    assert f.accept(1, b) and f.accept(2, a)  # per vehicle
    assert f.counts == {"stale_epoch": 1, "no_epoch": 1, "bad_token": 1, "epoch_changes": 1}
    assert decode_token(encode_token(6, "b")) == (6, "b")
    # two claims of the same epoch are ordered by the instance name, the same at every rover
    g = Fence()
    assert g.accept(1, encode_token(7, "b")) and not g.accept(1, encode_token(7, "a"))


def test_election_table():
    e = Election("b", takeover_s=1.0, started_s=0.0)
    e.token(5, "a", True)
    e.state_seen(5, "a", 0.5)
    assert e.decide(0.9, 0) is None  # start-up: waiting for the history
    assert e.decide(1.4, 0) is None  # an active with a token, its state 0.9 s old
    assert e.decide(1.6, 0) == ACTIVE and e.epoch == 6  # quiet for takeover_s: a hung or cut-off active
    assert e.decide(1.7, 0) is None
    e.state_seen(6, "a", 1.8)  # the old one, back, claimed the same epoch: "b" > "a", b stays
    assert e.decide(1.8, 0) is None
    e.state_seen(7, "c", 1.9)  # a newer one: step down at once
    assert e.decide(1.9, 0) == STANDBY and e.stepdowns == 1
    e.token(5, "a", False)
    e.token(7, "c", False)  # the newer one's token vanishes (a SIGKILL): take over without waiting
    assert e.decide(2.0, 0) == ACTIVE and e.epoch == 8
    g = Election("b", takeover_s=1.0, started_s=0.0)  # an active's states, its token not here yet (a mesh)
    for k in range(1, 15):
        g.state_seen(5, "a", 0.1 * k)
        assert g.decide(0.1 * k, 0) is None  # its states say it lives: no takeover
    assert g.decide(2.3, 0) is None and g.decide(2.5, 0) == ACTIVE  # silent for takeover_s: take over
    h = Election("a", takeover_s=1.0, started_s=0.0)  # an ex-active back from a partition
    assert h.decide(1.0, 0) == ACTIVE and h.epoch == 1
    h.token(9, "b", True)  # the newer active's token arrives before any of its states
    assert h.decide(5.0, 0) == STANDBY
    assert h.decide(5.1, 0) is None and h.decide(5.9, 0) is None  # it waits takeover_s for b's states
    f = Election("x", takeover_s=1.0, started_s=0.0)  # alone: active after the start-up wait
    assert f.decide(0.5, 123) is None and f.decide(1.0, 123) == ACTIVE and f.epoch == 123  # wall-clock ms


# ------------------------------------------------------------------ over the wire

@pytest.fixture(scope="module")
def bed(tmp_path_factory, fleet_secrets):
    tmp = tmp_path_factory.mktemp("standby")
    ep = f"tls/127.0.0.1:{free_port()}"
    with ExitStack() as stack:
        b = Bed(tmp, fleet_secrets, stack, ep, {"a": ep, "b": ep})
        b.procs.router(ep, fleet_secrets)
        b.rover_proc = b.rovers()
        b.active = None  # the active ground station a test leaves behind (the next one goes on from it)
        yield b


@pytest.mark.integration
def test_sigkill_of_the_active_the_standby_takes_over_before_any_rover_stops(bed):
    st = Statuses(bed.watch_status())
    a = bed.gcs("a")
    wait_for(lambda: st.active("gcs-a"), 180.0, "gcs-a active in the mission")
    b = bed.gcs("b")
    wait_for(lambda: "waiting" in bed.procs.log("gcs-b-0"), 180.0, "gcs-b up as standby")
    time.sleep(1.0)  # noqa: the mission runs on (a measurement window, not a wait for an outcome)
    assert "takes over" not in bed.procs.log("gcs-b-0")  # an active exists: b stays standby
    wait_for(lambda: any("gcs-b" in (s.get("standby") or {}).get("peers", ()) for _, s in st.drain()[-3:]), 20.0,
             "gcs-a's status listing its standby gcs-b")
    t_kill1 = kill(a)
    t1, st1 = wait_for(lambda: st.active("gcs-b", t_kill1), 10.0, "gcs-b active after the SIGKILL of gcs-a")
    time.sleep(1.0)  # noqa: measurement window after the takeover
    a2 = bed.gcs("a", run=1)  # the ex-active returns: as standby
    wait_for(lambda: "waiting" in bed.procs.log("gcs-a-1"), 180.0, "gcs-a back")
    time.sleep(1.2)  # noqa: longer than takeover_s: it would have taken over by now
    assert "takes over" not in bed.procs.log("gcs-a-1")
    t_kill2 = kill(b)
    t2, st2 = wait_for(lambda: st.active("gcs-a", t_kill2), 10.0, "gcs-a active again after the SIGKILL of gcs-b")
    time.sleep(1.0)  # noqa: measurement window
    bed.active = a2
    # the mission went on: same mission time line, not a new mission
    # (> 1 s: gcs-a had run the mission for over a second before the kill; a new mission would restart near 0)
    assert st2["mission"]["t_s"] > st1["mission"]["t_s"] > 1.0
    wait_for(lambda: bed.receipts.exists() and bed.receipts.stat().st_size > 0, 5.0, "receipts")
    time.sleep(1.2)  # noqa: the rovers flush their receipts every second
    gaps1 = receipt_gaps(bed.receipts, t_kill1 - 1.0, t1 + 1.0)
    gaps2 = receipt_gaps(bed.receipts, t_kill2 - 1.0, t2 + 1.0)
    rms = {"before": st.rms(t_kill1 - 1.0, t_kill1), "takeover1": st.rms(t_kill1, t_kill1 + 1.0),
           "takeover2": st.rms(t_kill2, t_kill2 + 1.0)}
    result = {"takeover1_s": round(t1 - t_kill1, 3), "takeover2_s": round(t2 - t_kill2, 3),
              "max_gap1_s": gaps1, "max_gap2_s": gaps2, "rms": rms}
    print("standby:", json.dumps(result))
    assert max(gaps1.values()) < TIMEOUT_S and max(gaps2.values()) < TIMEOUT_S, result
    assert "target not received" not in bed.procs.log("gcs-b-0") + bed.procs.log("gcs-a-1"), result


@pytest.mark.integration
def test_a_hung_active_is_replaced_fenced_off_and_steps_down(bed):
    """SIGSTOP of the active (hung, or cut off: its token stays until the router's lease ends):
    the standby takes over after takeover_s of silence, with a newer epoch; on SIGCONT the old
    active still believes it is active and sends with its old epoch until it hears the new
    one: the rovers drop those samples (fence, counted: next test), it steps down."""
    a = bed.active
    assert a is not None and a.poll() is None, "needs the active left by the SIGKILL test"
    st = Statuses(bed.watch_status())
    bed.b_proc = bed.gcs("b", run=1)
    wait_for(lambda: "waiting" in bed.procs.log("gcs-b-1"), 180.0, "gcs-b up as standby")
    time.sleep(1.0)  # noqa: measurement window before the fault
    t_stop = time.monotonic()
    a.send_signal(signal.SIGSTOP)
    try:
        t1, _ = wait_for(lambda: st.active("gcs-b", t_stop), 10.0, "gcs-b active while gcs-a hangs")
        time.sleep(1.0)  # noqa: measurement window after the takeover
    finally:
        a.send_signal(signal.SIGCONT)
    wait_for(lambda: "steps down" in bed.procs.log("gcs-a-1"), 30.0, "gcs-a stepping down after SIGCONT")
    # a partitioned old active that never hears the new one goes on sending with its old epoch: put
    # such samples ourselves (what they carry does not matter: the fence drops them before decoding)
    from fleetbase.fence import encode_token as token
    from protocols import keys

    z = bed.zenoh("gcs")
    bed.stale_put = [(s, token(1, "gcs-partitioned")) for s in (1, 2, 3)]
    for sysid, tok in bed.stale_put:
        z.put(keys.mavlink_down(FLEET, sysid), b"stale", attachment=tok)
    time.sleep(1.2)  # noqa: the returned ex-active stays standby meanwhile
    assert "takes over" not in bed.procs.log("gcs-a-1").split("steps down", 1)[1]
    gaps = receipt_gaps(bed.receipts, t_stop - 1.0, t1 + 1.0)
    result = {"takeover_s": round(t1 - t_stop, 3), "max_gap_s": gaps, "rms_before": st.rms(t_stop - 1.0, t_stop),
              "rms_takeover": st.rms(t_stop, t_stop + 1.0)}
    print("standby hang:", json.dumps(result))
    assert max(gaps.values()) < TIMEOUT_S, result
    from gcs.commands.demo import stop_process

    stop_process(a)  # a standby stopped cleanly (SIGTERM) leaves the rovers to the active: no HOLD from it
    log = bed.procs.log("gcs-a-1")
    assert "sent HOLD" not in log.split("steps down", 1)[1], log[-1500:]
    assert st.active("gcs-b", time.monotonic() - 0.5) or wait_for(lambda: st.active("gcs-b", time.monotonic() - 0.5),
                                                                   5.0, "gcs-b still active")


@pytest.mark.integration
def test_both_killed_a_restarted_one_resumes_the_mission_from_its_file(bed):
    """Both ground stations gone (the standby stopped, now the active SIGKILLed); one restarted alone resumes the same mission from its state
    file (kept current while it was standby), not a new one. Then the rovers' own counters over the
    whole module: the only setpoint timeouts are the three of this deliberate outage of both, and
    the fence dropped the hung active's samples of the previous test."""
    from gcs.commands.demo import stop_process

    st = Statuses(bed.watch_status())
    wait_for(lambda: st.active("gcs-b"), 10.0, "gcs-b active")
    t_before = max(s["mission"]["t_s"] for _, s in st.drain() if s["mission"]["t_s"] is not None)
    t_kill = kill(bed.b_proc)
    bed.gcs("a", run=2)
    t1, st1 = wait_for(lambda: st.active("gcs-a", t_kill), 180.0, "gcs-a active after the restart")
    log = bed.procs.log("gcs-a-2")
    assert "from the state file" in log, log[-2000:]
    assert st1["mission"]["t_s"] > t_before  # the same mission, on from where it was
    time.sleep(0.5)  # noqa: a status or two
    stop_process(bed.rover_proc)  # SIGTERM: the rovers log their counters
    rlog = bed.procs.log("rovers")
    m = re.search(r"setpoint timeouts (\d+); fence (\{.*\})", rlog)
    assert m, rlog[-2000:]
    fence = json.loads(m.group(2).replace("'", '"'))
    result = {"restart_to_active_s": round(t1 - t_kill, 3), "t_s_before": t_before, "t_s_after": st1["mission"]["t_s"],
              "rover_setpoint_timeouts": int(m.group(1)), "fence": fence}
    print("standby restart:", json.dumps(result))
    # the only timeouts are this deliberate outage of both, one per rover when it outlasted the rovers'
    # 3 s (none at any takeover); a restart quicker than 3 s leaves none at all
    outage_s = t1 - t_kill
    if outage_s > 3.5:
        assert int(m.group(1)) == 3, result
    elif outage_s < 2.5:
        assert int(m.group(1)) == 0, result
    else:
        assert int(m.group(1)) in (0, 1, 2, 3), result
    # every rover followed each of the four takeovers; the stale samples put in the hang test were dropped
    assert fence["epoch_changes"] >= 3 * 4 and fence["stale_epoch"] >= len(bed.stale_put), result


# ------------------------------------------------------------------ the [standby] table

def _cfg(tmp_path, extra: str, rovers: str = 'url = "zenoh://sec/1"', fleet: str = ""):
    from gcs.io.config import load_config

    (tmp_path / "standby.toml").write_text(SCENARIO)
    p = tmp_path / "fleet.toml"
    one = "".join(f'\n[[rovers]]\nrole = "{r}"\nurl = "zenoh://sec/{i + 1}"\n' for i, r in enumerate(("right", "left"), 1))
    p.write_text(f'[fleet]\nname = "sec"\nscenario = "standby.toml"\n{fleet}\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n'
                 f'[security]\ninsecure = true\n{extra}\n[[rovers]]\nrole = "leader"\n{rovers}\n{one}')
    return load_config(p)


@pytest.mark.parametrize("extra, rovers, message", [
    ("[standby]\ntakeover_s = 3.0", None, "standby.takeover_s"),
    ("[standby]\ninstance = \"a/b\"", None, "standby.instance"),
    ("[standby]\ntakeover = 1.0", None, "standby.takeover"),
    ("[standby]", 'url = "udp://127.0.0.1:14550"\nsysid = 1', "zenoh:// rovers only"),
    ("[standby]\n[map]\ncell_size = 1.0\narea_size = 100.0\npublish = false", None, "without \\[map\\]"),
])
def test_standby_config_errors_name_the_key(tmp_path, extra, rovers, message):
    from gcs.io.config import ConfigError

    with pytest.raises(ConfigError, match=message):
        _cfg(tmp_path, extra, *(() if rovers is None else (rovers,)))


def test_standby_takeover_must_beat_the_rovers_timeout_on_the_fleet_clock(tmp_path):
    from gcs.io.config import ConfigError

    with pytest.raises(ConfigError, match="time_factor"):
        _cfg(tmp_path, "[standby]\ntakeover_s = 0.5", fleet="time_factor = 10.0")


def test_standby_config_defaults(tmp_path):
    cfg = _cfg(tmp_path, '[standby]\nstate = "s.json"')
    assert cfg.standby.takeover_s == 1.0 and cfg.standby.state == tmp_path / "s.json"
    assert _cfg(tmp_path, "").standby is None
