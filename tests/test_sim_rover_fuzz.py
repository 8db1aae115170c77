"""Hypothesis: arbitrary byte streams thrown at the simulated rover's MAVLink input
never raise, are counted, and leave the rover able to obey a valid command."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import profile as P
from protocols.codec import CommandAck, MavCodec
from sim.rover_endpoint import RoverFleet


@settings(max_examples=150, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=400), min_size=1, max_size=12), st.booleans())
def test_arbitrary_bytes_at_the_rover_never_raise(chunks, per_rover_link):
    fleet = RoverFleet([1, 2], [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0)], now_s=100.0)
    gcs = MavCodec(system_id=255, component_id=190, datagrams=True)
    t = 100.0
    via = 1 if per_rover_link else None
    for c in chunks:
        t += 0.01
        fleet.receive(c, t, via=via)
        fleet.tick(t)
    # a valid command still works afterwards, on a fresh datagram
    out = fleet.receive(gcs.arm(target_system=1), t + 0.01, via=via)
    acks = [e for _, b in out for e in gcs.feed(b) if isinstance(e, CommandAck)]
    assert (acks[-1].command, acks[-1].result) == (400, P.MavResult.ACCEPTED)
    counters = fleet.link_counters()
    total = sum(sum(v for k, v in c.items() if isinstance(v, int)) for c in counters.values())
    assert total >= 1  # at least the valid frame was counted; junk adds to the fault counters


def test_junk_is_counted_not_silent():
    fleet = RoverFleet([1], [(0.0, 0.0, 0.0)], now_s=0.0)
    rng = np.random.default_rng(3)
    for k in range(50):
        fleet.receive(rng.integers(0, 256, 200, dtype=np.uint8).tobytes(), 0.01 * k)
    c = fleet.link_counters()["shared"]
    assert c["garbage_bytes"] + c["bad_crc"] + c["truncated"] + c["unknown_id"] > 0
