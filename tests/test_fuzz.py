"""Fuzzing of maps (hypothesis): random polygon maps and occupancy grids, shifted
and scaled, in all three decompositions. Each map builds or raises a documented
jaxfield error; each built field certifies, every start reaches the goal, and no
saved state and no chord between saved states leaves the free space.

A small budget runs in the default suite; `-m slow` runs a larger one. The
packed arrays are bucketed, so most examples reuse the rollout compiled for an
earlier one."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings, strategies as st
from shapely import affinity
from shapely.geometry import Polygon, box

import jaxfield as jf

import maps
from helpers import shared

METHODS = ("convex", "triangles", "trapezoids")
FAST = settings(max_examples=6, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SLOW = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@st.composite
def polygon_maps(draw):
    """Obstacles in [0, 10]^2: rectangles and triangles, overlapping each other,
    touching and crossing the boundary, some tiny; long collinear runs come from
    rectangles sharing an edge line."""
    k = draw(st.integers(1, 9))
    obstacles = []
    for _ in range(k):
        x, y = draw(st.floats(-1, 10)), draw(st.floats(-1, 10))
        if draw(st.booleans()):
            w, h = draw(st.floats(0.05, 3)), draw(st.floats(0.05, 3))
            obstacles.append(box(x, y, x + w, y + h))
        else:
            pts = [(x, y)] + [(x + draw(st.floats(-2, 2)), y + draw(st.floats(-2, 2)))
                              for _ in range(2)]
            poly = Polygon(pts)
            if poly.is_valid and poly.area > 1e-3:
                obstacles.append(poly)
    if draw(st.booleans()):   # a wall on a shared line: a long collinear run
        y = draw(st.floats(2, 8))
        obstacles += [box(0, y, 3, y + 0.3), box(3, y, 6, y + 0.3)]
    return shapely.difference(box(0, 0, 10, 10), shapely.union_all(obstacles))


@st.composite
def grid_maps(draw):
    """Occupancy grids with obstacle squares touching at corners and many one-cell holes."""
    n = draw(st.integers(5, 12))
    cells = draw(st.lists(st.booleans(), min_size=n * n, max_size=n * n))
    grid = np.array(cells).reshape(n, n)
    grid[0, 0] = False
    return grid


def _transform(geom, offset, scale):
    return affinity.affine_transform(geom, [scale, 0, 0, scale, offset[0], offset[1]])


transforms = st.sampled_from([((0.0, 0.0), 1.0), ((5e5, 5e6), 1.0), ((0.0, 0.0), 1e-3),
                              ((-3e4, 2e3), 1e3)])


def _check_map(free, method, offset, scale, seed):
    """Build (or meet a documented error) and check everything a user receives."""
    free = _transform(free, offset, scale)
    comps = list(getattr(free, "geoms", [free]))
    if not comps or free.is_empty:
        return "empty"
    largest = max(comps, key=lambda p: p.area)
    rng = np.random.default_rng(seed)
    try:
        env = jf.Environment(largest, None, None)
        goal = maps.sample_free(env, 1, seed=seed)[0]
        env = env.with_goal(goal)
        field = jf.build_field(env, method=method)
    except jf.JaxfieldError:
        return "refused"   # a documented, named error (not a crash)
    cert = jf.certify(field)
    assert cert.ok, cert.summary()
    starts = maps.sample_free(env, 12, seed=int(rng.integers(1 << 30)))
    lo, hi = np.asarray(env.free.bounds).reshape(2, 2)
    diag = float(np.linalg.norm(hi - lo))
    r = jf.rollout(shared(field), starts, dt=diag / 300, steps=4000)
    P = np.asarray(r.positions, np.float64)
    assert bool(np.asarray(r.reached).all()), "a start did not reach the goal"
    inside = shapely.intersects_xy(env.free, P[..., 0], P[..., 1])
    assert inside.all(), "a saved state outside the free space"
    assert shapely.covered_by(shapely.linestrings(P), env.free).all(), "a chord outside"
    return "ok"


@FAST
@given(free=polygon_maps(), method=st.sampled_from(METHODS), tr=transforms,
       seed=st.integers(0, 1000))
def test_random_polygon_maps(free, method, tr, seed):
    _check_map(free, method, tr[0], tr[1], seed)


def test_goal_closer_to_a_face_than_a_step():
    """The map hypothesis found (shrunk): a wall from the left boundary, the goal
    0.02 from a trapezoid's face, so its goal ball (radius 0.009) is far smaller
    than the step (diagonal / 300 = 0.047). RK4's stages used to land on both sides
    of the goal and cancel (a fixed point 0.01 from it: 9 of 12 starts halted
    there); a step is now cut to the goal's distance."""
    free = shapely.from_wkt("POLYGON ((0 10, 10 10, 10 0, 0 0, 0 2, 3 2, 6 2, 6 2.3, 3 2.3, "
                            "0 2.3, 0 10))")
    env = jf.Environment(free, None, None).with_goal([6.369616873214543, 2.697867137638703])
    field = jf.build_field(env, method="trapezoids")
    assert field.geometry.goal_radius < 0.01
    assert _check_map(free, "trapezoids", (0.0, 0.0), 1.0, 0) == "ok"


