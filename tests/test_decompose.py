"""Tests of the 2-D decompositions (convex / triangles / trapezoids) and of the
cell checker."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPolygon, Polygon, box

import jaxfield as jf
from jaxfield._geometry.decompose import METHODS, check_cells, decompose_polygons
from jaxfield._errors import DecompositionError


def _sq(x, y, s):
    return [(x, y), (x, y + s), (x + s, y + s), (x + s, y)]  # CW hole ring


SQUARE = box(0.0, 0.0, 4.0, 4.0)
SQUARE_HOLE = Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [_sq(1, 1, 2)])
L_SHAPE = Polygon([(0, 0), (3, 0), (3, 1), (1, 1), (1, 3), (0, 3)])
U_SHAPE = Polygon([(0, 0), (3, 0), (3, 3), (2, 3), (2, 1), (1, 1), (1, 3), (0, 3)])
COMB = Polygon(
    [(0, 0), (7, 0), (7, 3), (6, 3), (6, 1), (5, 1), (5, 3), (4, 3), (4, 1), (3, 1), (3, 3),
     (2, 3), (2, 1), (1, 1), (1, 3), (0, 3)]
)
# grid-aligned rectangles: many equal x (and y) coordinates
GRID = Polygon(
    [(0, 0), (10, 0), (10, 10), (0, 10)],
    [_sq(x, y, 1) for x in (1, 3, 5, 7) for y in (1, 3, 5, 7)],
)
# several holes, some non-convex, shared x coordinates, a slanted outer ring
MANY_HOLES = Polygon(
    [(0, 0), (12, -1), (13, 8), (6, 10), (-1, 9)],
    [
        [(1, 1), (1, 4), (2, 4), (2, 2), (3, 2), (3, 1)],  # L-shaped hole (CW)
        [(5, 1), (5, 3), (7, 3), (7, 2.5), (6, 2.5), (6, 1.5), (7, 1.5), (7, 1)],  # C-shape
        [(9, 2), (10, 5), (11, 2)],  # triangle
        [(1, 6), (1, 7), (3, 7), (3, 6)],  # rectangle sharing x = 1, 3 with the L
        [(5, 5), (6, 8), (7, 5), (6, 6)],  # non-convex arrow
    ],
)
TWO = MultiPolygon([box(0, 0, 2, 2), Polygon([(3, 0), (6, 0), (6, 3), (5, 1), (3, 3)])])

SHAPES = {
    "square": SQUARE,
    "square_hole": SQUARE_HOLE,
    "L": L_SHAPE,
    "U": U_SHAPE,
    "comb": COMB,
    "grid": GRID,
    "many_holes": MANY_HOLES,
    "two": TWO,
}


def _cross_at_vertices(cell):
    e_in = cell - np.roll(cell, 1, axis=0)
    e_out = np.roll(cell, -1, axis=0) - cell
    return e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", sorted(SHAPES))
def test_shapes_pass_check(name, method):
    free = SHAPES[name]
    assert free.is_valid
    cells = decompose_polygons(free, method)
    check_cells(free, cells)
    for c in cells:
        assert c.dtype == np.float64 and c.ndim == 2 and c.shape[1] == 2 and len(c) >= 3


@pytest.mark.parametrize("method", METHODS)
def test_orientation_of_input_does_not_matter(method):
    free = shapely.orient_polygons(MANY_HOLES, exterior_cw=True)
    cells = decompose_polygons(free, method)
    check_cells(free, cells)


def test_default_is_convex_and_methods_listed():
    assert METHODS == ("convex", "triangles", "trapezoids")
    a = decompose_polygons(GRID)
    b = decompose_polygons(GRID, "convex")
    assert len(a) == len(b)
    with pytest.raises(DecompositionError, match="unknown decomposition method"):
        decompose_polygons(GRID, "voronoi")


def test_bad_input_raises():
    with pytest.raises(DecompositionError):
        decompose_polygons(shapely.LineString([(0, 0), (1, 1)]))
    with pytest.raises(DecompositionError):
        decompose_polygons(Polygon())
    with pytest.raises(DecompositionError, match="not strictly inside"):
        decompose_polygons(SQUARE, goal=(5.0, 5.0))
    with pytest.raises(DecompositionError, match="not strictly inside"):
        decompose_polygons(SQUARE, goal=(0.0, 2.0))  # on the boundary


def test_trivial_cells():
    (c,) = decompose_polygons(SQUARE, "convex")
    assert len(c) == 4
    (c,) = decompose_polygons(SQUARE, "trapezoids")
    assert len(c) == 4
    assert len(decompose_polygons(SQUARE, "triangles")) == 2


@pytest.mark.parametrize("name", ["grid", "many_holes", "comb", "square_hole", "U"])
def test_convex_has_fewer_cells_than_triangles(name):
    free = SHAPES[name]
    conv = decompose_polygons(free, "convex")
    tri = decompose_polygons(free, "triangles")
    assert len(conv) < len(tri)
    scale = np.hypot(*np.subtract(free.bounds[2:], free.bounds[:2]))
    for c in conv:
        cr = _cross_at_vertices(c)
        assert np.all(cr > 1e-12 * scale**2)
        # no straight angle even up to a generous relative tolerance
        e_in = c - np.roll(c, 1, axis=0)
        e_out = np.roll(c, -1, axis=0) - c
        sine = cr / (np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1))
        assert np.all(sine > 1e-7)


def test_merge_never_creates_straight_angle():
    # A rectangle with a centred rectangular hole: the CDT has triangles whose
    # union along a hole edge extended would be collinear (e.g. the strip
    # x in [0, 1] between y = 0 and y = 4 split at the hole corners).
    free = Polygon([(0, 0), (6, 0), (6, 4), (0, 4)], [[(1, 1), (1, 3), (5, 3), (5, 1)]])
    for method in METHODS:
        cells = decompose_polygons(free, method)
        check_cells(free, cells)
        for c in cells:
            assert np.all(_cross_at_vertices(c) > 1e-9)
    # collinear points on the hole's extension lines: in "convex", no cell may
    # contain three collinear vertices
    for c in decompose_polygons(free, "convex"):
        k = len(c)
        for i in range(k):
            a, b, d = c[i], c[(i + 1) % k], c[(i + 2) % k]
            u, v = b - a, d - b
            assert abs(u[0] * v[1] - u[1] * v[0]) > 1e-9


def test_triangles_share_input_vertices():
    cells = decompose_polygons(MANY_HOLES, "triangles")
    ring_pts = {tuple(p) for p in shapely.get_coordinates(MANY_HOLES)}
    for c in cells:
        assert len(c) == 3
        assert all(tuple(p) in ring_pts for p in c)


def test_trapezoid_sides_are_vertical_or_on_boundary():
    cells = decompose_polygons(GRID, "trapezoids")
    check_cells(GRID, cells)
    for c in cells:
        assert 3 <= len(c) <= 4
        # at most two distinct x values: every piece lies in one vertical strip
        assert len(np.unique(c[:, 0])) == 2


# ---- goal handling ------------------------------------------------------------------


def _goal_cell(cells, goal):
    hits = []
    for i, c in enumerate(cells):
        e = np.roll(c, -1, axis=0) - c
        d = (e[:, 0] * (goal[1] - c[:, 1]) - e[:, 1] * (goal[0] - c[:, 0])) / np.hypot(
            e[:, 0], e[:, 1]
        )
        if np.all(d > 0):
            hits.append((i, d.min()))
    return hits


GOALS = [
    ("square", SQUARE, (2.0, 2.0)),  # centre of a symmetric square: on the CDT diagonal
    ("square", SQUARE, (1.0, 3.0)),  # on the other diagonal
    ("square_hole", SQUARE_HOLE, (0.5, 0.5)),  # on a CDT diagonal towards the hole corner
    ("square_hole", SQUARE_HOLE, (1.0, 0.5)),  # vertex-aligned: below a hole corner
    ("square_hole", SQUARE_HOLE, (2.0, 0.5)),  # generic
    ("grid", GRID, (3.0, 2.5)),  # x of hole vertices, between two holes
    ("grid", GRID, (4.5, 4.5)),  # centre of a symmetric gap
    ("comb", COMB, (0.5, 2.0)),
    ("two", TWO, (4.0, 1.0)),
]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", range(len(GOALS)))
def test_goal_strictly_inside_one_cell(case, method):
    _, free, goal = GOALS[case]
    cells = decompose_polygons(free, method, goal=goal)
    check_cells(free, cells, goal=goal)
    hits = _goal_cell(cells, np.array(goal))
    assert len(hits) == 1
    scale = np.hypot(*np.subtract(free.bounds[2:], free.bounds[:2]))
    assert hits[0][1] >= 1e-6 * scale


def test_goal_cell_only_when_needed():
    # a goal well inside a cell keeps the plain decomposition
    cells = decompose_polygons(SQUARE, "convex", goal=(1.0, 2.0))
    assert len(cells) == 1
    # the centre of the square lies on the CDT diagonal: a goal cell is cut
    tri = decompose_polygons(SQUARE, "triangles", goal=(2.0, 2.0))
    assert len(tri) > 2
    assert any(np.allclose(c.mean(axis=0), (2.0, 2.0)) and len(c) == 4 for c in tri)


def test_goal_near_boundary_raises():
    with pytest.raises(DecompositionError, match="too close"):
        decompose_polygons(SQUARE, "triangles", goal=(2.0, 1e-9))


# ---- the checker catches broken decompositions ------------------------------------


def test_check_catches_errors():
    free = SQUARE_HOLE
    cells = decompose_polygons(free, "triangles")
    check_cells(free, cells)

    with pytest.raises(DecompositionError, match="cell 0"):
        check_cells(free, [cells[0][::-1].copy(), *cells[1:]])  # clockwise
    with pytest.raises(DecompositionError, match="tile|boundary"):
        check_cells(free, cells[1:])  # a missing cell
    moved = [c.copy() for c in cells]
    moved[0][0] += 1e-7  # no longer bitwise shared
    with pytest.raises(DecompositionError):
        check_cells(free, moved)
    with pytest.raises(DecompositionError, match="straight angle"):
        c = cells[0]
        check_cells(free, [np.array([c[0], 0.5 * (c[0] + c[1]), c[1], c[2]]), *cells[1:]])
    with pytest.raises(DecompositionError, match="same direction|overlap"):
        check_cells(free, [*cells, cells[0].copy()])
    # T-junction: split one triangle at the midpoint of an interior edge
    tri = decompose_polygons(SQUARE, "triangles")
    a, b = tri
    # find the shared diagonal
    common = [p for p in a if any((p == q).all() for q in b)]
    m = 0.5 * (common[0] + common[1])
    other = [p for p in a if not any((p == q).all() for q in common)][0]
    pieces = []
    for p, q in ((common[0], m), (m, common[1])):
        t = np.array([other, p, q])
        u, v = t[1] - t[0], t[2] - t[0]
        if u[0] * v[1] - u[1] * v[0] < 0:
            t = t[[0, 2, 1]]
        pieces.append(t)
    with pytest.raises(DecompositionError, match="T-junction|neither"):
        check_cells(SQUARE, [b, *pieces])
    # the complex names it: the midpoint, inside the face of b that the pieces split
    cx = jf.CellComplex.from_polygons([b, *pieces], check=False)
    vi, fi = cx.t_junctions()
    assert len(vi) == 2 and np.allclose(cx.vertex[vi], m) and (cx.face_cell[fi] == 0).all()
    assert len(jf.CellComplex.from_polygons(tri).t_junctions()[0]) == 0
    with pytest.raises(DecompositionError, match="goal"):
        check_cells(SQUARE, tri, goal=(2.0, 2.0))  # goal on the shared edge
    with pytest.raises(DecompositionError, match="shape"):
        check_cells(SQUARE, [np.zeros((2, 2))])


# ---- random maps (hypothesis) ------------------------------------------------------


@st.composite
def box_with_obstacles(draw):
    """A box minus non-overlapping, grid-snapped rectangles and triangles."""
    n = draw(st.integers(0, 8))
    holes, placed = [], []
    for _ in range(n):
        x = draw(st.integers(1, 17))
        y = draw(st.integers(1, 17))
        w = draw(st.integers(1, 3))
        h = draw(st.integers(1, 3))
        kind = draw(st.sampled_from(["rect", "tri", "tri2"]))
        b = box(x, y, x + w, y + h)
        if any(b.buffer(0.5).intersects(q) for q in placed) or x + w > 19 or y + h > 19:
            continue
        placed.append(b)
        if kind == "rect":
            ring = [(x, y), (x, y + h), (x + w, y + h), (x + w, y)]
        elif kind == "tri":
            ring = [(x, y), (x + 0.5 * w, y + h), (x + w, y)]
        else:
            ring = [(x, y), (x, y + h), (x + w, y)]
        holes.append(ring)
    return Polygon([(0, 0), (20, 0), (20, 20), (0, 20)], holes)


def _drop_collinear(pts, tol=1e-6):
    pts = list(map(tuple, pts))
    changed = True
    while changed and len(pts) > 3:
        changed = False
        for i in range(len(pts)):
            a, b, c = np.array(pts[i - 1]), np.array(pts[i]), np.array(pts[(i + 1) % len(pts)])
            u, v = b - a, c - b
            if abs(u[0] * v[1] - u[1] * v[0]) < tol:
                del pts[i]
                changed = True
                break
    return pts


@st.composite
def star_polygon(draw):
    """A star-shaped polygon around the origin (angles on a 5-degree grid)."""
    k = draw(st.lists(st.integers(0, 71), min_size=3, max_size=30, unique=True))
    angles = np.deg2rad(5.0 * np.sort(np.array(k)))
    radii = np.array(draw(st.lists(st.integers(2, 10), min_size=len(k), max_size=len(k)))) / 10
    pts = _drop_collinear(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]))
    poly = Polygon(pts)
    if len(pts) < 3 or not poly.is_valid or poly.area < 1e-2 or not (
        poly.contains(shapely.Point(0, 0)) and poly.boundary.distance(shapely.Point(0, 0)) > 0.02
    ):
        poly = box(-1, -1, 1, 1)
    return poly


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(box_with_obstacles(), st.sampled_from(METHODS), st.integers(0, 2**31 - 1))
def test_random_box_with_obstacles(free, method, seed):
    assert free.is_valid
    check_cells(free, decompose_polygons(free, method))
    # a goal at a random grid-aligned spot (often on an edge or vertex-aligned)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        g = rng.integers(1, 40, size=2) * 0.5
        if free.contains(shapely.Point(g)) and free.boundary.distance(shapely.Point(g)) > 1e-3:
            check_cells(free, decompose_polygons(free, method, goal=g), goal=g)
            break


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(star_polygon(), st.sampled_from(METHODS))
def test_random_star_polygon(free, method):
    cells = decompose_polygons(free, method)
    check_cells(free, cells)
    g = np.array([0.0, 0.0])  # the star's centre: where many CDT edges meet
    check_cells(free, decompose_polygons(free, method, goal=g), goal=g)


def test_large_map_smoke():
    rng = np.random.default_rng(1)
    holes = []
    for i in range(12):
        for j in range(12):
            cx, cy = 1 + 2 * i + rng.uniform(-0.3, 0.3), 1 + 2 * j + rng.uniform(-0.3, 0.3)
            s = rng.uniform(0.2, 0.5)
            holes.append(_sq(cx - s, cy - s, 2 * s))
    free = Polygon([(-1, -1), (25, -1), (25, 25), (-1, 25)], holes)
    for method in METHODS:
        check_cells(free, decompose_polygons(free, method, goal=(0.0, 0.0)), goal=(0.0, 0.0))
