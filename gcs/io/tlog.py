"""MAVLink frame splitting and the .tlog writer (MAVProxy / MAVExplorer format).

A .tlog is a sequence of records: an 8-byte big-endian unsigned timestamp in
microseconds since the Unix epoch, then one raw MAVLink frame. Readers
(pymavlink ``mavlogfile``, MAVExplorer) expect exactly one frame per record, so
samples that carry several frames are split first (``FrameSplitter``).
"""

from __future__ import annotations

import os
import struct
import threading
import time
from collections import deque
from pathlib import Path

_V2, _V1 = 0xFD, 0xFE
_SIGNED = 0x01


class FrameSplitter:
    """Cut a byte stream into whole MAVLink 1/2 frames by their length fields
    (no CRC check: the codec does that). Bytes before a start marker are
    skipped. ``stream=True`` keeps a partial frame for the next call (TCP,
    serial); otherwise leftovers of a datagram are discarded."""

    def __init__(self, stream: bool = False) -> None:
        self.stream = stream
        self._buf = bytearray()
        self.skipped_bytes = 0

    def split(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        frames: list[bytes] = []
        i, n = 0, len(buf)
        while i < n:
            b = buf[i]
            if b == _V2:
                if n - i < 3:
                    break
                size = 12 + buf[i + 1] + (13 if buf[i + 2] & _SIGNED else 0)
            elif b == _V1:
                if n - i < 2:
                    break
                size = 8 + buf[i + 1]
            else:
                i += 1
                self.skipped_bytes += 1
                continue
            if n - i < size:
                break
            frames.append(bytes(buf[i:i + size]))
            i += size
        if self.stream:
            del buf[:i]
        else:
            self.skipped_bytes += n - i
            buf.clear()
        return frames


class TlogWriter:
    """Append frames with their wall-clock timestamp; rotate by size, cap the total, survive a
    full or read-only disk. Thread-safe (frames in and out may be written from different threads).

    Records are buffered and written with one ``os.write`` per batch (at ``buffer_bytes`` or every
    ``flush_every_s``), so the file only ever ends on a whole record: a write that fails half-way
    is cut back to the last whole batch (``ftruncate``).

    Rotation: when the current file (always ``path``) would pass ``segment_bytes`` it is renamed to
    ``<stem>.<k><suffix>`` (k counts up: sorting by k is time order) and a new ``path`` is started;
    then the oldest rotated segments are deleted while all of them together pass ``total_bytes``.

    A write error (ENOSPC, EROFS, EIO...) never reaches the caller: writing pauses, the frames
    meanwhile are counted as lost, and a *gap* ``{start_s, end_s, frames_lost, cause}`` is recorded
    (``gaps``, ``gaps_total``); every ``retry_s`` (doubling to ``retry_max_s``) the writer tries
    again, in a new segment (the old file may end damaged where the disk filled up). ``on_fault(exc)``
    / ``on_resume()`` tell the owner (gcs run's fault boundary: an alarm in fleet status).
    """

    def __init__(self, path: str | Path, *, segment_bytes: int | None = None, total_bytes: int | None = None,
                 buffer_bytes: int = 1 << 16, flush_every_s: float = 0.5, retry_s: float = 1.0,
                 retry_max_s: float = 30.0, on_fault=None, on_resume=None, clock=time.monotonic,
                 wall=time.time) -> None:
        self.path = Path(path)
        self.segment_bytes, self.total_bytes = segment_bytes, total_bytes
        self.buffer_bytes, self.flush_every_s = int(buffer_bytes), float(flush_every_s)
        self.retry_s, self.retry_max_s = float(retry_s), float(retry_max_s)
        self.on_fault, self.on_resume = on_fault, on_resume
        self._clock, self._wall = clock, wall
        self._lock = threading.Lock()
        self._buf = bytearray()
        self._buf_frames = 0
        self.frames = 0          # frames written (in a file)
        self.frames_lost = 0     # frames dropped while paused
        self.rotations = 0
        self.deleted = 0         # old segments removed by the cap
        self.gaps: deque[dict] = deque(maxlen=20)
        self.gaps_total = 0
        self._gap: dict | None = None
        self._backoff_s = 0.0
        self._retry_at = 0.0
        self._next_flush = clock() + self.flush_every_s
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._k = max((k for k, _ in self.segments()), default=0)
        self._fd: int | None = None
        self._open()  # errors at start reach the caller (gcs run refuses to start)

    # -------------------------------------------------------------- files

    def segments(self) -> list[tuple[int, Path]]:
        """The rotated segments (k, path), oldest first (the current file ``path`` not included)."""
        out = []
        for p in self.path.parent.glob(f"{glob_escape(self.path.stem)}.*{glob_escape(self.path.suffix)}"):
            mid = p.name[len(self.path.stem) + 1:len(p.name) - len(self.path.suffix)]
            if mid.isdigit():
                out.append((int(mid), p))
        return sorted(out)

    def _open(self) -> None:
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self._size = os.fstat(self._fd).st_size

    def _close_fd(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def _rotate(self) -> None:
        self._close_fd()
        if self.path.exists() and self.path.stat().st_size > 0:
            self._k += 1
            os.replace(self.path, self.path.with_name(f"{self.path.stem}.{self._k}{self.path.suffix}"))
            self.rotations += 1
        self._open()
        if self.total_bytes is not None:
            segs = self.segments()
            total = sum(p.stat().st_size for _, p in segs)
            while segs and total > self.total_bytes:
                _, p = segs.pop(0)
                total -= p.stat().st_size
                p.unlink()
                self.deleted += 1

    # -------------------------------------------------------------- writing

    def write(self, frames, time_s: float) -> None:
        stamp = struct.pack(">Q", int(time_s * 1e6))
        with self._lock:
            if self._fd is None and self._gap is None:
                return  # closed
            buf = self._buf
            n = 0
            for fr in frames:
                buf += stamp
                buf += fr
                n += 1
            self._buf_frames += n
            if len(buf) >= self.buffer_bytes or self._clock() >= self._next_flush:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._next_flush = self._clock() + self.flush_every_s
        if not self._buf:
            return
        if self._gap is not None:
            if self._clock() < self._retry_at:
                self._drop_buffer()
                return
            try:
                self._rotate()  # a new segment after a gap: the old file may end damaged
            except OSError as exc:
                self._failed(exc)
                return
        if self.segment_bytes is not None and self._size > 0 and self._size + len(self._buf) > self.segment_bytes:
            try:
                self._rotate()
            except OSError as exc:
                self._failed(exc)
                return
        done, exc = self._write_all()
        if exc is not None:
            if done:
                try:
                    os.ftruncate(self._fd, self._size)  # cut the half-written batch: whole records only
                except OSError:
                    pass
            self._failed(exc)
            return
        self._size += done
        self.frames += self._buf_frames
        self._buf.clear()
        self._buf_frames = 0
        if self._gap is not None:
            self._resumed()

    def _write_all(self) -> tuple[int, OSError | None]:
        done = 0
        with memoryview(self._buf) as data:
            try:
                while done < len(data):
                    done += os.write(self._fd, data[done:])
            except OSError as exc:
                err = exc.with_traceback(None)  # its frames would keep a view of the buffer alive
            else:
                err = None
        return done, err

    def _drop_buffer(self) -> None:
        self.frames_lost += self._buf_frames
        if self._gap is not None:
            self._gap["frames_lost"] += self._buf_frames
        self._buf.clear()
        self._buf_frames = 0

    def _failed(self, exc: OSError) -> None:
        if self._gap is None:
            self._gap = {"start_s": round(self._wall(), 3), "end_s": None, "frames_lost": 0,
                         "cause": f"{type(exc).__name__}: {exc.strerror or exc}"}
            self._backoff_s = self.retry_s
        else:
            self._backoff_s = min(self.retry_max_s, self._backoff_s * 2.0)
        self._retry_at = self._clock() + self._backoff_s
        self._drop_buffer()
        self._close_fd()
        if self.on_fault is not None:
            self.on_fault(exc)

    def _resumed(self) -> None:
        gap, self._gap = self._gap, None
        gap["end_s"] = round(self._wall(), 3)
        self.gaps.append(gap)
        self.gaps_total += 1
        if self.on_resume is not None:
            self.on_resume()

    @property
    def paused(self) -> bool:
        return self._gap is not None

    def status(self) -> dict:
        with self._lock:
            return {"path": str(self.path), "frames": self.frames, "frames_lost": self.frames_lost,
                    "bytes": self._size if self._fd is not None else None, "rotations": self.rotations,
                    "deleted_segments": self.deleted, "paused": self._gap is not None,
                    "gap": None if self._gap is None else dict(self._gap), "gaps": list(self.gaps),
                    "gaps_total": self.gaps_total}

    def flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def close(self) -> None:
        with self._lock:
            if self._gap is not None:
                self._retry_at = 0.0  # one last try
            self._flush_locked()
            self._close_fd()
            self._gap = None


def glob_escape(s: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in s)


def read_tlog(path: str | Path) -> list[tuple[int, bytes]]:
    """(timestamp_us, frame) records of a .tlog written by TlogWriter (for tests and tools)."""
    data = Path(path).read_bytes()
    out, i = [], 0
    while i + 8 < len(data):
        (ts,) = struct.unpack(">Q", data[i:i + 8])
        fr = FrameSplitter().split(data[i + 8:i + 8 + 280])
        if not fr:
            raise ValueError(f"{path}: no MAVLink frame at offset {i + 8}")
        out.append((ts, fr[0]))
        i += 8 + len(fr[0])
    return out
