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


def load_map(path: str | os.PathLike, params: MapParams | None = None) -> OccupancyMap:
    """Reload a state file written by :func:`save_map`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as e:
        raise MapStoreError(f"{path}: cannot read map state: {e}") from None
    need = {"format", "area_size_m", "cell_size_m", "origin", "seq", "rock", "mine", "swept"}
    missing = need - set(d)
    if missing:
        raise MapStoreError(f"{path}: map state lacks {sorted(missing)}")
    if int(d["format"]) != STATE_FORMAT:
        raise MapStoreError(f"{path}: map state format {int(d['format'])}, expected {STATE_FORMAT}")
    g = GridSpec(float(d["area_size_m"]), float(d["cell_size_m"]), float(d["origin"][0]), float(d["origin"][1]))
    m = OccupancyMap(g, params)
    for k in ("rock", "mine", "swept", "rock_hits", "free_passes"):
        if k not in d:
            continue
        if d[k].shape != g.shape:
            raise MapStoreError(f"{path}: layer {k} has shape {d[k].shape}, grid is {g.shape}")
        getattr(m, k)[...] = d[k]
    m.seq = int(d["seq"])
    for name in ("rejected", "ignored"):
        if f"{name}_keys" in d:
            getattr(m, name).update(dict(zip(d[f"{name}_keys"].tolist(), d[f"{name}_counts"].tolist())))
    return m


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
