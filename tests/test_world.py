import tomllib

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim.world import (RandomWorldSpec, World, WorldConfigError, distance_to_border, in_contact, point_in_rock,
                       random_world, signed_distance, world_from_toml)

SQUARE = np.array([[10.0, 10.0], [20.0, 10.0], [20.0, 20.0], [10.0, 20.0]])
# concave "U": notch from the top between x = 13..17 down to y = 15
U = np.array([[30, 10], [40, 10], [40, 20], [37, 20], [37, 15], [33, 15], [33, 20], [30, 20]], dtype=float)


def test_signed_distance_circle_analytic():
    w = World(size=100, circles=[[50, 50, 5]])
    x = np.array([50.0, 60.0, 53.0, 50.0])
    y = np.array([50.0, 50.0, 54.0, 40.0])
    assert_allclose(signed_distance(w, x, y), [-5.0, 5.0, 0.0, 5.0], atol=1e-12)


def test_signed_distance_square_and_concave_polygon():
    w = World(size=100, polygons=(SQUARE, U[::-1]))   # either winding
    x = np.array([15.0, 25.0, 15.0, 35.0, 35.0, 31.0, 35.0])
    y = np.array([15.0, 15.0, 10.0, 18.0, 12.0, 18.0, 15.0])
    # inside centre, outside right, on edge, in the U's notch, in U's base, in U's arm, notch floor
    assert_allclose(signed_distance(w, x, y), [-5.0, 5.0, 0.0, 2.0, -2.0, -1.0, 0.0], atol=1e-12)
    assert list(point_in_rock(w, x, y)) == [True, False, True, False, True, True, True]


def test_shapes_preserved_and_no_rocks():
    w = World(size=10)
    d = signed_distance(w, np.zeros((2, 3)), np.zeros((2, 3)))
    assert d.shape == (2, 3) and np.all(np.isinf(d))


def test_contact_and_border():
    w = World(size=100, circles=[[50, 50, 5]])
    assert_allclose(distance_to_border(w, [1.0, 50, 99.5, -1], [50, 50, 50, 50]), [1, 50, 0.5, -1])
    assert list(in_contact(w, [56.0, 57.0, 0.4], [50, 50, 50], 1.5)) == [True, False, True]
    with pytest.raises(ValueError):
        in_contact(w, [1.0], [1.0], -1)


TOML = """
[world]
size = 120.0
mines = [[10, 20], [30.5, 40]]

[[world.rocks]]
type = "circle"
center = [40.0, 40.0]
radius = 5.0

[[world.rocks]]
type = "polygon"
vertices = [[80, 80], [95, 82], [90, 100]]
"""


def test_from_toml():
    w = world_from_toml(tomllib.loads(TOML)["world"], source="s.toml")
    assert w.size == 120 and w.circles.shape == (1, 3) and len(w.polygons) == 1
    assert_allclose(w.mines, [[10, 20], [30.5, 40]])


@pytest.mark.parametrize("snippet, key", [
    ("[world]\nsize = 1\nsizee = 2\n", "world.sizee"),
    ("[world]\nsize = 1\n[[world.rocks]]\ntype='circle'\ncenter=[0,0]\nradius=1\ncolor='red'\n",
     r"world\.rocks\[0\]\.color"),
    ("[world]\nsize = 1\n[[world.rocks]]\ntype='polygon'\nvertices=[[0,0],[1,0],[0,1]]\nradius=1\n",
     r"world\.rocks\[0\]\.radius"),
    ("[world]\nsize = 100\n[world.random]\nseed = 1\nmines = 3\n", r"world\.random\.mines"),
    ("[world]\nsize = 100\n[world.random]\nseed = 1\nsize = 3\n", r"world\.random\.size"),
])
def test_unknown_keys_named(snippet, key):
    with pytest.raises(WorldConfigError, match=rf"f\.toml: unknown key '{key}'"):
        world_from_toml(tomllib.loads(snippet)["world"], source="f.toml")