def test_wall_nearly_straight_with_its_exit_face():
    """A corridor 0.002 high under an obstacle (found by the slow fuzz test): in the
    convex decomposition its wall meets the exit face 0.012 degrees from straight,
    so the wall's inward normal is admissible by 1 - cos = 2.4e-8, which is 0 in
    float32. face_slots tilts it into its cone: the field certifies with margin."""
    free = shapely.from_wkt("POLYGON ((0 10, 10 10, 10 0, 0 0, 0 0.001953125, 1 0.001953125, "
                            "1 1.001953125, 0 1.001953125, 0 10))")
    env = jf.Environment(free, (6.36961687, 2.69786714), None)
    cert = jf.certify(jf.build_field(env, method="convex"))
    assert cert.ok, cert.summary()
    assert cert.margins["def3-bisector"] >= 5e-4


def test_sliver_below_float32_resolution_is_refused():
    """A 6e-8 sliver on a 10 x 10 map (found by the slow fuzz test; its face normal
    was noise and the field failed its certificate) is refused by name."""
    free = shapely.from_wkt("POLYGON ((0 10, 10 10, 10 0, 1.0000000596046448 0, "
                            "1.0000000596046448 1.5, 5.960464477539063e-8 1.5, "
                            "5.960464477539063e-8 1, 0 1, 0 2, 3 2, 6 2, 6 2.3, 3 2.3, 0 2.3, 0 10))")
    with pytest.raises(jf.InvalidGeometryError, match="shorter than the field resolves"):
        jf.Environment(free, None, None)


@FAST
@given(grid=grid_maps(), method=st.sampled_from(METHODS), tr=transforms,
       seed=st.integers(0, 1000))
def test_random_occupancy_grids(grid, method, tr, seed):
    try:
        env = jf.Environment.from_occupancy(grid, resolution=1.0)
    except jf.JaxfieldError:
        return
    _check_map(env.free, method, tr[0], tr[1], seed)


@pytest.mark.slow
@SLOW
@given(free=polygon_maps(), method=st.sampled_from(METHODS), tr=transforms,
       seed=st.integers(0, 1000))
def test_random_polygon_maps_many(free, method, tr, seed):
    _check_map(free, method, tr[0], tr[1], seed)


@pytest.mark.slow
@SLOW
@given(grid=grid_maps(), method=st.sampled_from(METHODS), tr=transforms,
       seed=st.integers(0, 1000))
def test_random_occupancy_grids_many(grid, method, tr, seed):
    try:
        env = jf.Environment.from_occupancy(grid, resolution=1.0)
    except jf.JaxfieldError:
        return
    _check_map(env.free, method, tr[0], tr[1], seed)
