"""Bytes -> events: pymavlink's parser with the surgery that makes it robust
(reset after junk, rescan a rejected frame from its second byte, datagram
mode), the fast path in front of it, the target check, dispatch through
``decode.DECODERS`` and the counters of everything the peer got wrong."""

from __future__ import annotations

import struct

from protocols.mavlink import fleet_v20 as _d

from .decode import COUNTING_DECODERS, DECODERS, Invalid
from .events import COUNTER_NAMES, CodecCounters, Event
from .fastpath import decode_fast


class Receiver:
    """The receiving side of ``MavCodec`` (a mixin): needs ``self._parser`` (a
    robust-parsing pymavlink ``MAVLink``), ``self._n`` and ``self._ignored_types``
    (Counters), ``self.accept_targets``, ``self.datagrams``, ``self.fast_path`` and
    ``self.signing`` (a ``signing.Signing`` or None) with ``self.signing_space``."""

    #: ``(LinkTally, row)``: frames / events a whole-inbox walk counted column-wise (protocols.codec.tally),
    #: folded into the counters before they are read; None: counted here only
    _tally = None

    def _fold(self) -> None:
        t = self._tally
        if t is not None:
            t[0].fold(t[1])

    @property
    def counters(self) -> CodecCounters:
        self._fold()
        return CodecCounters(**{k: self._n[k] for k in CodecCounters.__dataclass_fields__})

    def counters_dict(self) -> dict[str, int]:
        """``counters`` as a plain dict plus ``"dropped"`` (what the fleet status
        carries per link), without building the dataclass snapshot: ~5x cheaper,
        which counts for 1000 links twice a second."""
        self._fold()
        get = self._n.get  # .get: Counter[k] of an absent key goes through a Python __missing__
        out = {k: get(k, 0) for k in COUNTER_NAMES}
        out["dropped"] = (out["bad_crc"] + out["bad_frame"] + out["truncated"] + out["unknown_id"]
                          + out["other_target"] + out["invalid_value"] + out["unsigned"] + out["bad_signature"]
                          + out["replayed"] + out["old_timestamp"])
        return out

    def counter_items(self):
        """The nonzero counters as (name, count) pairs (a big fleet's status column-wise)."""
        self._fold()
        return self._n.items()

    @property
    def dropped(self) -> int:
        """``counters.dropped`` without building the snapshot."""
        n = self._n
        return (n["bad_crc"] + n["bad_frame"] + n["truncated"] + n["unknown_id"] + n["other_target"]
                + n["invalid_value"] + n["unsigned"] + n["bad_signature"] + n["replayed"] + n["old_timestamp"])

    @property
    def ignored_types(self) -> dict[str, int]:
        """Valid frames outside the profile, by message name (e.g. PARAM_REQUEST_LIST)."""
        return dict(self._ignored_types)

    @property
    def pending_bytes(self) -> int:
        """Bytes held back waiting for the rest of a frame (stream mode)."""
        return self._parser.buf_len()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Event]:
        """Parse bytes; return the events they complete, in order. Never raises
        on bad input (see the counters)."""
        events: list[Event] = []
        data = bytes(data)
        if self.fast_path and not self._parser.buf_len():
            signing = self.signing
            used = decode_fast(data, self._deliver, events, None if signing is None else self._signature_drop)
            if used == len(data):
                return events
            data = data[used:]
        self._parse(data, events)
        if self.datagrams and self._parser.buf_len():
            # A frame start whose frame did not fit in the datagram: either a
            # cut frame or a false start in junk. Drop its first byte and rescan
            # the rest, until the datagram is used up.
            self._n["truncated"] += 1
            while self._parser.buf_len():
                p = self._parser
                rest = bytes(p.buf[p.buf_index + 1 :])
                self._reset_parser()
                self._parse(rest, events)
            self._reset_parser()
        return events

    def _parse(self, chunk: bytes, events: list[Event]) -> None:
        parser = self._parser
        while True:
            try:
                msg = parser.parse_char(chunk)
            except (_d.MAVError, struct.error, IndexError, ValueError, TypeError, UnicodeDecodeError):
                # robust_parsing turns decode errors into BAD_DATA; anything that
                # still escapes pymavlink is peer junk as well: reset and go on.
                self._n["bad_frame"] += 1
                self._reset_parser()
                msg = None
            chunk = b""
            if msg is None:
                return
            self._handle(msg, events)

    def _reset_parser(self) -> None:
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = _d.HEADER_LEN_V1 + 2
        p.have_prefix_error = False

    def _rescan_from(self, rejected: bytes) -> None:
        """Put the bytes of a rejected frame (minus its first byte) back in front
        of the parser's buffer, so a frame start hidden inside is found."""
        p = self._parser
        rest = p.buf[p.buf_index :]
        p.buf = bytearray(rejected[1:]) + rest
        p.buf_index = 0
        p.expected_length = _d.HEADER_LEN_V1 + 2

    def _handle(self, msg, events: list[Event]) -> None:
        n = self._n
        mid = msg.get_msgId()
        if mid == _d.MAVLINK_MSG_ID_BAD_DATA:
            reason = msg.reason
            if reason == "Bad prefix":
                n["garbage_bytes"] += len(msg.data)
                return
            if reason.startswith("invalid MAVLink CRC"):
                n["bad_crc"] += 1
            else:
                n["bad_frame"] += 1
            self._rescan_from(bytes(msg.data))
            return
        if mid == _d.MAVLINK_MSG_ID_UNKNOWN:
            n["unknown_id"] += 1
            return
        header = msg.get_header()
        src, comp = header.srcSystem, header.srcComponent
        if self.signing is not None and self._signature_drop(msg.get_msgbuf(), src, comp, mid):
            return
        self._deliver(mid, msg, src, comp, events)

    def _signature_drop(self, frame, src: int, comp: int, mid: int) -> bool:
        """True (counted by reason) when ``self.signing`` refuses the whole frame ``frame``."""
        reason = self.signing.check(frame, src, comp, mid, self.signing_space)
        if reason is None:
            return False
        n = self._n
        n["frames"] += 1
        n[reason] += 1
        return True

    def _deliver(self, mid: int, msg, src: int, comp: int, events: list[Event]) -> None:
        """A frame with a good CRC, decoded (by pymavlink or the fast path):
        target check, dispatch, counters. ``msg`` has the dialect's field names."""
        n = self._n
        n["frames"] += 1
        target = getattr(msg, "target_system", 0)
        if target and target not in self.accept_targets:
            n["other_target"] += 1
            return
        decoder = DECODERS.get(mid)
        if decoder is None:
            n["ignored"] += 1
            self._ignored_types[msg.get_type()] += 1
            return
        try:
            if mid in COUNTING_DECODERS:
                event = decoder(msg, src, comp, n)
            else:
                event = decoder(msg, src, comp)
        except Invalid:
            n["invalid_value"] += 1
            return
        n["events"] += 1
        events.append(event)
