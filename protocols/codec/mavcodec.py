"""The codec object: one per link and per source identity (see :mod:`protocols.codec`)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection

from protocols.mavlink import fleet_v20 as _d

from .encode import check_id
from .encode_gcs import GcsEncoder
from .encode_rover import RoverEncoder
from .receive import Receiver
from .signing import Signing


class MavCodec(Receiver, GcsEncoder, RoverEncoder):
    """MAVLink 2 codec for one link, speaking as ``(system_id, component_id)``.

    ``accept_targets``: system ids whose addressed frames this link accepts
    (frames with ``target_system`` 0, broadcast, are always accepted). Defaults
    to ``{system_id}``; a process that hosts several vehicles on one link
    passes all of their ids.

    ``datagrams``: True when each ``feed()`` call carries whole frames (a UDP
    datagram, a Zenoh sample). Bytes left over at the end of a call are then a
    truncated frame: counted and discarded, so one bad datagram cannot corrupt
    the next. False for byte streams (TCP, serial), where frames may span calls.

    ``signing``: a ``protocols.codec.signing.Signing`` (one per process, shared by
    its codecs): every frame sent is signed, every frame received is checked
    (unsigned / bad signature / replayed / old timestamp: dropped and counted).
    """

    @property
    def signing_space(self):
        """The codec's own space of incoming signing streams (``Signing.check``); None: the shared one.
        Fixed at construction (``protocols.codec.tally.LinkTally`` keeps a station's as one array)."""
        return self._signing_space

    def __init__(
        self,
        *,
        system_id: int,
        component_id: int,
        accept_targets: Collection[int] | None = None,
        datagrams: bool = False,
        fast_path: bool = True,
        signing: Signing | None = None,
        signing_space=None,
    ) -> None:
        if _d.MAVLINK_IGNORE_CRC:
            raise RuntimeError("environment variable MAV_IGNORE_CRC is set: pymavlink would skip CRC checks; unset it")
        self.system_id = check_id("system_id", system_id)
        self.component_id = check_id("component_id", component_id)
        targets = {system_id} if accept_targets is None else set(accept_targets)
        for t in targets:
            check_id("accept_targets entry", t)
        self.accept_targets: frozenset[int] = frozenset(targets)
        self.datagrams = bool(datagrams)
        self._parser = _d.MAVLink(None, system_id, component_id)
        self._parser.robust_parsing = True
        self._packer = _d.MAVLink(None, system_id, component_id)
        self._n = Counter()
        self._ignored_types: Counter[str] = Counter()
        #: decode HEARTBEAT / GLOBAL_POSITION_INT / SET_POSITION_TARGET_LOCAL_NED
        #: with struct when they come as plain MAVLink 2 frames (see ``fastpath``);
        #: False: everything through pymavlink (the reference the tests compare with)
        self.fast_path = fast_path
        #: MAVLink 2 signing (``signing.Signing``, may be shared by several codecs): sign what we
        #: send, check what we receive (drops counted by reason); None: no signing
        self.signing = signing
        self._signing_space = signing_space
