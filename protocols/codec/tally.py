"""The per-link ``frames`` and ``events`` counters of a whole inbox walk as two columns.

``batch_walk`` takes every link's frames of a tick at once; counting them into each link's
codec counters (``MavCodec._n``, a Counter per link) cost two dict updates per link and tick
(~1 ms a tick at 1000 links). A ``LinkTally`` of a station's codecs (one row per link, the
station's link index) adds them with one ``bincount`` instead, and each codec folds its row into
its counters whenever they are read (``Receiver.counters``, ``counters_dict``, ``counter_items``):
what a reader sees is exact, the same as counting frame by frame
(tests/test_batch_walk.py compares the two)."""

from __future__ import annotations

import numpy as np

__all__ = ["LinkTally"]


class LinkTally:
    """frames / events per link, not yet folded into the links' codec counters."""

    def __init__(self, codecs) -> None:
        from .signing_batch import int_spaces

        self.codecs = codecs
        n = len(codecs)
        #: the codecs' signing spaces as ``signing_batch.int_spaces`` gives them (fixed at construction:
        #: ``MavCodec.signing_space`` is read-only), for the signed walk's verdicts; None: not all ints
        self.spaces = int_spaces([c.signing_space for c in codecs])
        self.frames = np.zeros(n, dtype=np.int64)
        self.events = np.zeros(n, dtype=np.int64)
        for i, codec in enumerate(codecs):
            codec._tally = (self, i)

    def add(self, taken: np.ndarray, invalid: np.ndarray | None) -> None:
        """Frames taken on links ``taken`` (one entry per frame); those on links ``invalid`` (one entry
        per frame) decoded to an invalid value: frames, but no event (their ``invalid_value`` is
        counted in the codec at once, as the codec counts it)."""
        n = len(self.frames)
        f = np.bincount(taken, minlength=n)
        self.frames += f
        if invalid is None or invalid.size == 0:
            self.events += f
            return
        bad = np.bincount(invalid, minlength=n)
        self.events += f - bad
        for link, b in zip(np.flatnonzero(bad).tolist(), bad[bad > 0].tolist()):
            self.codecs[link]._n["invalid_value"] += b

    def fold(self, row: int) -> None:
        """Row ``row`` into its codec's counters (called by the codec before it reads them)."""
        f, e = int(self.frames[row]), int(self.events[row])
        if f or e:
            n = self.codecs[row]._n
            n["frames"] += f
            n["events"] += e
            self.frames[row] = self.events[row] = 0