@pytest.mark.parametrize("snippet, msg", [
    ("[world]\n", "f.toml: missing key 'world.size'"),
    ("[world]\nsize = -1\n", "f.toml: key 'world.size' must be > 0, got -1"),
    ("[world]\nsize = 10\n[[world.rocks]]\ntype='blob'\n",
     r"f\.toml: key 'world\.rocks\[0\]\.type' must be one of \"circle\", \"polygon\", got 'blob'"),
    ("[world]\nsize = 10\n[[world.rocks]]\ntype='circle'\ncenter=[0,0]\nradius=0\n",
     r"f\.toml: key 'world\.rocks\[0\]\.radius' must be > 0, got 0"),
    ("[world]\nsize = 10\n[[world.rocks]]\ntype='polygon'\nvertices=[[0,0],[1,0]]\n",
     r"f\.toml: key 'world\.rocks\[0\]\.vertices': a polygon needs >= 3 vertices, got 2"),
    ("[world]\nsize = 10\nmines = [[1, 2], [3]]\n", r"f\.toml: key 'world\.mines\[1\]' must be a list of 2 numbers"),
    ("[world]\nsize = 10\n[world.random]\nseed = 1\npolygon_fraction = 2.0\n",
     r"f\.toml: \[world\.random\]: random world: polygon_fraction must be in \[0, 1\]"),
    ("[world]\nsize = 10\n[world.random]\nmine_count=1\n", "needs 'seed'"),
])
def test_invalid_world(snippet, msg):
    with pytest.raises(WorldConfigError, match=msg):
        world_from_toml(tomllib.loads(snippet)["world"], source="f.toml")


def test_random_world_is_seeded_and_respects_clearances():
    spec = RandomWorldSpec(size=300, rock_density_per_km2=1000, mine_count=25, start_center=(20, 150),
                           start_radius=15, start_clearance=5, lane=((0, 150), (300, 150)), lane_half_width=6,
                           mine_rock_clearance=2.0, border_clearance=3.0)
    a = random_world(spec, np.random.default_rng(3))
    b = random_world(spec, np.random.default_rng(3))
    assert_allclose(a.circles, b.circles) and len(a.polygons) == len(b.polygons)
    assert_allclose(a.mines, b.mines)
    assert a.rock_count > 30 and len(a.mines) == 25
    # start region + clearance and the lane are free of rock
    g = np.linspace(0, 300, 301)
    gx, gy = np.meshgrid(g, g)
    sd = signed_distance(a, gx, gy)
    near_start = np.hypot(gx - 20, gy - 150) < 15 + 5
    in_lane = np.abs(gy - 150) < 6
    assert np.all(sd[near_start] > 0) and np.all(sd[in_lane] > 0)
    assert np.all(distance_to_border(a, gx, gy)[sd <= 0] >= 3 - 1e-9)
    mines = a.mines
    assert np.all(signed_distance(a, mines[:, 0], mines[:, 1]) >= 2.0)
    assert np.all(np.hypot(mines[:, 0] - 20, mines[:, 1] - 150) >= 20)
    assert np.all(np.abs(mines[:, 1] - 150) >= 6 + 5)


def test_mines_in_lane_option():
    base = dict(size=200, rock_density_per_km2=300, mine_count=200, lane=((0, 100), (200, 100)), lane_half_width=10)
    a = random_world(RandomWorldSpec(**base), np.random.default_rng(1))
    b = random_world(RandomWorldSpec(**base, mines_in_lane=True), np.random.default_rng(1))
    assert not np.any(np.abs(a.mines[:, 1] - 100) < 10)
    assert np.any(np.abs(b.mines[:, 1] - 100) < 10)
    assert np.all(signed_distance(b, np.linspace(0, 200, 401), np.full(401, 100.0)) > 0)


def test_random_world_polygons_include_concave():
    spec = RandomWorldSpec(size=500, rock_density_per_km2=400, polygon_fraction=1.0, concave_fraction=1.0,
                           mine_count=0)
    w = random_world(spec, np.random.default_rng(0))
    assert len(w.polygons) > 10 and len(w.circles) == 0
    # a star polygon's centroid-ish centre is inside, its convex hull is not filled
    from scipy.spatial import ConvexHull
    p = w.polygons[0]
    hull_area = ConvexHull(p).volume
    area = 0.5 * abs(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    assert area < 0.9 * hull_area


def test_random_world_too_crowded_raises():
    spec = RandomWorldSpec(size=20, rock_density_per_km2=0, mine_count=5, start_center=(10, 10),
                           start_radius=30)
    with pytest.raises(WorldConfigError, match="mines"):
        random_world(spec, np.random.default_rng(0))


def test_random_from_toml_adds_to_explicit():
    t = tomllib.loads(TOML + "\n[world.random]\nseed = 4\nmine_count = 3\nrock_density_per_km2 = 0.0\n")
    w = world_from_toml(t["world"], source="s.toml")
    assert len(w.mines) == 5 and w.rock_count == 2
