"""The loop's inputs stage counts every batch it applies: a flush in a pass that took nothing new
(what earlier passes took, applied when FLUSH_S is up) is inputs time and its events count
(before: neither, so events per tick and the inputs stage read low; docs/scale.md, Session 3)."""

from __future__ import annotations

import time
from types import SimpleNamespace

from fleetbase.queues import BoundedQueue
from gcs.io import service
from gcs.io.stats import LoopStats


class Receiver:
    def __init__(self, batches):
        self.batches = list(batches)

    def take(self, limit):
        return self.batches.pop(0) if self.batches else ([], [])


class Station:
    def __init__(self, counts):
        self.counts, self.fed, self.has_pending = counts, [], False

    def feed_batch(self, links, datas, now):
        self.fed += datas
        self.has_pending = True

    def flush(self):
        self.counts["events"] += len(self.fed)
        self.fed, self.has_pending = [], False
        return ()


def test_a_flush_in_a_pass_without_new_items_is_counted():
    counts = {"events": 0}
    sh = service._Shell.__new__(service._Shell)
    now = time.monotonic()
    sh.fleet = SimpleNamespace(counts=counts)
    sh.receivers = [Receiver([([0, 1, 2], [b"a", b"b", b"c"])])]
    sh.inbox, sh.operator, sh.tlog, sh.standby = BoundedQueue(16), None, None, None
    sh.host_senders, sh.host_out = [], {}  # no rover hosts (gcs.io.service: host links)
    sh.station, sh.stats = Station(counts), LoopStats()
    sh.t0, sh.factor, sh.drained = now, 1.0, now
    sh.taken_links, sh.taken_datas, sh.taken_now = [], [], []
    sh.next_flush = now + 60.0  # the first pass takes the samples but does not apply them yet
    sh.inputs(time.monotonic(), now + 60.0)
    assert counts["events"] == 0 and sh.taken_links
    sh.next_flush = 0.0  # FLUSH_S is up: the next pass applies them, taking nothing new
    sh.inputs(time.monotonic(), now + 60.0)
    assert counts["events"] == 3
    assert sh.stats.events == 3  # counted in the stage
