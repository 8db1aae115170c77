"""The shell's sends of a tick, grouped per rover host.

``Outgoing.chunks()`` (gcs.station) yields ``(links, datas)``: the whole tick's setpoints as one
chunk. Sent link by link, every rover costs a few Python calls (``ZenohRoverLink.send`` ->
``ZenohHostSender.add``); for rovers behind a rover host (``zenoh://F/N?host=H``) ``LinkSender``
hands each host its part of a chunk in one ``add_many`` call, records in the chunk's order, so the
host samples carry the same records in the same order as the link-by-link sends would. Links of
any other kind (per-rover Zenoh keys, UDP, TCP, serial) are sent one by one as before."""

from __future__ import annotations

from operator import itemgetter

import numpy as np

__all__ = ["LinkSender", "MIN_GROUPED"]

#: chunks shorter than this go link by link (grouping costs a few numpy calls per chunk)
MIN_GROUPED = 16


class LinkSender:
    """``send(links, datas)``: ``datas[k]`` to ``links[k]``, grouped per rover host where it can."""

    def __init__(self, links) -> None:
        self.links = links
        self.senders: list = []  # the rover hosts' senders (fleetbase.zenoh_fleet.ZenohHostSender)
        self.host_ix = np.full(len(links), -1, dtype=np.int64)  # link -> its host's index, -1: none
        self.sysids = np.zeros(len(links), dtype=np.int64)
        index: dict[int, int] = {}
        for i, link in enumerate(links):
            h = getattr(link, "host_out", None)
            if h is None or not hasattr(h, "add_many"):
                continue
            k = index.get(id(h))
            if k is None:
                k = index[id(h)] = len(self.senders)
                self.senders.append(h)
            self.host_ix[i], self.sysids[i] = k, link.url.sysid
        self.grouped = 0  # chunks handed over per host (for the tests)

    def send(self, links: list[int], datas: list[bytes]) -> None:
        if len(links) < MIN_GROUPED or not self.senders:
            for i, d in zip(links, datas):
                self.links[i].send(d)
            return
        idx = np.asarray(links, dtype=np.int64)
        hx = self.host_ix[idx]
        if (hx < 0).any():  # links of other kinds: one by one, in the chunk's order
            for j in np.flatnonzero(hx < 0).tolist():
                self.links[links[j]].send(datas[j])
        for k in np.unique(hx[hx >= 0]).tolist():
            pos = np.flatnonzero(hx == k)
            h = self.senders[k]
            h.attachment = self.links[links[int(pos[0])]].attachment  # as ZenohRoverLink.send sets it
            if len(pos) == len(datas):
                h.add_many(self.sysids[idx].tolist(), datas)
            else:
                p = pos.tolist()
                h.add_many(self.sysids[idx[pos]].tolist(), list(itemgetter(*p)(datas)) if len(p) > 1 else [datas[p[0]]])
            self.grouped += 1
