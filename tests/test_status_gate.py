"""gcs.io.status_gate: the fleet status is built at the status rate while a subscriber matches the
status key, else once every UNWATCHED_S; a publisher that cannot tell: always."""

from __future__ import annotations

from gcs.io.status_gate import StatusGate


class Pub:
    def __init__(self, matching):
        self.matching = matching

    @property
    def matching_status(self):
        if isinstance(self.matching, Exception):
            raise self.matching
        return self.matching


def test_built_every_time_while_watched_and_rarely_otherwise():
    pub = Pub(True)
    g = StatusGate(pub, unwatched_s=5.0)
    assert all(g.due(t * 0.5) for t in range(10))  # 2 Hz while someone subscribes
    pub.matching = False
    built = [t * 0.5 for t in range(10, 40) if g.due(t * 0.5)]
    assert built == [5.0, 10.0, 15.0]  # the first at once, then every 5 s
    assert g.skipped == 27
    pub.matching = True
    assert g.due(20.0)  # a subscriber appears: at the next interval


def test_a_publisher_that_cannot_tell_always_builds():
    g = StatusGate(Pub(RuntimeError("no matching")))
    assert all(g.due(float(t)) for t in range(5))
    assert g.skipped == 0
