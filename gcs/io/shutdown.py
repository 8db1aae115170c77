"""SIGINT / SIGTERM for `gcs run`: the stop flag is set even while the loop thread is blocked in
native code, and a process that still has not ended ``grace_s`` after the signal says where it
hung and exits.

Why: a Python signal handler runs only on the main thread, between bytecodes. zenoh-python runs
its blocking calls (a put with congestion control BLOCK, a query reply, a session close) with the
GIL released and leaves signals pending until the call returns ("Signals received by Python
interpreter while executing Rust code in allow_threads are not handled and kept as pending",
zenoh-python src/handlers.rs). A loop thread stuck in such a call never saw its stop flag: SIGTERM
did nothing. Here the C-level handler writes the signal number to a wakeup pipe
(``signal.set_wakeup_fd``) at once, and a small thread reading that pipe sets the flag and starts
the watchdog. The watchdog, ``grace_s`` later, logs every thread's stack (faulthandler) and ends
the process with exit code 3; the rovers then stop on their own setpoint timeout (3 s, ArduPilot's
GCS failsafe), as after a crash.
"""

from __future__ import annotations

import faulthandler
import logging
import os
import signal
import sys
import threading

log = logging.getLogger("gcs.run")

EXIT_HUNG = 3


class StopSignals:
    """Context manager: ``signals`` set ``stop``; ``got`` lists the signals received (by the Python
    handler, which runs once the main thread is back in Python)."""

    def __init__(self, stop: threading.Event, grace_s: float = 8.0,
                 signals=(signal.SIGINT, signal.SIGTERM)) -> None:
        self.stop, self.grace_s, self.signals = stop, float(grace_s), tuple(signals)
        self.got: list[int] = []
        self._old: dict = {}
        self._old_fd = -1
        self._r = self._w = -1
        self._watchdog: threading.Timer | None = None
        self.done = threading.Event()  # set on exit: the watchdog stands down

    def _on_signal(self, signum, _frame) -> None:
        # Only set the flag here: logging from a signal handler can raise (a reentrant write to
        # stderr when the signal lands inside another log call).
        self.got.append(signum)
        self.stop.set()

    def __enter__(self) -> StopSignals:
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)
        self._old = {s: signal.signal(s, self._on_signal) for s in self.signals}
        self._old_fd = signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)
        threading.Thread(target=self._read, name="stop signals", daemon=True).start()
        return self

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self._r, 64)
            except OSError:
                data = b""
            if not data:  # the write end closed (__exit__): this thread owns the read end
                os.close(self._r)
                return
            for signum in data:
                if signum not in self.signals:
                    continue
                self.stop.set()
                if self._watchdog is None and not self.done.is_set():
                    self._watchdog = threading.Timer(self.grace_s, self._hung, args=(signum,))
                    self._watchdog.daemon = True
                    self._watchdog.start()

    def _hung(self, signum: int) -> None:
        if self.done.is_set():
            return
        name = signal.Signals(signum).name
        log.error("still running %.1f s after %s: every thread's stack follows; exiting with code %d "
                  "(rovers stop on their setpoint timeout)", self.grace_s, name, EXIT_HUNG)
        try:
            faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
            sys.stderr.flush()
        finally:
            os._exit(EXIT_HUNG)

    def __exit__(self, *exc) -> None:
        self.stand_down()
        signal.set_wakeup_fd(self._old_fd)
        for s, h in self._old.items():
            signal.signal(s, h)
        os.close(self._w)

    def stand_down(self) -> None:
        """The service has finished closing: the watchdog must not fire any more."""
        self.done.set()
        if self._watchdog is not None:
            self._watchdog.cancel()
