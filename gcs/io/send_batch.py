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
        key = tuple(links)  # (a tick's setpoints: the same links as the last tick's, nearly always)
        plan = self._plan if key == self._plan_key else self._make_plan(key)
        others, hosts = plan
        for j in others:  # links of other kinds: one by one, in the chunk's order
            self.links[links[j]].send(datas[j])
        for k, first, sysids, a, b, picks in hosts:
            h = self.senders[k]
            h.attachment = self.links[first].attachment  # as ZenohRoverLink.send sets it
            if picks is None:  # the host's records are one run of the chunk
                h.add_many(sysids, datas if a == 0 and b == len(datas) else datas[a:b])
            else:
                h.add_many(sysids, list(picks(datas)))  # (two or more positions: a tuple)
            self.grouped += 1

    _plan_key: tuple | None = None
    _plan: tuple = ((), ())

    def _make_plan(self, key: tuple) -> tuple:
        """Per chunk of links: the other-kind positions, and per host (index, its first link, sysids,
        the run a:b of its records or an itemgetter of their positions), kept for the next chunk of
        the same links."""
        idx = np.asarray(key, dtype=np.int64)
        hx = self.host_ix[idx]
        others = np.flatnonzero(hx < 0).tolist()
        hosts = []
        for k in np.unique(hx[hx >= 0]).tolist():
            pos = np.flatnonzero(hx == k)
            a, b = int(pos[0]), int(pos[-1]) + 1
            run = b - a == len(pos)
            picks = None if run else itemgetter(*pos.tolist())
            hosts.append((k, key[a], self.sysids[idx[pos]].tolist(), a, b, picks))
        self._plan_key, self._plan = key, (others, hosts)
        return self._plan
