"""fleetbase.linger: SO_LINGER turned off on the process's sockets (zenoh sets 10 s on its links),
and why: with linger on, close() of a TCP socket whose data the peer does not take blocks the
closing thread (the rover site's router stalled that way during a cut: docs/multihost.md)."""

from __future__ import annotations

import socket
import struct
import sys
import threading

import pytest

from fleetbase.linger import LingerGuard, clear_linger, linger_of

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_LINGER through /proc: Linux only")


def _stuck_pair(linger_s: int):
    """A connected TCP client whose peer never reads, its send queue full (the peer's receive
    window is 0: nothing more leaves, as on a dead link), with SO_LINGER on for ``linger_s``."""
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    peer, _ = server.accept()
    for s in (client, peer):
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    client.setblocking(False)
    try:
        while True:
            client.send(b"x" * 65536)
    except BlockingIOError:
        pass
    client.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, linger_s))
    return server, client, peer


def test_a_sweep_turns_linger_off_wherever_it_is_on_also_when_set_later():
    a = socket.socket()
    b = socket.socket()
    try:
        a.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))
        assert linger_of(a.fileno()) == (1, 10)
        assert linger_of(b.fileno()) == (0, 0)
        guard = LingerGuard()
        assert guard.sweep() >= 1
        assert linger_of(a.fileno())[0] == 0 and linger_of(b.fileno())[0] == 0
        assert guard.sweep() == 0  # nothing left to clear
        a.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))  # set later (zenoh: after TLS)
        assert guard.sweep() == 1 and linger_of(a.fileno())[0] == 0
        a.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))
        assert clear_linger(a.fileno()) and linger_of(a.fileno())[0] == 0
        r, w = socket.socketpair()
        with r, w:
            assert linger_of(r.fileno()) == (0, 0) and not clear_linger(r.fileno())
        with open(__file__) as f:
            assert linger_of(f.fileno()) is None and not clear_linger(f.fileno())  # not a socket
    finally:
        a.close()
        b.close()


def test_close_of_a_stuck_socket_blocks_with_linger_and_returns_at_once_after_the_guard():
    """The counterfactual: the same stuck socket (SO_LINGER 8 s) closed in a thread: with linger on,
    close() is still blocked 1.5 s later (the peer then goes, which ends it); after one sweep of
    the guard it returns long before the linger time."""
    results = {}
    for name, guarded in (("linger", False), ("guarded", True)):
        server, client, peer = _stuck_pair(8)
        try:
            if guarded:
                LingerGuard().sweep()
            t = threading.Thread(target=client.close)
            t.start()
            t.join(1.5 if not guarded else 6.0)
            results[name] = t.is_alive()
        finally:
            peer.close()  # a reset from the peer ends a lingering close
            server.close()
            t.join(10.0)
    assert results == {"linger": True, "guarded": False}, results
