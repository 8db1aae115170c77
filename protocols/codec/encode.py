"""The encoders' common part: packing a message with the codec's own sequence
counter (pymavlink, or struct for the per-tick frames), HEARTBEAT, and the
checks that raise ``ValueError`` when *we* ask for something that cannot be
sent (a bug on our side, not peer junk)."""

from __future__ import annotations

import math

from protocols.mavlink import fleet_v20 as _d

from .fastpath import declared_order, pack_fast
from .signing import Signing

def check_id(name: str, value: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 255:
        raise ValueError(f"{name} must be an int in 0..255, got {value!r}")
    return value


def check_finite(**values: float) -> None:
    for name, v in values.items():
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")


class Encoder:
    """Packing for the encoders (``GcsEncoder``, ``RoverEncoder``): needs
    ``self._packer`` (a pymavlink ``MAVLink`` with the codec's ids and sequence),
    ``self.fast_path`` and ``self.signing``, set by ``MavCodec``."""

    _packer: _d.MAVLink
    fast_path: bool
    signing: Signing | None

    def _pack(self, msg) -> bytes:
        mav = self._packer
        sg = self.signing
        if sg is not None and sg.sign_outgoing:  # pymavlink signs, with our shared key and timestamp
            s = mav.signing
            s.secret_key, s.link_id, s.timestamp, s.sign_outgoing = sg.key, sg.link_id, sg.timestamp, True
            buf = msg.pack(mav)
            sg.timestamp = s.timestamp
        else:
            mav.signing.sign_outgoing = False
            buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(buf)

    def _pack_fast(self, msgtype, *wire_values) -> bytes:
        """The frame pymavlink's ``msg.pack`` makes, built with struct
        (``fastpath.pack_fast``): for the per-tick frames (setpoint,
        GLOBAL_POSITION_INT, HEARTBEAT), signed when ``self.signing`` signs.
        ``wire_values`` in wire order. pymavlink when the fast path is off; tests
        compare the bytes."""
        if not self.fast_path:
            return self._pack(msgtype(*declared_order(msgtype, wire_values)))
        sg = self.signing
        return pack_fast(self._packer, msgtype, wire_values, sg if sg is not None and sg.sign_outgoing else None)

    def heartbeat(self, *, mav_type: int, autopilot: int, base_mode: int, custom_mode: int, system_status: int) -> bytes:
        return self._pack_fast(_d.MAVLink_heartbeat_message, custom_mode, mav_type, autopilot, base_mode, system_status, 3)
