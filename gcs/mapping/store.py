"""Map persistence and exports (the only file I/O of gcs.mapping).

Every write is atomic: the bytes go to a temporary file in the target's
directory, are fsync'ed, then ``os.replace``d over the target, and the
directory is fsync'ed; a crash leaves either the old or the new file.

State file (``save_map`` / ``load_map``): a NumPy ``.npz`` archive read with
``allow_pickle=False``, holding ``format`` (=1), ``area_size_m``,
``cell_size_m``, ``origin`` (2,), ``seq``, ``rock``, ``mine``, ``swept``
(uint8), ``rock_hits``, ``free_passes`` (uint16), ``rejected_keys``/``rejected_counts`` and
``ignored_keys``/``ignored_counts``.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

from fleetbase.errors import UserError
from gcs.mapping.grid import GridSpec
from gcs.mapping.occupancy import MapParams, OccupancyMap
from gcs.mapping.render import render_png, to_csv

__all__ = ["MapStoreError", "atomic_write_bytes", "save_map", "load_map", "export_npy", "export_csv",
           "export_png"]

STATE_FORMAT = 1


class MapStoreError(UserError, ValueError):
    """A state file is unreadable or inconsistent (the message names the file)."""


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def _counter_arrays(c: Counter) -> tuple[np.ndarray, np.ndarray]:
    keys = sorted(c)
    return np.array(keys, dtype="<U64"), np.array([c[k] for k in keys], dtype=np.int64)


def save_map(path: str | os.PathLike, m: OccupancyMap) -> None:
    """Atomically write the whole map state (layers, hit counts, seq, counters)."""
    g = m.grid
    rk, rc = _counter_arrays(m.rejected)
    ik, ic = _counter_arrays(m.ignored)
    buf = io.BytesIO()
    np.savez_compressed(
        buf, format=np.int64(STATE_FORMAT), area_size_m=np.float64(g.area_size_m),
        cell_size_m=np.float64(g.cell_size_m), origin=np.array([g.origin_x_m, g.origin_y_m]),
        seq=np.int64(m.seq), rock=m.rock, mine=m.mine, swept=m.swept, rock_hits=m.rock_hits,
        free_passes=m.free_passes,
        rejected_keys=rk, rejected_counts=rc, ignored_keys=ik, ignored_counts=ic)
    atomic_write_bytes(path, buf.getvalue())


#: layer -> (dtype, allowed values or None for the dtype's whole range)
LAYERS = {"rock": (np.uint8, (0, 1)), "mine": (np.uint8, (0, 1)), "swept": (np.uint8, (0, 1)),
          "rock_hits": (np.uint16, None), "free_passes": (np.uint16, None)}


def load_map(path: str | os.PathLike, params: MapParams | None = None) -> OccupancyMap:
    """Reload a state file written by :func:`save_map`, every field validated: a file that does not
    read (truncated, a flipped byte: zip / zlib / CRC errors) or holds a wrong shape, dtype or value
    raises MapStoreError naming the file and what is wrong."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise MapStoreError(f"{path}: map state not found") from None
    except Exception as e:  # noqa: BLE001 - zipfile.BadZipFile, zlib.error, OSError, ValueError, EOFError...
        raise MapStoreError(f"{path}: cannot read map state ({type(e).__name__}: {e}): the file is damaged "
                            f"or not a map state") from None
    need = {"format", "area_size_m", "cell_size_m", "origin", "seq", "rock", "mine", "swept"}
    missing = need - set(d)
    if missing:
        raise MapStoreError(f"{path}: map state lacks {sorted(missing)}")
    fmt = _scalar(path, d, "format", np.integer)
    if fmt != STATE_FORMAT:
        raise MapStoreError(f"{path}: map state format {fmt}, expected {STATE_FORMAT}")
    origin = d["origin"]
    if origin.shape != (2,) or origin.dtype.kind != "f" or not np.isfinite(origin).all():
        raise MapStoreError(f"{path}: 'origin' must be 2 finite floats, got {origin.dtype} {origin.shape}")
    try:
        g = GridSpec(_scalar(path, d, "area_size_m", np.floating), _scalar(path, d, "cell_size_m", np.floating),
                     float(origin[0]), float(origin[1]))
    except ValueError as e:
        raise MapStoreError(f"{path}: bad grid in map state: {e}") from None
    seq = _scalar(path, d, "seq", np.integer)
    if seq < 0:
        raise MapStoreError(f"{path}: 'seq' = {seq}, must be >= 0")
    m = OccupancyMap(g, params)
    for k, (dtype, allowed) in LAYERS.items():
        if k not in d:
            continue
        a = d[k]
        if a.shape != g.shape:
            raise MapStoreError(f"{path}: layer {k} has shape {a.shape}, grid is {g.shape}")
        if a.dtype != dtype:
            raise MapStoreError(f"{path}: layer {k} has dtype {a.dtype}, expected {np.dtype(dtype)}")
        if allowed is not None:
            bad = ~np.isin(a, allowed)
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise MapStoreError(f"{path}: layer {k} holds {a[r, c]} at row {r}, col {c} ({int(bad.sum())} "
                                    f"cells outside {list(allowed)})")
        getattr(m, k)[...] = a
    m.seq = seq
    for name in ("rejected", "ignored"):
        if f"{name}_keys" in d:
            getattr(m, name).update(_counter(path, d, name))
    return m


def _scalar(path, d: dict, key: str, kind):
    a = d[key]
    if a.shape != () or not np.issubdtype(a.dtype, kind):
        raise MapStoreError(f"{path}: '{key}' must be one {kind.__name__}, got {a.dtype} {a.shape}")
    v = a.item()
    if isinstance(v, float) and not np.isfinite(v):
        raise MapStoreError(f"{path}: '{key}' = {v}, must be finite")
    return v


def _counter(path, d: dict, name: str) -> dict:
    keys, counts = d[f"{name}_keys"], d.get(f"{name}_counts")
    if (counts is None or keys.ndim != 1 or counts.shape != keys.shape or keys.dtype.kind != "U"
            or not np.issubdtype(counts.dtype, np.integer) or (counts < 0).any()):
        raise MapStoreError(f"{path}: '{name}_keys' / '{name}_counts' must be two 1-D arrays of names and counts >= 0")
    return dict(zip(keys.tolist(), counts.tolist()))


def export_npy(path: str | os.PathLike, m: OccupancyMap) -> None:
    """T as an (n, n) uint8 .npy (row 0 = south)."""
    buf = io.BytesIO()
    np.save(buf, m.T, allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def export_csv(path: str | os.PathLike, m: OccupancyMap) -> None:
    """T as 0/1 CSV, row 0 (south) first (see :func:`gcs.mapping.render.to_csv`)."""
    atomic_write_bytes(path, to_csv(m.T).encode("ascii"))


def export_png(path: str | os.PathLike, m: OccupancyMap, *, rover_xy=None, title: str | None = None) -> None:
    g = m.grid
    atomic_write_bytes(path, render_png(m.rock, m.mine, m.swept, cell_size_m=g.cell_size_m,
                                        origin=(g.origin_x_m, g.origin_y_m), rover_xy=rover_xy, title=title))
