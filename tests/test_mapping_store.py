import os
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from gcs.mapping import GridSpec, MapParams, OccupancyMap
from gcs.mapping import store
from gcs.mapping.render import from_csv, render_png, to_csv


def populated_map() -> OccupancyMap:
    m = OccupancyMap(GridSpec(30.0, 0.5, origin_x_m=-5.0, origin_y_m=2.0), MapParams(hit_threshold=1, free_weight=0))
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 20, 20)
    y = rng.uniform(5, 25, 20)
    th = rng.uniform(-3, 3, 20)
    m.update_fan(x, y, th, rng.uniform(0, 8, (20, 5)), np.linspace(0.5, -0.5, 5), 10.0)
    m.update_fan(x, y, th, [[np.nan] * 5] * 20, np.linspace(0.5, -0.5, 5), 10.0)
    m.update_detector(x, y, th, (rng.uniform(size=20) < 0.5).astype(int), rng.uniform(-1, 1, 20),
                      rng.uniform(-1, 1, 20), 1.5)
    assert m.rock.any() and m.mine.any() and m.swept.any()
    return m


def test_save_load_roundtrip(tmp_path):
    m = populated_map()
    p = tmp_path / "sub" / "map.npz"
    store.save_map(p, m)
    assert [f.name for f in p.parent.iterdir()] == ["map.npz"]      # no temp file left behind
    r = store.load_map(p)
    assert r.grid == m.grid and r.seq == m.seq
    for k in ("rock", "mine", "swept", "rock_hits", "free_passes"):
        assert_array_equal(getattr(r, k), getattr(m, k))
    assert r.rejected == m.rejected and r.ignored == m.ignored
    # a second save replaces atomically
    m.update_detector([1.0], [10.0], [0.0], [1], [0.5], [0.0], 1.0)
    store.save_map(p, m)
    assert store.load_map(p).seq == m.seq


def test_failed_write_keeps_old_file(tmp_path, monkeypatch):
    p = tmp_path / "map.npz"
    m = populated_map()
    store.save_map(p, m)
    old = p.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(store.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        store.save_map(p, OccupancyMap(m.grid))
    assert p.read_bytes() == old and [f.name for f in tmp_path.iterdir()] == ["map.npz"]


def test_load_rejects_garbage(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(store.MapStoreError, match="bad.npz"):
        store.load_map(p)
    np.savez(p, rock=np.zeros((2, 2)))
    with pytest.raises(store.MapStoreError, match="lacks"):
        store.load_map(p)


def test_exports(tmp_path):
    m = populated_map()
    store.export_npy(tmp_path / "T.npy", m)
    T = np.load(tmp_path / "T.npy", allow_pickle=False)
    assert T.dtype == np.uint8 and T.shape == (60, 60)
    assert_array_equal(T, m.T)
    store.export_csv(tmp_path / "T.csv", m)
    text = (tmp_path / "T.csv").read_text()
    assert_array_equal(from_csv(text), m.T)
    assert set(text) <= set("01,\n") and text.count("\n") == 60
    store.export_png(tmp_path / "T.png", m, rover_xy=np.array([[0.0, 10.0]]), title="t")
    assert (tmp_path / "T.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_csv_layout_matches_paper():
    T = np.zeros((3, 4), np.uint8)
    T[1, 2] = 1
    assert to_csv(T) == "0,0,0,0\n0,0,1,0\n0,0,0,0\n"
    with pytest.raises(ValueError):
        from_csv("0,1\n0\n")
    with pytest.raises(ValueError):
        from_csv("0,2\n")


def test_png_distinguishes_layers():
    """Rock, mine and swept cells render in three different colours."""
    import io

    from matplotlib.image import imread
    rock = np.zeros((10, 10), np.uint8)
    mine = np.zeros_like(rock)
    swept = np.zeros_like(rock)
    rock[:, :3] = 1
    mine[:, 7:] = 1
    swept[:, 3:7] = 1
    img = imread(io.BytesIO(render_png(rock, mine, swept, size_in=3, dpi=80)), format="png")
    from matplotlib.colors import to_rgb

    from gcs.mapping.render import _COLORS
    mid = img[int(img.shape[0] * 0.55), :, :3]      # a row through the map, below the legend
    for name, col in zip(("swept", "rock", "mine"), _COLORS[1:]):
        assert np.any(np.all(np.abs(mid - np.array(to_rgb(col))) < 0.02, axis=1)), name
    assert len({_COLORS[1], _COLORS[2], _COLORS[3]}) == 3


def test_layering_mapping_does_not_import_sim():
    code = ("import sys, gcs.mapping, gcs.mapping.store, gcs.mapping.render, protocols.mapwire;"
            "bad = [m for m in sys.modules if m == 'sim' or m.startswith('sim.')];"
            "assert not bad, bad;"
            "import protocols.mapwire as p;"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert out.returncode == 0, out.stderr
    code2 = ("import sys, protocols.mapwire;"
             "bad = [m for m in sys.modules if m.split('.')[0] in ('gcs', 'sim')];"
             "assert not bad, bad")
    out = subprocess.run([sys.executable, "-c", code2], capture_output=True, text=True,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert out.returncode == 0, out.stderr
