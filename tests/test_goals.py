"""Many goals on one decomposition: `Field.with_goal`, `build_field(complex, goal=...)`,
and the cheap re-goaling of environments (issue 17)."""

import warnings

import jax
import numpy as np
import pytest
import shapely
from shapely.geometry import MultiPolygon, box

import jaxfield as jf
from jaxfield._geometry.decompose import check_cells
from jaxfield._geometry.env import _clean_ring, _clean_rings
from maps import rooms_with_doors, sample_free


@pytest.fixture(scope="module")
def rooms():
    # the paper's plan: a full build from the environment then keeps the
    # decomposition for any goal, so `with_goal` must equal it bit for bit (a
    # geodesic build also splits the cells along the new goal's routes)
    env = rooms_with_doors(0)
    return env, jf.build_field(env, plan="dijkstra")


def _arrays(field):
    return jax.tree_util.tree_leaves((field.geometry, field.params))


def assert_same_field(a, b):
    """Same cells, same plan, bitwise the same packed arrays and parameters."""
    ca, cb = a.info.complex, b.info.complex
    assert ca.n_cells == cb.n_cells
    np.testing.assert_array_equal(ca.vertex, cb.vertex)
    np.testing.assert_array_equal(ca.face_neighbor, cb.face_neighbor)
    assert a.info.plan.goal_cell == b.info.plan.goal_cell
    np.testing.assert_array_equal(a.info.plan.successor, b.info.plan.successor)
    np.testing.assert_array_equal(a.info.plan.exit_face, b.info.plan.exit_face)
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _roomy_goals(env, field, n, seed):
    """Free points well inside a cell of `field` (the decomposition keeps its cells)."""
    cx = field.info.complex
    p = sample_free(env, 20 * n, seed)
    slack = cx.slack(p)
    ok = np.sort(slack, axis=1)
    keep = (ok[:, 0] < -0.05) & (ok[:, 1] > 0.05)  # deep in one cell, out of all others
    return p[keep][:n]


def _face_midpoints(field, n, seed):
    cx = field.info.complex
    a, fa, _, _ = cx.interior_faces()
    mids = cx.face_centroids[cx.face_start[a] + fa]
    return mids[np.random.default_rng(seed).choice(len(mids), n, replace=False)]


# ------------------------------------------------------------------- equal to a full build


def test_with_goal_equals_a_full_build(rooms):
    env, field = rooms
    for g in _roomy_goals(env, field, 4, 1):
        moved = field.with_goal(g)
        assert moved.info.options["goal_split"]["split"] is False
        assert_same_field(moved, jf.build_field(env, goal=g, plan="dijkstra"))
        # nothing is decomposed or re-gridded: the arrays of the cells are shared
        assert moved.geometry.normals is field.geometry.normals
        assert moved.geometry.grid_cells is field.geometry.grid_cells
        np.testing.assert_array_equal(moved.info.environment.goal, g)


def test_with_goal_of_the_default_field_equals_a_build_on_its_cells(rooms):
    """The default (geodesic) field: `with_goal` keeps the cells, which were split
    along the first goal's routes, and re-plans on them; that is a full build on
    the same complex (a build from the environment re-splits for the new goal)."""
    env, _ = rooms
    field = jf.build_field(env)
    assert field.info.plan.method == "geodesic"
    for g in _roomy_goals(env, field, 2, 3):
        moved = field.with_goal(g)
        assert_same_field(moved, jf.build_field(field.info.complex, goal=g))
        assert moved.info.plan.method == "geodesic"


def test_with_goal_keeps_the_families_and_options(rooms):
    env, _ = rooms
    kw = dict(face_field="toward-exit", cell_field="exit-point", buckets_per_cell=3.0,
              field_options=dict(exit_point=0.4, margin=0.3), plan="bfs")
    field = jf.build_field(env, **kw)
    g = _roomy_goals(env, field, 1, 2)[0]
    moved = field.with_goal(g)
    o = moved.info.options
    assert (o["face_field"], o["cell_field"], o["buckets_per_cell"]) == ("toward-exit", "exit-point", 3.0)
    assert o["field_options"]["exit_point"] == 0.4 and moved.info.plan.method == "bfs"
    assert_same_field(moved, jf.build_field(env, goal=g, **kw))
    assert jf.certify(moved).ok


