"""What the fleet core asks for, as MAVLink frames (pure: codecs are sans-I/O).

The shell owns one ``MavCodec`` per link and the clock (for the latency stamp);
these functions only turn ``Send`` actions and setpoint arrays into bytes.
"""

from __future__ import annotations

import itertools
import operator

import numpy as np

from protocols import profile as P
from protocols.codec import MavCodec
from protocols.codec.batch import pack_setpoints
from protocols.codec.setpoint_rows import SetpointPacker

from .bringup import Action
from .vehicle import REQUESTED


_FAST_PATH = operator.attrgetter("fast_path")
_SIGNING = operator.attrgetter("signing")


def encode_send(codec: MavCodec, sysid: int, action: Action, intervals_s: dict[int, float],
                params: tuple[str, ...] | None = None) -> list[bytes]:
    """Frames for one bring-up/shutdown action (``params``: the parameters a telemetry request asks,
    None = all the bring-up checks, gcs.fleet.vehicle.REQUESTED)."""
    if action is Action.REQUEST_STREAMS:  # + the parameters the bring-up checks (gcs.fleet.vehicle)
        return [codec.set_message_interval(target_system=sysid, message_id=mid, interval_s=iv)
                for mid, iv in intervals_s.items()] + [codec.param_request_read(target_system=sysid, name=n)
                                                       for n in (REQUESTED if params is None else params)]
    if action is Action.ARM:
        return [codec.arm(target_system=sysid, arm=True)]
    if action is Action.SET_GUIDED:
        return [codec.do_set_mode(target_system=sysid, mode=P.RoverMode.GUIDED)]
    if action is Action.HOLD:
        return [codec.do_set_mode(target_system=sysid, mode=P.RoverMode.HOLD)]
    if action is Action.DISARM:
        return [codec.arm(target_system=sysid, arm=False)]
    raise ValueError(f"action {action} has no frames")  # a bug on our side


class SetpointCache:
    """What ``setpoint_frames`` keeps between a station's ticks: the selection of the last send mask
    (slots, their codecs, their targets) and the setpoint rows' template
    (``protocols.codec.setpoint_rows.SetpointPacker``). A new mask (a rover lost, back) is a new
    selection; ``codecs`` and ``sysids`` are the station's own lists, never changed in place."""

    def __init__(self) -> None:
        self.mask: bytes | None = None
        self.of: tuple = ()
        self.idx: list[int] = []
        self.idx_a = np.zeros(0, dtype=np.intp)
        self.sel: list = []
        self.targets: list[int] = []
        self.packer = SetpointPacker()
        self.fast = False  # every selected codec speaks with the fast path and the station's signing
        self.same = False  # the selection is the last call's

    def select(self, codecs, sysids, send_mask: np.ndarray, signing):
        m = send_mask.tobytes()
        self.same = m == self.mask and self.of[0] is codecs and self.of[1] is sysids and self.of[2] is signing
        if not self.same:
            self.idx_a = np.flatnonzero(send_mask)
            self.idx = self.idx_a.tolist()
            self.sel = [codecs[i] for i in self.idx]
            self.targets = [sysids[i] for i in self.idx]
            self.mask, self.of = m, (codecs, sysids, signing)
            self.fast = _fast(self.sel, signing)
        return self.idx, self.idx_a, self.sel, self.targets


def _fast(sel, signing) -> bool:
    # (C-level iteration: at 1000 rovers a generator over the codecs cost ~1 us per rover and tick)
    return all(map(_FAST_PATH, sel)) and all(map(operator.is_, map(_SIGNING, sel), itertools.repeat(signing)))


def setpoint_frames(codecs, sysids, out, stamp_ms: int, signing=None,
                    cache: SetpointCache | None = None) -> tuple[list[int], list[bytes]]:
    """``(slots, frames)``: one setpoint frame for every slot in ``out.send_mask``, the
    whole tick built at once from the setpoint arrays (``protocols.codec.batch``) when
    every codec of the station speaks with the fast path and the station's ``signing``;
    else one at a time (the reference, ``MavCodec.setpoint``). ``cache``: the station's
    (the selection, whether it takes the fast path, and the rows' template kept while the send mask,
    the station's lists and its signing are the same; the codecs' ``fast_path`` and ``signing`` are
    fixed at the station's construction; same frames)."""
    if cache is None:
        idx = np.flatnonzero(out.send_mask).tolist()
        sel = [codecs[i] for i in idx]
        if _fast(sel, signing):
            return idx, pack_setpoints(sel, [sysids[i] for i in idx], out.forward_m_s[idx], out.yaw_rate_rad_s[idx],
                                       stamp_ms)
    else:
        idx, idx_a, sel, targets = cache.select(codecs, sysids, out.send_mask, signing)
        if cache.fast:
            every = len(idx) == len(out.send_mask)
            return idx, cache.packer.pack(sel, targets, out.forward_m_s if every else out.forward_m_s[idx_a],
                                          out.yaw_rate_rad_s if every else out.yaw_rate_rad_s[idx_a], stamp_ms,
                                          same=cache.same)
    fwd, yr = out.forward_m_s.tolist(), out.yaw_rate_rad_s.tolist()
    return idx, [codecs[i].setpoint(target_system=sysids[i], forward_m_s=fwd[i], yaw_rate_rad_s=yr[i],
                                    time_boot_ms=stamp_ms) for i in idx]


def iter_setpoints(codecs, sysids, out, stamp_ms: int, signing=None, cache: SetpointCache | None = None):
    """Yield (slot, frame) for every slot in ``out.send_mask`` (``setpoint_frames``)."""
    yield from zip(*setpoint_frames(codecs, sysids, out, stamp_ms, signing, cache))
