"""Per-tick shortcuts of the fleet core against what they replace (kept here as the reference):
the phase-set tables against np.isin, the last-row-per-link pick against the np.unique form,
on random inputs; each comparison fails against a wrong variant."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.fleet import core
from gcs.fleet.slow_columns import _last_per_link


def _reference_last(links, idx):
    if len(idx) < 2:
        return idx
    _, first_rev = np.unique(links[idx][::-1], return_index=True)
    return idx[np.sort(len(idx) - 1 - first_rev)]


@settings(max_examples=60, deadline=None)
@given(links=st.lists(st.integers(0, 12), max_size=40), pick=st.data())
def test_last_per_link_is_the_unique_form(links, pick):
    a = np.asarray(links, dtype=np.intp)
    idx = np.asarray(sorted(pick.draw(st.sets(st.integers(0, max(len(links) - 1, 0)), max_size=len(links)))),
                     dtype=np.int64) if links else np.zeros(0, dtype=np.int64)
    assert _last_per_link(a, idx).tolist() == _reference_last(a, idx).tolist()


def test_last_per_link_keeps_the_last_of_each_link():
    """The case the shortcut must not take: a link twice (the later row wins); and the check can fail."""
    links = np.array([3, 1, 3, 2])
    idx = np.arange(4)
    assert _last_per_link(links, idx).tolist() == [1, 2, 3]
    assert _reference_last(links, idx).tolist() != idx.tolist()  # a pick that keeps every row would fail


def test_phase_tables_are_isin():
    phases = np.arange(len(core.PHASES), dtype=np.int16)
    for table, codes in ((core._IN_RETRYING, core._RETRYING_CODES), (core._IN_SUPERVISED, core._SUPERVISED_CODES),
                         (core._IN_BRINGUP, core._BRINGUP_CODES)):
        assert table[phases].tolist() == np.isin(phases, codes).tolist()
        assert table.any() and not table.all()
