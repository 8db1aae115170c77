"""Sans-I/O MAVLink codec: bytes in, events out; values in, bytes out.

One :class:`MavCodec` per link (per byte stream) and per source identity. It
wraps the generated ``MAVLink`` class of the project dialect
(``protocols/mavlink/fleet_v20.py``, a superset of common.xml) with no file:
nothing here touches a socket, the clock or the environment, and ``mavutil``
is never imported (it sets ``MAVLINK_DIALECT`` in ``os.environ``).

``feed(data)`` returns a list of frozen event dataclasses (see ``EVENT_TYPES``)
and never raises on peer input: everything the peer got wrong is dropped and
counted in :attr:`MavCodec.counters`:

=================  ============================================================
counter            what was dropped
=================  ============================================================
``bad_crc``        a candidate frame whose checksum did not match
``bad_frame``      a frame that failed otherwise (bad incompat flags, signature,
                   payload that does not unpack)
``garbage_bytes``  bytes skipped while looking for a frame start (a count of
                   bytes, not of frames)
``truncated``      a frame cut off at the end of a datagram (datagram mode only;
                   on a byte stream a cut frame shows up as ``bad_crc``)
``unknown_id``     a frame whose message id is not in the dialect (its CRC
                   cannot be checked, so its bytes are consumed as a frame)
``other_target``   a frame addressed (``target_system`` != 0) to a system this
                   codec does not accept
``invalid_value``  a frame whose values are not usable: NaN/inf or out-of-range
                   setpoints, latitudes outside +-90 deg, ...
``ignored``        a valid frame of a type outside the profile (counted per
                   type in :attr:`MavCodec.ignored_types`)
``unsigned``       with signing on (``signing``): a frame without a signature
``bad_signature``  ... a frame not signed with our key
``replayed``       ... a signed frame whose timestamp is not above its stream's last
``old_timestamp``  ... a new stream more than a minute behind our timestamp
``invalid_beams``  single OBSTACLE_DISTANCE readings (not frames) that are
                   impossible (below min_distance, above max_distance + 1 and
                   not UINT16_MAX); they are decoded as NaN (unknown), the rest
                   of the frame is kept. Not part of ``dropped``.
=================  ============================================================

After a bad CRC the parser rescans the rejected bytes from the second byte on,
so a stray 0xFD in line noise does not swallow the good frames behind it.

Encoder helpers return the bytes of one MAVLink 2 frame with this codec's
system/component id and its own sequence counter. They raise ``ValueError``
when *we* ask for something that cannot be sent (NaN setpoint, out-of-range
ids): that is a bug on our side, not peer junk.

Not thread-safe: feed and encode from one thread (hand bytes over with a queue).

The package, by concern (every public name is importable from ``protocols.codec``):

=================  ============================================================
``events``         the frozen event dataclasses and ``CodecCounters``
``decode``         message -> event converters and their dispatch table
``receive``        bytes -> messages: pymavlink's parser, its repairs, counters
``fastpath``       struct decoding and packing of the three per-tick frames
``encode``         packing and the checks every encoder shares, HEARTBEAT
``encode_gcs``     what a ground station sends (commands, setpoints)
``encode_rover``   what a vehicle sends (telemetry, acks, sensor reports)
``signing``        MAVLink 2 signing: the signature block, its check, replay protection
``mavcodec``       ``MavCodec``: one object with all of the above
=================  ============================================================
"""

from __future__ import annotations

from .events import (
    EVENT_TYPES,
    OBSTACLE_DISTANCE_LEN,
    OBSTACLE_DISTANCE_UNKNOWN_CM,
    Attitude,
    CodecCounters,
    CommandAck,
    CommandLong,
    EkfStatus,
    Event,
    GlobalPosition,
    Heartbeat,
    LocalPosition,
    MineDetectorScan,
    ObstacleDistance,
    ParamValue,
    PositionTargetLocalNed,
    SetMode,
    SetupSigning,
    StatusText,
    SysStatus,
)
from .mavcodec import MavCodec
from .signing import Signing

__all__ = [
    "MavCodec",
    "Signing",
    "CodecCounters",
    "Heartbeat",
    "GlobalPosition",
    "LocalPosition",
    "Attitude",
    "SysStatus",
    "StatusText",
    "CommandLong",
    "CommandAck",
    "SetMode",
    "SetupSigning",
    "PositionTargetLocalNed",
    "MineDetectorScan",
    "ObstacleDistance",
    "ParamValue",
    "EkfStatus",
    "OBSTACLE_DISTANCE_LEN",
    "OBSTACLE_DISTANCE_UNKNOWN_CM",
    "Event",
    "EVENT_TYPES",
]
