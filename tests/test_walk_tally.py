"""The walk's frames / events counted column-wise (protocols.codec.tally.LinkTally, what a Station
uses) read back through the codecs exactly as the codecs counting frame by frame: over several
batches, read between them and not, with invalid values and damaged samples. A tally that counts an
invalid value as an event fails the comparison."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols.codec import batch_walk as bw
from protocols.codec.tally import LinkTally
from tests.test_batch_walk import any_sample, gcs_codecs, per_sample, steady

batches = st.lists(st.lists(st.tuples(st.integers(0, 2), any_sample), min_size=bw.WALK_MIN, max_size=24),
                   min_size=1, max_size=2)


class _EventsForAll(LinkTally):
    """Broken on purpose: every frame taken an event, invalid values too."""

    def add(self, taken, invalid):
        super().add(taken, None)


def _tallied(batches_, read_between, kind=LinkTally):
    a, b = gcs_codecs(), gcs_codecs()
    tally = kind(a)
    for inbox in batches_:
        links, datas = [k for k, _ in inbox], [d for _, d in inbox]
        bw.feed_inbox(a, links, datas, plain=True, tally=tally)
        per_sample(b, links, datas)
        if read_between:
            assert [c.counters for c in a] == [c.counters for c in b]
    return a, b


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(inboxes=batches, read_between=st.booleans())
def test_tallied_counters_are_the_codecs_counters(inboxes, read_between):
    a, b = _tallied(inboxes, read_between)
    assert [c.counters for c in a] == [c.counters for c in b]
    assert [c.counters_dict() for c in a] == [c.counters_dict() for c in b]
    assert [{k: v for k, v in c.counter_items() if v} for c in a] == [{k: v for k, v in c.counter_items() if v}
                                                                       for c in b]


def test_a_tally_that_counts_invalid_values_as_events_fails():
    """An ATTITUDE with a NaN yaw (the decoder refuses it: invalid_value, no event) in a steady inbox."""
    from protocols import profile as P
    from protocols.mavlink import fleet_v20 as _d

    links, datas = steady()
    mav = _d.MAVLink(None, 1, P.AUTOPILOT_COMPONENT_ID)
    datas[3] += bytes(_d.MAVLink_attitude_message(5, 0.0, 0.0, float("nan"), 0.0, 0.0, 0.0).pack(mav))
    inbox = [list(zip(links, datas))]
    a, b = _tallied(inbox, False)
    assert [c.counters for c in a] == [c.counters for c in b]
    assert a[links[3]].counters.invalid_value == 1
    a, b = _tallied(inbox, False, _EventsForAll)
    assert [c.counters for c in a] != [c.counters for c in b]
