"""Per-formation follower parameters expanded from (B, 1) columns to the followers' (B, F) shape.

The GA's batch (B formations) gives the follower law its gains, v_d, length ratio and rejoin radii as (B, 1)
columns; every product of one of them with a (B, F) error broadcasts, and on the batch's small arrays a
broadcasting numpy operation costs about three times a same-shape one (1.9 vs 0.6 us at 108 x 6). Expanded once
per run (FuzzyFormationController keeps them until its gains, formation or rejoin change) the same products
are same-shape: the same values, bit for bit (broadcasting does not change the arithmetic)."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np


def expand(value, shape):
    """``value`` as a contiguous array of ``shape`` when it is a (B, 1) column of that many rows, else as is."""
    if isinstance(value, np.ndarray) and value.ndim == 2 and value.shape[1] == 1 and value.shape != shape:
        out = np.empty(shape)
        np.copyto(out, value)  # (np.broadcast_to: a Python layer more, per step for the leader's cos / sin)
        return out
    return value


def expand_gains(gains, shape):
    """A Gains (gcs.control.gains) with every (B, 1) column expanded to ``shape``."""
    return replace(gains, **{f.name: expand(getattr(gains, f.name), shape) for f in fields(gains)})


def expand_rejoin(params, shape):
    """RejoinParams (gcs.control.follower) with its per-formation radii expanded to ``shape`` (None stays None)."""
    if params is None:
        return None
    return replace(params, radius_out=expand(params.radius_out, shape), radius_in=expand(params.radius_in, shape))