def test_goal_and_back(rooms):
    """Away and back again: the field of the original goal, bitwise."""
    env, field = rooms
    g = _roomy_goals(env, field, 1, 3)[0]
    assert_same_field(field.with_goal(g).with_goal(env.goal), field)


# ------------------------------------------------------------------- a goal on a face


def test_a_goal_on_a_face_cuts_a_goal_cell(rooms):
    env, field = rooms
    base = field.info.complex
    for k, g in enumerate(_face_midpoints(field, 3, 4)):
        moved = field.with_goal(g)
        split = moved.info.options["goal_split"]
        assert split["split"] and split["cells_replaced"] >= 2
        cx = moved.info.complex
        assert cx.n_cells == base.n_cells - split["cells_replaced"] + split["cells_added"]
        check_cells(env.free, list(cx.vertices), goal=g)  # face-to-face, goal inside one cell
        assert moved.info.plan.goal_cell == cx.n_cells - 1 and moved.info.plan.n_unreachable == 0
        # the next goal starts from the decomposition before the cut
        assert moved.info.options["goal_base_complex"] is base
        assert_same_field(moved.with_goal(env.goal), field)
        if k:
            continue  # one compiled check suffices (each cut changes the shapes)
        assert jf.certify(moved).ok
        # the updated location grid finds every point's cell (brute force: exact slack)
        p = np.concatenate([sample_free(env, 3000, 5), g + np.random.default_rng(6).normal(0, 0.3, (500, 2))])
        p = p[env.contains(p)]
        slack = cx.slack(p)
        c = np.asarray(jf.locate(moved, p))
        assert (c >= 0).all()
        assert np.all(slack[np.arange(len(p)), c] <= float(moved.geometry.locate_tol))


@pytest.mark.slow
def test_trajectories_reach_a_goal_on_a_face(rooms):
    env, field = rooms
    g = _face_midpoints(field, 1, 12)[0]
    moved = field.with_goal(g)
    r = jf.rollout(moved, sample_free(env, 32, 7), dt=0.02, steps=4000)
    assert np.asarray(r.reached).all()
    p = np.asarray(r.positions)
    assert shapely.intersects_xy(env.free, p[..., 0], p[..., 1]).all()


def test_build_field_on_a_complex_cuts_only_there(rooms):
    env, field = rooms
    cx = field.info.complex
    g = _face_midpoints(field, 1, 8)[0]
    f = jf.build_field(cx, goal=g, plan="dijkstra")
    assert f.info.options["goal_base_complex"] is cx and f.info.options["goal_split"]["split"]
    assert_same_field(f, field.with_goal(g))
    with pytest.raises(jf.GoalError, match="per-cell arrays"):
        jf.build_field(cx, goal=g, cell_field=np.asarray(field.params.attractor))
    # a goal deep in a cell: the complex is used as it is
    h = _roomy_goals(env, field, 1, 9)[0]
    assert_same_field(jf.build_field(cx, goal=h, plan="dijkstra"), jf.build_field(env, goal=h, plan="dijkstra"))


# ------------------------------------------------------------------- closed faces


def test_with_goal_keeps_closed_faces(rooms):
    env, field = rooms
    from test_dynamic import door_faces

    faces, gap = door_faces(env, field)
    shut = field.with_faces(closed=faces)
    g = _roomy_goals(env, field, 1, 10)[0]
    moved = shut.with_goal(g)
    assert moved.info.options["closed_faces"] == shut.info.options["closed_faces"]
    assert_same_field(moved.with_faces(opened=faces), field.with_goal(g))
    # a cut next to a door: the door stays shut in the new numbering
    cx = moved.info.complex
    for c, j in moved.info.options["closed_faces"]:
        assert cx.face_neighbor[cx.face_start[c] + j] == -1
    near = _face_midpoints(field, 6, 11)
    for h in near:
        try:
            cut = shut.with_goal(h)
        except jf.GoalError:
            continue
        assert len(cut.info.options["closed_faces"]) == len(faces)
        base = cut.info.options["base_complex"]
        for c, j in cut.info.options["closed_faces"]:  # the same door edges, shut
            e = base.face_vertices[c][j]
            assert shapely.intersects(shapely.LineString(e).buffer(1e-9), gap)
            assert cut.info.complex.face_neighbor[base.face_start[c] + j] == -1
    # a goal on a shut door is refused
    c, j = faces[0]
    on_door = field.info.complex.face_centroid(c, j)
    with pytest.raises(jf.GoalError, match="closed face"):
        shut.with_goal(on_door)


