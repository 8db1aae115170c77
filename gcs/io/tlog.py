"""MAVLink frame splitting and the .tlog writer (MAVProxy / MAVExplorer format).

A .tlog is a sequence of records: an 8-byte big-endian unsigned timestamp in
microseconds since the Unix epoch, then one raw MAVLink frame. Readers
(pymavlink ``mavlogfile``, MAVExplorer) expect exactly one frame per record, so
samples that carry several frames are split first (``FrameSplitter``).
"""

from __future__ import annotations

import struct
import threading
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
    """Append frames with their wall-clock timestamp. Thread-safe (frames in
    and out are written from different threads)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab")
        self._lock = threading.Lock()
        self.frames = 0

    def write(self, frames, time_s: float) -> None:
        stamp = struct.pack(">Q", int(time_s * 1e6))
        with self._lock:
            if self._f is None:
                return
            for fr in frames:
                self._f.write(stamp)
                self._f.write(fr)
                self.frames += 1

    def flush(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None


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
