"""Whether the fleet status is worth building now: a big fleet's status costs milliseconds of the
loop's CPU each time (the compact status at 1000 rovers ~4 ms per build, live), so it is built at
[fleet] status_rate_hz only while a subscriber matches its key (Zenoh's ``matching_status`` of the
status publisher: `gcs web`, `gcs status`, a standby), and otherwise once every UNWATCHED_S (so a
watcher that the matching status does not show, e.g. through a router that does not propagate
interest, still sees a recent status, and a tlog reader of the service logs sees it alive)."""

from __future__ import annotations

UNWATCHED_S = 5.0  # wall seconds between statuses while no subscriber matches


class StatusGate:
    def __init__(self, publisher, unwatched_s: float = UNWATCHED_S) -> None:
        self.pub, self.unwatched_s = publisher, float(unwatched_s)
        self.next_unwatched = -1.0  # monotonic time the next unwatched status is due
        self.skipped = 0  # statuses not built: nobody subscribed

    def watched(self) -> bool:
        try:
            st = self.pub.matching_status  # zenoh 1.x: a MatchingStatus (always truthy): its .matching
            return bool(getattr(st, "matching", st))
        except Exception:  # noqa: BLE001 - a publisher without it (older zenoh, a stub): always build
            return True

    def due(self, now_mono: float) -> bool:
        """Build and publish the status now? (called at the status rate)"""
        if self.watched():
            return True
        if now_mono >= self.next_unwatched:
            self.next_unwatched = now_mono + self.unwatched_s
            return True
        self.skipped += 1
        return False
