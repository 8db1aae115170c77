"""The sequence numbers of many pymavlink packers in one numpy array.

A station's setpoint packer (``setpoint_rows.SetpointPacker``) sends one frame to each of 1000 links
a tick: reading 1000 ``MAVLink.seq`` attributes and writing them back was half of its time. A
``SeqBank`` adopts those packers: each one's ``seq`` then lives in slot i of the bank's array (a
property on a subclass of the packer's class, swapped in with ``__class__``), so the packer reads and
advances all of them in two numpy calls, while everything else that sends on such a codec (a command,
a heartbeat, pymavlink's own ``_pack``) reads and writes ``mav.seq`` as before and sees the same
number. ``release`` hands the numbers back to plain attributes (a new selection of rovers, another
bank adopting a packer). A packer is in at most one bank; adopting it moves it (the old bank is told,
``stale``, so its owner builds its template again).
"""

from __future__ import annotations

import array

import numpy as np

__all__ = ["SeqBank"]

_BANKED: dict[type, type] = {}


class _BankedSeq:
    """Mixin: ``seq`` is slot ``_seq_slot`` of ``_seq_bank.cells`` (an ``array.array``: a Python int per
    read, ~0.3 us a read and write more than the attribute; a numpy element would be ~1 us)."""

    @property
    def seq(self):
        return self._seq_bank.cells[self._seq_slot]

    @seq.setter
    def seq(self, value) -> None:
        self._seq_bank.cells[self._seq_slot] = value


def _banked_class(cls: type) -> type:
    b = _BANKED.get(cls)
    if b is None:
        b = _BANKED[cls] = type(cls.__name__, (_BankedSeq, cls), {"_plain_class": cls})
    return b


class SeqBank:
    """The ``seq`` of ``packers`` (distinct pymavlink ``MAVLink`` objects) in ``self.cells`` (slot i =
    packers[i]; ``self.seq`` the int64 numpy view of the same memory) until ``release``."""

    def __init__(self, packers: list) -> None:
        self.packers = packers
        self.cells = array.array("q", bytes(8 * len(packers)))
        self.seq = np.frombuffer(self.cells, dtype=np.int64) if packers else np.zeros(0, dtype=np.int64)
        self.stale = False  # a packer of ours was adopted by another bank: ``self.seq`` is not all of them
        for i, m in enumerate(packers):
            old = m.__dict__.get("_seq_bank") if isinstance(m, _BankedSeq) else None
            value = m.seq
            if old is not None:
                old._lose(m)
            self.cells[i] = value
            m.__dict__["_seq_bank"], m.__dict__["_seq_slot"] = self, i
            m.__class__ = _banked_class(type(m))

    def _lose(self, m) -> None:
        self.stale = True
        m.__class__ = m._plain_class
        m.__dict__.pop("_seq_bank", None)

    def release(self) -> None:
        """Every packer still ours gets its number back as a plain attribute."""
        for i, m in enumerate(self.packers):
            if isinstance(m, _BankedSeq) and m.__dict__.get("_seq_bank") is self:
                value = self.cells[i]
                m.__class__ = m._plain_class
                del m.__dict__["_seq_bank"], m.__dict__["_seq_slot"]
                m.seq = value
        self.packers = []
        self.stale = True

    @staticmethod
    def distinct(packers: list) -> bool:
        return len({id(m) for m in packers}) == len(packers)
