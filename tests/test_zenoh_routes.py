"""gcs.io.zenoh_routes: the GCS declares every Zenoh rover's up key in its session (so Zenoh routes
their samples from its cache: docs/scale.md, Session 3), undeclares them on close, and a key it
cannot declare costs a warning, never the service."""

from __future__ import annotations

from gcs.io.zenoh_routes import RouteKeys
from protocols import keys


class FakeSession:
    def __init__(self, fail_on=()):
        self.declared, self.undeclared, self.fail_on = [], [], set(fail_on)

    def declare_keyexpr(self, key):
        if key in self.fail_on:
            raise RuntimeError("no")
        self.declared.append(key)
        return ("ke", key)

    def undeclare(self, obj):
        self.undeclared.append(obj[1])


def test_every_up_key_is_declared_and_undeclared_on_close():
    s = FakeSession()
    rk = RouteKeys(s, [("b0", 1), ("b0", 2), ("b1", 1)])
    assert s.declared == [keys.mavlink_up("b0", 1), keys.mavlink_up("b0", 2), keys.mavlink_up("b1", 1)]
    assert len(rk) == 3
    rk.close()
    assert s.undeclared == s.declared
    rk.close()  # idempotent
    assert len(s.undeclared) == 3


def test_a_key_that_cannot_be_declared_is_skipped(caplog):
    bad = keys.mavlink_up("b0", 2)
    s = FakeSession(fail_on={bad})
    rk = RouteKeys(s, [("b0", 1), ("b0", 2)])
    assert len(rk) == 1 and bad not in s.declared
    assert "could not declare" in caplog.text

