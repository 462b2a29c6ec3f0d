"""Tests of `jaxfield._geometry.env` (loading, validation, cleaning, inflation) and `tests/maps.py`."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import shapely
from maps import ALL_MAPS, sample_free
from shapely.geometry import MultiPolygon, Polygon, box

from jaxfield._geometry.env import Environment, example_environment, load_environment
from jaxfield._errors import (
    EmptyFreeSpaceError,
    EnvironmentError,
    EnvironmentFormatError,
    GoalError,
    InvalidGeometryError,
    NonFiniteCoordinateError,
    SelfIntersectionError,
    StartError,
)

SQUARE = box(0.0, 0.0, 4.0, 4.0)


def feature(role, geom):
    props = {} if role is None else {"role": role}
    return {"type": "Feature", "properties": props, "geometry": geom}


def poly_geojson(geom):
    return json.loads(json.dumps(shapely.geometry.mapping(geom)))


def collection(*features):
    return {"type": "FeatureCollection", "features": list(features)}


BOUNDARY = feature("boundary", poly_geojson(SQUARE))


def write_json(tmp_path, obj, name="map.geojson"):
    path = tmp_path / name
    path.write_text(json.dumps(obj))
    return path


def ring_points(env, per_edge=16):
    """Vertices of every ring of `env.free` plus `per_edge - 1` points inside each edge."""
    rings = [c.exterior for c in env.components]
    rings += [h for c in env.components for h in c.interiors]
    t = np.linspace(0.0, 1.0, per_edge + 1)[:-1, None]
    out = []
    for ring in rings:
        xy = np.asarray(ring.coords)
        out.append((xy[:-1, None, :] * (1 - t) + xy[1:, None, :] * t).reshape(-1, 2))
    return np.concatenate(out)


def assert_clean_rings(env):
    """No consecutive (near-)duplicates, no straight angles, CCW exteriors, CW holes."""
    tol = env.tol
    for comp in env.components:
        assert comp.exterior.is_ccw
        for h in comp.interiors:
            assert not h.is_ccw
        for ring in [comp.exterior, *comp.interiors]:
            xy = np.asarray(ring.coords)[:-1]
            a, c = np.roll(xy, 1, axis=0), np.roll(xy, -1, axis=0)
            assert (np.hypot(*(xy - a).T) > tol).all(), "consecutive duplicate vertices"
            ac, ab = c - a, xy - a
            dist = np.abs(ac[:, 0] * ab[:, 1] - ac[:, 1] * ab[:, 0]) / np.hypot(*ac.T)
            assert (dist > tol).all(), "straight angle left in the ring"


# ---------------------------------------------------------------------------------------
# bad inputs: one test each
# ---------------------------------------------------------------------------------------


def test_nan_in_free_space():
    with pytest.warns(RuntimeWarning):  # shapely warns while building the ring
        poly = Polygon([(0, 0), (1, math.nan), (1, 1), (0, 1)])
    with pytest.raises(NonFiniteCoordinateError, match=r"vertex 1 .*ring 0"):
        Environment(poly)


def test_inf_in_geojson_feature(tmp_path):
    obst = {"type": "Polygon", "coordinates": [[[1, 1], [2, 1], [2, math.inf], [1, 1]]]}
    path = write_json(tmp_path, collection(BOUNDARY, feature("obstacle", obst)))
    with pytest.raises(NonFiniteCoordinateError, match=r"feature 1 \(obstacle\).*inf"):
        load_environment(path)


def test_nan_goal_and_start():
    with pytest.raises(NonFiniteCoordinateError, match="goal"):
        Environment(SQUARE, goal=(math.nan, 1.0))
    with pytest.raises(NonFiniteCoordinateError, match="start 1"):
        Environment(SQUARE, goal=(1.1, 1.3), starts=[(1.0, 2.0), (math.inf, 1.0)])


def test_self_intersection_names_location():
    bowtie = Polygon([(0, 0), (2, 2), (2, 0), (0, 2)])
    with pytest.raises(SelfIntersectionError, match=r"ring 0 .*Self-intersection\[1 1\]"):
        Environment(bowtie)


def test_self_intersecting_obstacle_names_feature(tmp_path):
    bowtie = {"type": "Polygon", "coordinates": [[[1, 1], [3, 3], [3, 1], [1, 3], [1, 1]]]}
    path = write_json(tmp_path, collection(BOUNDARY, feature("obstacle", bowtie)))
    with pytest.raises(SelfIntersectionError, match=r"feature 1 \(obstacle\).*\[2 2\]"):
        load_environment(path)


def test_too_few_points_is_invalid_geometry():
    degenerate = Polygon([(0, 0), (1, 0), (1, 0), (0, 0)])
    with pytest.raises(InvalidGeometryError, match="distinct point") as info:
        Environment(degenerate)
    assert not isinstance(info.value, SelfIntersectionError)


def test_ring_not_closed_is_invalid_geometry(tmp_path):
    open_ring = {"type": "Polygon", "coordinates": [[[0, 0], [4, 0], [4, 4], [0, 4]]]}
    path = write_json(tmp_path, collection(feature("boundary", open_ring)))
    with pytest.raises(InvalidGeometryError, match=r"feature 0 \(boundary\): ring 0 is not closed"):
        load_environment(path)


def test_hole_outside_shell_is_invalid_geometry():
    poly = Polygon(SQUARE.exterior.coords, [[(5, 5), (6, 5), (6, 6)]])
    with pytest.raises(InvalidGeometryError, match="Hole lies outside shell"):
        Environment(poly)


def test_not_a_polygon():
    with pytest.raises(InvalidGeometryError, match="LineString"):
        Environment(shapely.LineString([(0, 0), (1, 1)]))


def test_empty_free_space(tmp_path):
    with pytest.raises(EmptyFreeSpaceError):
        Environment(Polygon())
    cover = box(-1.0, -1.0, 5.0, 5.0)
    path = write_json(tmp_path, collection(BOUNDARY, feature("obstacle", poly_geojson(cover))))
    with pytest.raises(EmptyFreeSpaceError, match="cover"):
        load_environment(path)


def test_sliver_free_space_is_empty():
    with pytest.raises(EmptyFreeSpaceError):
        Environment(box(0.0, 0.0, 1.0, 1e-14))


def test_goal_outside():
    with pytest.raises(GoalError, match=r"goal \(5.5, 1\) is outside"):
        Environment(SQUARE, goal=(5.5, 1.0))


def test_goal_in_obstacle():
    free = SQUARE.difference(box(1, 1, 2, 2))
    with pytest.raises(GoalError, match="outside"):
        Environment(free, goal=(1.5, 1.5))


def test_goal_on_boundary():
    with pytest.raises(GoalError, match="outside|boundary"):
        Environment(SQUARE, goal=(4.0, 1.3))
    # inside by less than tol
    with pytest.raises(GoalError, match="boundary"):
        Environment(SQUARE, goal=(4.0 - 1e-12, 1.3))


def test_goal_shape():
    with pytest.raises(GoalError, match="shape"):
        Environment(SQUARE, goal=(1.0, 2.0, 3.0))


def test_start_outside():
    with pytest.raises(StartError, match=r"start 1 \(9, 9\) is outside"):
        Environment(SQUARE, goal=(1.1, 1.3), starts=[(2.0, 2.0), (9.0, 9.0)])


def test_start_in_other_component():
    free = MultiPolygon([box(0, 0, 1, 1), box(2, 0, 3, 1)])
    with pytest.raises(StartError, match=r"start 0 .*component 1.*component 0"):
        Environment(free, goal=(0.51, 0.47), starts=[(2.5, 0.5)])
    # without a goal it is fine
    env = Environment(free, starts=[(2.5, 0.5), (0.3, 0.3)])
    assert list(env.component_index(env.starts)) == [1, 0]


def test_starts_shape():
    with pytest.raises(StartError, match="shape"):
        Environment(SQUARE, starts=np.zeros((3, 3)))


# ---------------------------------------------------------------------------------------
# file formats
# ---------------------------------------------------------------------------------------


def test_load_feature_collection(tmp_path):
    obj = collection(
        feature("boundary", poly_geojson(box(0, 0, 3, 2))),
        feature("boundary", poly_geojson(box(2.5, 0, 6, 2))),  # overlapping: union
        feature("obstacle", poly_geojson(box(1, 0.5, 1.5, 1))),
        feature("obstacle", poly_geojson(box(5.5, -1, 7, 1))),  # crosses the boundary
        feature("goal", {"type": "Point", "coordinates": [4.27, 1.33]}),
        feature("starts", {"type": "MultiPoint", "coordinates": [[0.3, 0.3], [2.7, 1.7]]}),
        feature("starts", {"type": "Point", "coordinates": [5.8, 1.6]}),
    )
    env = load_environment(write_json(tmp_path, obj))
    assert len(env.components) == 1
    assert env.free.area == pytest.approx(12 - 0.25 - 0.5)
    np.testing.assert_array_equal(env.goal, [4.27, 1.33])
    np.testing.assert_array_equal(env.starts, [[0.3, 0.3], [2.7, 1.7], [5.8, 1.6]])
    np.testing.assert_array_equal(env.bounds, [[0, 0], [6, 2]])
    assert env.dim == 2 and env.diameter == pytest.approx(math.hypot(6, 2))


def test_load_bare_geometry_and_roleless_feature(tmp_path):
    free = SQUARE.difference(box(1, 1, 2, 2))
    env = load_environment(write_json(tmp_path, poly_geojson(free), "bare.json"))
    assert env.free.equals(free) and env.goal is None and env.starts is None
    env = load_environment(write_json(tmp_path, feature(None, poly_geojson(free)), "feat.geojson"))
    assert env.free.equals(free)


def test_load_wkt(tmp_path):
    path = tmp_path / "map.wkt"
    path.write_text("POLYGON ((0 0, 4 0, 4 4, 0 4, 0 0), (1 1, 1 2, 2 2, 2 1, 1 1))\n")
    env = load_environment(path)
    assert env.free.area == pytest.approx(15.0)
    assert len(env.free.interiors) == 1


def test_format_errors(tmp_path):
    with pytest.raises(EnvironmentFormatError, match=r"map\.txt.*suffix"):
        load_environment(tmp_path / "map.txt")
    missing = tmp_path / "missing.geojson"
    with pytest.raises(EnvironmentFormatError, match="missing.geojson"):
        load_environment(missing)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(EnvironmentFormatError, match=r"bad\.json: unreadable JSON"):
        load_environment(bad)
    badwkt = tmp_path / "bad.wkt"
    badwkt.write_text("POLYGON ((0 0, 1")
    with pytest.raises(EnvironmentFormatError, match=r"bad\.wkt: unreadable WKT"):
        load_environment(badwkt)
    line = tmp_path / "line.wkt"
    line.write_text("LINESTRING (0 0, 1 1)")
    with pytest.raises(EnvironmentFormatError, match="LineString"):
        load_environment(line)


def test_missing_and_unknown_role(tmp_path):
    b = feature("boundary", poly_geojson(SQUARE))
    pt = {"type": "Point", "coordinates": [1.1, 1.2]}
    with pytest.raises(EnvironmentFormatError, match="feature 2 has no properties.role"):
        obj = collection(b, feature("goal", pt), feature(None, pt))
        load_environment(write_json(tmp_path, obj))
    with pytest.raises(EnvironmentFormatError, match="feature 1 has unknown role 'wall'"):
        load_environment(write_json(tmp_path, collection(b, feature("wall", pt))))
    with pytest.raises(EnvironmentFormatError, match="no feature with role 'boundary'"):
        load_environment(write_json(tmp_path, collection(feature("goal", pt))))
    with pytest.raises(EnvironmentFormatError, match="2 goal features"):
        obj = collection(b, feature("goal", pt), feature("goal", pt))
        load_environment(write_json(tmp_path, obj))


def test_round_trip_geojson(tmp_path):
    env = example_environment("office")
    path = write_json(tmp_path, env.to_geojson())
    back = load_environment(path)
    assert back.free.equals(env.free)
    assert shapely.get_num_coordinates(back.free) == shapely.get_num_coordinates(env.free)
    np.testing.assert_array_equal(back.goal, env.goal)
    np.testing.assert_array_equal(back.starts, env.starts)
    assert Environment.from_geojson(env.to_geojson()).free.equals(env.free)


# ---------------------------------------------------------------------------------------
# the packaged map
# ---------------------------------------------------------------------------------------


def test_office_map():
    env = example_environment()
    assert env.free.is_valid
    assert len(env.components) == 1
    assert env.contains(env.goal[None]).all()
    assert env.distance_to_boundary(env.goal) > 0.5
    assert env.starts.shape[0] >= 8
    assert (env.component_index(env.starts) == 0).all()
    assert shapely.get_num_coordinates(env.free) < 300
    assert len(env.free.interiors) >= 5  # furniture and free-standing walls
    coords = shapely.get_coordinates(env.free)
    assert not np.isin(env.goal[0], coords[:, 0]) and not np.isin(env.goal[1], coords[:, 1])
    assert_clean_rings(env)


def test_unknown_example():
    with pytest.raises(EnvironmentFormatError, match="office"):
        example_environment("nope")


# ---------------------------------------------------------------------------------------
# cleaning, immutability, queries
# ---------------------------------------------------------------------------------------


def test_cleaning_duplicates_and_collinear():
    ext = [(0, 0), (1, 0), (1, 0), (2, 0), (2, 1e-13), (2, 1), (2, 2), (1, 2 + 1e-13),
           (1 + 1e-12, 2), (0, 2), (0, 1), (0, 1e-12)]
    hole = [(0.5, 0.5), (0.5, 1.0), (0.5, 1.5), (1.5, 1.5), (1.5, 0.5), (1.0, 0.5)]
    env = Environment(Polygon(ext, [hole]))
    assert_clean_rings(env)
    assert shapely.get_num_coordinates(env.free.exterior) == 5
    assert shapely.get_num_coordinates(env.free.interiors[0]) == 5
    assert env.free.area == pytest.approx(3.0)


def test_cleaning_collinear_first_vertex_and_orientation():
    # first vertex in the middle of an edge; clockwise exterior, counter-clockwise hole
    hole = [(0.5, 0.5), (1.5, 0.5), (1.5, 1.5), (0.5, 1.5)]
    poly = Polygon([(1, 0), (0, 0), (0, 2), (2, 2), (2, 0)], [hole])
    env = Environment(poly)
    assert_clean_rings(env)
    assert shapely.get_num_coordinates(env.free.exterior) == 5


def test_cleaning_touching_rings():
    # a hole touching the exterior at one point and two holes sharing a vertex
    holes = [[(0, 2), (1, 1), (1, 3)], [(2, 2), (3, 2), (3, 3)], [(2, 2), (2.6, 1.4), (2.0, 1.3)]]
    poly = Polygon(SQUARE.exterior.coords, holes)
    env = Environment(poly)
    assert env.free.is_valid
    assert env.free.area <= poly.area
    assert env.free.area == pytest.approx(poly.area, abs=1e-9)
    rings = [env.free.exterior, *env.free.interiors]
    for i in range(len(rings)):
        for j in range(i + 1, len(rings)):
            assert rings[i].distance(rings[j]) > 0
    assert_clean_rings(env)
    # two components sharing a vertex
    env = Environment(MultiPolygon([box(0, 0, 1, 1), box(1, 1, 2, 2)]))
    assert len(env.components) == 2
    assert env.components[0].distance(env.components[1]) > 0


def test_immutable_and_with():
    env = Environment(SQUARE, goal=(1.1, 1.3))
    with pytest.raises(dataclasses.FrozenInstanceError):
        env.goal = np.zeros(2)
    with pytest.raises(ValueError):
        env.goal[0] = 3.0  # read-only array
    env2 = env.with_goal((3.1, 2.7)).with_starts([(0.5, 0.5)])
    np.testing.assert_array_equal(env.goal, [1.1, 1.3])
    np.testing.assert_array_equal(env2.goal, [3.1, 2.7])
    assert env2.starts.shape == (1, 2) and env.starts is None
    with pytest.raises(GoalError):
        env.with_goal((7.0, 1.0))
    with pytest.raises(StartError):
        env.with_starts([(7.0, 1.0)])


def test_contains_and_component_index():
    env = Environment(MultiPolygon([box(0, 0, 1, 1), box(2, 0, 3, 1)]))
    pts = np.array([[0.5, 0.5], [2.5, 0.5], [1.5, 0.5], [1.0, 0.5]])
    np.testing.assert_array_equal(env.contains(pts), [True, True, False, False])
    np.testing.assert_array_equal(env.component_index(pts), [0, 1, -1, -1])
    assert env.component_index(pts.reshape(2, 2, 2)).shape == (2, 2)
    assert env.contains(np.array([0.5, 0.5])).shape == ()


# ---------------------------------------------------------------------------------------
# inflation
# ---------------------------------------------------------------------------------------


def assert_conservative(env, radius, quad_segs=8):
    inflated = env.inflate(radius, quad_segs=quad_segs)
    pts = ring_points(inflated)
    assert env.contains(pts).all()
    # inside the free space, the distance to the complement is the distance to the boundary
    assert env.distance_to_boundary(pts).min() >= radius * (1 - 1e-9)
    # and not absurdly conservative: points with clearance above the analytic bound stay
    # free (1.1 % above the radius for quad_segs=8)
    bound = 1.0 / math.cos(3 * math.pi / (8 * quad_segs))
    probe = sample_free(env, 2000, seed=3)
    far = probe[env.distance_to_boundary(probe) >= 1.001 * bound * radius]
    assert inflated.contains(far).all()
    return inflated


@pytest.mark.parametrize("quad_segs", [1, 2, 8])
def test_inflate_conservative_office(quad_segs):
    env = example_environment()
    inflated = assert_conservative(env, 0.25, quad_segs)
    assert inflated.goal is not None and inflated.starts.shape == env.starts.shape


@pytest.mark.parametrize("quad_segs", [1, 3, 8])
def test_inflate_conservative_convex_corner(quad_segs):
    # a convex obstacle (sharp triangle) plus a square one: the rounded joins matter
    triangle = Polygon([(1, 1), (2.5, 1.2), (1.3, 1.6)])
    free = SQUARE.difference(triangle).difference(box(2.5, 2.5, 3, 3))
    assert_conservative(Environment(free), 0.3, quad_segs)


def test_inflate_radius_zero_and_negative():
    env = Environment(SQUARE, goal=(1.1, 1.3))
    assert env.inflate(0.0) is env
    with pytest.raises(EnvironmentError, match="radius"):
        env.inflate(-0.1)
    with pytest.raises(ValueError):
        env.inflate(math.nan)


def test_inflate_errors():
    env = Environment(SQUARE, goal=(1.1, 1.3), starts=[(2.0, 2.0), (0.2, 3.0)])
    with pytest.raises(EmptyFreeSpaceError, match="radius 2.5"):
        env.inflate(2.5)
    with pytest.raises(GoalError, match="within radius 1.2 of an obstacle"):
        env.inflate(1.2)
    with pytest.raises(StartError, match=r"start 1 \(0.2, 3\) is within radius 0.3"):
        env.inflate(0.3)


def test_inflate_split_keeps_components():
    # two rooms joined by a corridor 0.2 wide: a disc of radius 0.15 cannot pass
    free = shapely.union_all([box(0, 0, 2, 2), box(2, 0.9, 3, 1.1), box(3, 0, 5, 2)])
    env = Environment(free, goal=(0.71, 0.93))
    inflated = env.inflate(0.15)
    assert len(inflated.components) == 2
    assert inflated.component_index(inflated.goal[None])[0] >= 0
    with pytest.raises(StartError, match="start 0 .*separates"):
        env.with_starts([(4.2, 1.3)]).inflate(0.15)


# ---------------------------------------------------------------------------------------
# the generators of tests/maps.py
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(ALL_MAPS))
def test_generated_maps(name):
    env = ALL_MAPS[name]()
    assert env.free.is_valid
    assert len(env.components) == 1
    assert env.goal is not None and env.contains(env.goal[None]).all()
    assert env.distance_to_boundary(env.goal) > 0.05
    assert env.starts is not None and (env.component_index(env.starts) == 0).all()
    assert shapely.get_num_coordinates(env.free) < 400
    coords = shapely.get_coordinates(env.free)
    assert not np.isin(env.goal[0], coords[:, 0]) and not np.isin(env.goal[1], coords[:, 1])
    pts = sample_free(env, 300, seed=1)
    assert pts.shape == (300, 2) and pts.dtype == np.float64
    assert env.contains(pts).all()
    assert env.distance_to_boundary(pts).min() >= 1e-3 * env.diameter
    np.testing.assert_array_equal(pts, sample_free(env, 300, seed=1))


@pytest.mark.parametrize("name", ["rooms", "maze", "clutter", "spiral"])
def test_generated_maps_are_seeded(name):
    a, b, c = ALL_MAPS[name](seed=0), ALL_MAPS[name](seed=0), ALL_MAPS[name](seed=1)
    assert a.free.equals(b.free) and np.array_equal(a.goal, b.goal)
    assert not (a.free.equals(c.free) and np.array_equal(a.goal, c.goal))


def test_generator_parameters():
    m = ALL_MAPS["maze"](seed=2, n=4)
    assert np.allclose(m.bounds, [[0, 0], [4, 4]])
    s = ALL_MAPS["spiral"](turns=3)
    assert s.free.is_valid and len(s.components) == 1
    c = ALL_MAPS["clutter"](seed=1, n_obstacles=60)
    assert len(c.free.interiors) > 10


def test_u_trap_starts_inside_the_u():
    env = ALL_MAPS["u_trap"]()
    hull = shapely.convex_hull(box(0, 0, 10, 6).difference(env.free))
    assert shapely.contains_xy(hull, env.starts[:, 0], env.starts[:, 1]).all()
    assert not shapely.contains_xy(hull, *env.goal)