# ------------------------------------------------------------------- bad goals


def test_goal_outside_the_free_space(rooms):
    env, field = rooms
    hole = env.free.interiors[0] if env.free.interiors else None
    inside_obstacle = np.asarray(shapely.Polygon(hole).representative_point().coords[0]) if hole else None
    bad = [(-1.0, 4.0), (4.0, 4.0), (np.nan, 1.0)]  # outside the box, inside a wall, NaN
    if inside_obstacle is not None:
        bad.append(tuple(inside_obstacle))
    on_boundary = np.asarray(env.free.exterior.coords[0])
    for g in [*bad, on_boundary]:
        with pytest.raises(jf.GoalError):
            field.with_goal(g)
        with pytest.raises(jf.GoalError):
            jf.build_field(field.info.complex, goal=g)
    with pytest.raises(jf.GoalError):
        field.with_goal((1.0, 2.0, 3.0))


# ------------------------------------------------------------------- environments


def test_environment_with_goal_is_cheap_and_the_same():
    free = MultiPolygon([box(0, 0, 4, 4).difference(box(1, 1, 2, 2)), box(5, 0, 8, 3)])
    env = jf.Environment(free, (0.5, 0.5), [(3.0, 3.0), (0.5, 3.5)])
    moved = env.with_goal((3.5, 0.5))
    ref = jf.Environment(free, (3.5, 0.5), [(3.0, 3.0), (0.5, 3.5)])
    assert moved.free is env.free  # not cleaned again
    np.testing.assert_array_equal(moved.goal, ref.goal)
    np.testing.assert_array_equal(moved.starts, ref.starts)
    assert not moved.goal.flags.writeable
    for g, err in [((6.0, 1.0), jf.StartError), ((1.5, 1.5), jf.GoalError), ((9.0, 1.0), jf.GoalError),
                   ((0.0, 2.0), jf.GoalError), ((np.inf, 1.0), jf.NonFiniteCoordinateError)]:
        with pytest.raises(err):
            env.with_goal(g)
        with pytest.raises(err):
            jf.Environment(free, g, [(3.0, 3.0), (0.5, 3.5)])
    assert jf.Environment(free).with_goal((6.0, 1.0)).goal is not None  # no starts: any component


def test_clean_rings_equals_the_loop():
    rng = np.random.default_rng(0)
    rings = []
    for _ in range(300):
        m = int(rng.integers(3, 12))
        a = np.sort(rng.uniform(0, 2 * np.pi, m))
        pts = np.stack([np.cos(a), np.sin(a)], 1) * rng.uniform(0.5, 2)
        out = []
        for i in range(m):  # duplicates and (near-)collinear points on the edges
            p, q = pts[i], pts[(i + 1) % m]
            out.append(p)
            for t in np.sort(rng.uniform(0, 1, int(rng.integers(0, 4)))):
                out.append(p + t * (q - p) + rng.normal(0, 10 ** rng.uniform(-13, -7), 2))
            if rng.random() < 0.2:
                out.append(out[-1])
        r = np.array(out)
        rings.append(np.concatenate([r, r[:1]]))
    tol = 1e-9
    got = _clean_rings(rings, tol)
    for r, g in zip(rings, got, strict=True):
        np.testing.assert_array_equal(g, _clean_ring(r, tol))
    assert sum(len(r) - 1 for r in rings) > sum(len(g) for g in got)  # it did clean


def test_environment_of_a_grid_map_is_unchanged():
    """On a map with hundreds of holes and corner touches, every ring the vectorised
    cleaning returns is a fixed point of the ring-by-ring reference cleaning."""
    rng = np.random.default_rng(3)
    occ = rng.random((40, 40)) < 0.2
    env = jf.Environment.from_occupancy(occ)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert env.free.is_valid
    for p in env.components:
        for ring in [p.exterior, *p.interiors]:
            xy = np.asarray(ring.coords)
            np.testing.assert_array_equal(_clean_ring(xy, env.tol), xy[:-1])  # nothing left to clean
