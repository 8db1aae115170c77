"""SO_LINGER off on this process's sockets, so that closing a dead Zenoh link never blocks a thread.

zenoh 1.x sets SO_LINGER to 10 s on every TCP and TLS link it opens (``TCP_LINGER_TIMEOUT`` /
``TLS_LINGER_TIMEOUT`` in zenoh-link-tcp / zenoh-link-tls: compile-time constants, not in its
config). When the lease closes a link whose peer went silent (a cut cable, a radio out of range)
the socket still holds unsent data, and Linux's close() then waits in ``sk_stream_wait_close``
until that data is acknowledged or the 10 s pass, non-blocking socket or not. zenoh drops the
socket on a thread of one of its runtimes, mostly a worker of the RX runtime (two by default). In a router with two dead
peer links both threads can block at once: the router then reads none of its links, its own
local clients' included, until the peer comes back or 10 s pass. Measured in the netns bed
(``bench/netstall.py``, docs/multihost.md); upstream: eclipse-zenoh/zenoh#2718, #1101, #2350.

:class:`LingerGuard` is a daemon thread that looks at ``/proc/self/fd`` every ``period_s`` and
turns SO_LINGER off on every socket descriptor that has it on (``setsockopt`` through libc on the
descriptor itself: socket options belong to the socket, the descriptor stays zenoh's). close()
then returns at once and the kernel delivers, or gives up on, the rest in the background, as it
does for any socket by default. Data in a dead link's socket is lost either way: zenoh has
already closed that transport and opens a new one on the redial. Linux only (elsewhere the guard
logs once and does nothing). No I/O but the process's own descriptor table.
"""

from __future__ import annotations

import ctypes
import logging
import os
import threading

log = logging.getLogger("fleetbase.linger")

SOL_SOCKET, SO_LINGER = 1, 13  # Linux values (asm-generic/socket.h)
FD_DIR = "/proc/self/fd"


class _Linger(ctypes.Structure):
    _fields_ = [("l_onoff", ctypes.c_int), ("l_linger", ctypes.c_int)]


_libc = None


def _lib():
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
    return _libc


def linger_of(fd: int) -> tuple[int, int] | None:
    """(on, seconds) of the socket behind ``fd``; None when it is not a socket (or is gone)."""
    value, size = _Linger(), ctypes.c_uint32(ctypes.sizeof(_Linger))
    if _lib().getsockopt(fd, SOL_SOCKET, SO_LINGER, ctypes.byref(value), ctypes.byref(size)) != 0:
        return None
    return value.l_onoff, value.l_linger


def clear_linger(fd: int) -> bool:
    """SO_LINGER off on the socket behind ``fd``; True when it was on (and is off now)."""
    now = linger_of(fd)
    if not now or not now[0]:
        return False
    off = _Linger(0, 0)
    return _lib().setsockopt(fd, SOL_SOCKET, SO_LINGER, ctypes.byref(off), ctypes.sizeof(off)) == 0


class LingerGuard:
    """A daemon thread clearing SO_LINGER on every socket of this process that has it on, every
    ``period_s`` (:meth:`sweep` is one pass). Every socket is looked at in every pass: zenoh sets the
    option only once a link's TLS handshake is done, a while after the descriptor appears.
    ``cleared``: how many sockets had it on."""

    def __init__(self, period_s: float = 0.2) -> None:
        self.period_s = float(period_s)
        self.cleared = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def sweep(self) -> int:
        """One pass over the descriptor table; the number of sockets whose linger it turned off."""
        try:
            fds = os.listdir(FD_DIR)
        except OSError:
            return 0
        n = 0
        for name in fds:
            try:
                if not os.readlink(f"{FD_DIR}/{name}").startswith("socket:"):
                    continue
            except OSError:
                continue  # closed meanwhile
            n += clear_linger(int(name))
        self.cleared += n
        return n

    def start(self) -> "LingerGuard":
        if not os.path.isdir(FD_DIR):
            log.info("no %s here: zenoh's links keep their 10 s SO_LINGER", FD_DIR)
            return self
        self.sweep()
        self._thread = threading.Thread(target=self._run, name="linger-guard", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            for _ in range(self.sweep()):
                log.debug("SO_LINGER turned off on a new socket (%d so far)", self.cleared)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
