"""MAVLink 2 message signing, sans-I/O: the signature block we append and the
check of the one a peer appended, with the replay protection of the MAVLink C
library (what ArduPilot runs).

A signed frame is a MAVLink 2 frame with ``incompat_flags`` bit 0x01 and 13
more bytes after its CRC::

    link_id (1) | timestamp (6, little endian, units of 10 us since 2015-01-01 UTC)
    | signature (6) = first 6 bytes of SHA-256(secret_key (32) + every byte of the
      frame before the signature: header, payload, CRC, link_id, timestamp)

The bytes are pymavlink's (``MAVLink_message.sign_packet``); the tests check
both our signatures and our verdicts against pymavlink.

One :class:`Signing` holds a key, our outgoing timestamp and the last timestamp
seen per incoming stream ``(link_id, sysid, compid)``. A process shares one
between its codecs (as ArduPilot shares one between its ports): all it sends
is in one timestamp order. A codec may name its own ``space`` of streams (the
ground station: one per link), so rover 1 of one Zenoh fleet and rover 1 of
another (each fleet is a sysid space of its own) are two streams, and a rover
heard on two links is still heard on both (the duplicate-sysid check).

Checking order is the C library's, not pymavlink's: signature first, then the
timestamp, and only a frame with a good signature moves a stream's timestamp
(pymavlink records the timestamp of a frame before it looks at the signature,
so one forged frame with a future timestamp would silence a stream). Verdicts,
each counted by the codec under this name when the frame is dropped:

=================  ============================================================
``unsigned``       no signature while one is required
``bad_signature``  the signature is not the key's (wrong key, altered bytes)
``replayed``       timestamp not above the last one of its stream
``old_timestamp``  a new stream whose timestamp is more than a minute behind ours
=================  ============================================================

Time is a parameter: the shell calls :meth:`Signing.advance` with the wall clock
(``time.time()``) so our timestamps follow it, never go backwards within a
process, and are above whatever a previous run of the process sent (restarts are
not replays). Each frame we sign takes the next timestamp (+1).
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Collection

#: incompat_flags bit of a signed frame
IFLAG_SIGNED = 0x01
#: bytes after the CRC of a signed frame: link_id, timestamp, signature
SIGNATURE_BLOCK_LEN = 13
#: 2015-01-01T00:00:00Z as a Unix time
EPOCH_2015_S = 1_420_070_400
#: timestamp units per second (10 us)
TICKS_PER_S = 100_000
#: a new stream more than this far behind our timestamp is refused (the C library's 6000 * 1000)
NEW_STREAM_MAX_AGE = 60 * TICKS_PER_S
#: what ArduPilot accepts unsigned on any port (SiK radios inject these): RADIO_STATUS, RADIO
UNSIGNED_ALLOWED_IDS = frozenset({109, 166})
#: reasons a frame is dropped, as the codec counts them
DROP_REASONS = ("unsigned", "bad_signature", "replayed", "old_timestamp")
KEY_LEN = 32

_TS_MAX = (1 << 48) - 1


def timestamp_at(wall_s: float) -> int:
    """The signing timestamp of a Unix time (10 us units since 2015-01-01)."""
    return max(0, int((wall_s - EPOCH_2015_S) * TICKS_PER_S))


def parse_key_hex(text: str) -> bytes:
    """A signing key written as 64 hex digits (one line, surrounding whitespace
    ignored) -> 32 bytes; ValueError saying what is wrong otherwise."""
    s = text.strip()
    if len(s) != 2 * KEY_LEN:
        raise ValueError(f"expected {2 * KEY_LEN} hex digits (a 32-byte key), got {len(s)} characters")
    try:
        key = bytes.fromhex(s)
    except ValueError:
        raise ValueError("not hex: expected 64 characters 0-9 a-f") from None
    return key


def key_to_hex(key: bytes) -> str:
    return check_key(key).hex()


def check_key(key: bytes) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_LEN:
        raise ValueError(f"a MAVLink signing key is {KEY_LEN} bytes")
    key = bytes(key)
    if key == bytes(KEY_LEN):
        raise ValueError("an all-zero signing key means 'signing off' to ArduPilot; use a random key")
    return key


#: a stream key's space as an int below this: the key is one int (``stream_key``)
INT_SPACES = 1 << 30


def stream_key(space, link_id: int, src: int, comp: int) -> int | tuple:
    """The key of an incoming signing stream in ``Signing.streams``: one int when ``space`` is an int
    in 0 .. INT_SPACES - 1 (a station's link index: protocols.codec.signing_batch computes the same ints
    for a whole batch with numpy), else the tuple ``(space, link_id, src, comp)``. The two forms never
    collide (an int is never equal to a tuple), and one stream always gets the same one."""
    if type(space) is int and 0 <= space < INT_SPACES:
        return ((space * 256 + link_id) * 256 + src) * 256 + comp
    return (space, link_id, src, comp)


class Signing:
    """Signing state of one process (or one link): the key, our link_id and
    outgoing timestamp, the incoming streams' last timestamps, and the policy.

    ``require``: drop frames without a signature (except the ids in
    ``allow_unsigned``, by default what ArduPilot lets through unsigned). False:
    unsigned frames are accepted (migration); signed ones are still checked.
    ``sign_outgoing``: sign what we send."""

    __slots__ = ("key", "link_id", "timestamp", "require", "sign_outgoing", "allow_unsigned", "streams", "_keyed")

    def __init__(self, key: bytes, *, link_id: int = 0, timestamp: int = 0, require: bool = True,
                 sign_outgoing: bool = True, allow_unsigned: Collection[int] = UNSIGNED_ALLOWED_IDS) -> None:
        self.key = check_key(key)
        # SHA-256 with the key already absorbed: a copy per frame is ~4x cheaper than a new hash object
        self._keyed = hashlib.sha256(self.key)
        if not 0 <= int(link_id) <= 255:
            raise ValueError(f"link_id must be 0..255, got {link_id!r}")
        self.link_id = int(link_id)
        self.timestamp = int(timestamp)
        self.require = bool(require)
        self.sign_outgoing = bool(sign_outgoing)
        self.allow_unsigned = frozenset(allow_unsigned)
        #: stream_key(space, link_id, sysid, compid) -> last accepted timestamp
        self.streams: dict[int | tuple, int] = {}

    def advance(self, wall_s: float) -> None:
        """Let our timestamp follow the wall clock (never backwards)."""
        ts = timestamp_at(wall_s)
        if ts > self.timestamp:
            self.timestamp = ts

    def signature(self, frame: bytes | bytearray) -> bytes:
        """The 13-byte block that signs ``frame`` (header with IFLAG_SIGNED set,
        payload, CRC), with the next timestamp; what pymavlink's sign_packet appends."""
        ts = self.timestamp
        self.timestamp = ts + 1
        block = ((ts & _TS_MAX) << 8 | self.link_id).to_bytes(7, "little")
        h = self._keyed.copy()
        h.update(frame)
        h.update(block)
        return block + h.digest()[:6]

    def check(self, frame: bytes | bytearray, src: int, comp: int, msgid: int, space=None) -> str | None:
        """None when the whole frame ``frame`` (signature block included when
        its incompat_flags say so) is acceptable, else the reason to drop it
        (one of DROP_REASONS). A good frame moves its stream's timestamp (in the
        codec's stream ``space``) and ours."""
        if frame[0] != 0xFD or not frame[2] & IFLAG_SIGNED:  # MAVLink 1 (0xFE) is never signed
            if self.require and msgid not in self.allow_unsigned:
                return "unsigned"
            return None
        h = self._keyed.copy()
        h.update(frame[:-6])
        if not hmac.compare_digest(h.digest()[:6], frame[-6:]):
            return "bad_signature"
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = stream_key(space, frame[-13], src, comp)
        last = self.streams.get(stream)
        if last is None:
            if ts + NEW_STREAM_MAX_AGE < self.timestamp:
                return "old_timestamp"
        elif ts <= last:
            return "replayed"
        self.streams[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        return None
