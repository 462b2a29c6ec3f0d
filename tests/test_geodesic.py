"""Geodesic distance (jaxfield._geometry.geodesic): exact in 2-D against a brute-force
visibility graph, the face-points approximation in 3-D against a finer one."""

import dataclasses

import numpy as np
import pytest
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import Polygon, box

import jaxfield as jf
from maps import random_grid, sample_free, u_trap


def brute_force(free, goal, points):
    """Shortest-path lengths by the visibility graph over ALL vertices of the free
    space and the goal, visibility by shapely `covers` (the closed free space)."""
    shapely.prepare(free)
    polys = list(getattr(free, "geoms", [free]))
    V = np.concatenate([np.asarray(r.coords)[:-1] for p in polys for r in [p.exterior, *p.interiors]])
    V = np.concatenate([V, np.asarray(goal, float)[None]])
    n = len(V)
    i, j = np.triu_indices(n, 1)
    ok = shapely.covers(free, shapely.linestrings(np.stack([V[i], V[j]], 1)))
    w = np.linalg.norm(V[i] - V[j], axis=1)
    g = csr_matrix((np.r_[w[ok], w[ok]], (np.r_[i[ok], j[ok]], np.r_[j[ok], i[ok]])), (n, n))
    d = dijkstra(g, indices=n - 1)
    out = []
    for s in points:
        seg = np.stack([np.broadcast_to(s, V.shape), V], 1)
        vis = shapely.covers(free, shapely.linestrings(seg))
        out.append(np.min(np.where(vis, np.linalg.norm(V - s, axis=1) + d, np.inf)))
    return np.array(out)


def random_map(seed: int, kind: str) -> jf.Environment:
    """Random convex obstacles (plus an L) or unit squares of an 8 x 8 grid (touching at
    corners, collinear edges everywhere) in a 10 x 10 box; the largest component."""
    rng = np.random.default_rng(seed)
    obs = []
    if kind == "polygons":
        for _ in range(rng.integers(3, 8)):
            c = rng.uniform(1, 9, 2)
            k = rng.integers(3, 7)
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = rng.uniform(0.3, 1.5, k)
            xy = c + np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)
            obs.append(shapely.convex_hull(shapely.multipoints(xy)))
        obs.append(Polygon([(2, 2), (5, 2), (5, 2.5), (2.5, 2.5), (2.5, 5), (2, 5)]))
    else:
        occ = rng.random((8, 8)) < 0.3
        obs = [box(i + 1, j + 1, i + 2, j + 2) for i in range(8) for j in range(8) if occ[i, j]]
    free = box(0, 0, 10, 10).difference(shapely.union_all(obs))
    if free.geom_type == "MultiPolygon":
        free = max(free.geoms, key=lambda p: p.area)
    env = jf.Environment(free)
    while True:
        g = rng.uniform(0, 10, 2)
        if env.free.contains(shapely.Point(g)) and env.free.boundary.distance(shapely.Point(g)) > 0.05:
            return env.with_goal(g)


CASES = [("polygons", s) for s in range(4)] + [("grid", s) for s in range(4)]


@pytest.mark.parametrize("kind,seed", CASES)
def test_exact_against_brute_force(kind, seed):
    env = random_map(seed, kind)
    pts = sample_free(env, 25, seed)
    ref = brute_force(env.free, env.goal, pts)
    for method in ("convex", "triangles", "trapezoids"):
        geo = jf.geodesic(jf.decompose(env, method), env.goal)
        assert geo.exact and geo.method == "exact"
        d, a = geo.query(pts)
        np.testing.assert_allclose(d, ref, rtol=0, atol=1e-9, err_msg=method)
        # the anchor sees its point, and the path through it has the distance's length
        seg = np.stack([pts, geo.nodes[a]], 1)
        assert shapely.covers(env.free, shapely.linestrings(seg)).all(), method
        for s, ds in zip(pts[:5], d[:5]):
            p = geo.path(s)
            assert np.allclose(p[0], s) and np.allclose(p[-1], env.goal)
            assert abs(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() - ds) < 1e-9
            assert shapely.covers(env.free, shapely.LineString(p))


def test_convex_map_is_euclidean():
    hexagon = Polygon([(0, 0), (4, -1), (7, 1), (6, 5), (2, 6), (-1, 3)])
    env = jf.Environment(hexagon, goal=(3.1, 2.3))
    pts = sample_free(env, 200, 1)
    d, a = jf.geodesic(env).query(pts)
    np.testing.assert_allclose(d, np.linalg.norm(pts - env.goal, axis=1), rtol=0, atol=1e-12)
    assert np.all(a == 0)


def test_inputs_outside_and_unreachable():
    env = u_trap()
    field = jf.build_field(env)
    geo = jf.geodesic(field)
    pts = np.array([[1.0, 1.0], [4.5, 1.6], [np.nan, 1.0], [20.0, 3.0]])  # (4.5, 1.6): in the U's wall
    d, a = geo.query(pts)
    assert np.isfinite(d[0]) and a[0] >= 0
    assert np.all(np.isnan(d[1:])) and np.all(a[1:] == -1)
    np.testing.assert_allclose(jf.geodesic_distance(field, pts[:1]), d[:1])
    np.testing.assert_allclose(jf.geodesic_distance(env, pts[:1]), d[:1])
    with pytest.raises(jf.GoalError):
        jf.geodesic(field.info.complex, goal=(4.5, 1.6))
    with pytest.raises(jf.GoalError):
        jf.geodesic(field.info.complex)
    with pytest.raises(ValueError, match="points must have shape"):
        geo.distance(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="method"):
        jf.geodesic(env, method="nope")
    # a component without the goal: inf
    two = shapely.MultiPolygon([box(0, 0, 1, 1), box(2, 0, 3, 1)])
    g2 = jf.geodesic(jf.decompose(two, goal=(0.5, 0.5)), goal=(0.5, 0.5))
    d2 = g2.distance(np.array([[0.2, 0.2], [2.5, 0.5]]))
    assert np.isfinite(d2[0]) and d2[1] == np.inf


def test_face_points_in_2d_within_documented_error():
    """The approximation (refine=4) against the exact answer in 2-D: an upper bound;
    relative error median <= 2 %, 95th percentile <= 6 % (docs/field.md) for points
    farther than one median cell diameter from the goal."""
    env = u_trap()
    cx = jf.decompose(env)
    pts = sample_free(env, 400, 2)
    exact = jf.geodesic(cx, env.goal).distance(pts)
    approx = jf.geodesic(cx, env.goal, method="face-points").distance(pts)
    assert np.all(approx >= exact - 1e-9)
    diam = np.median([np.ptp(v, axis=0).max() for v in cx.vertices])
    rel = ((approx - exact) / exact)[exact > diam]
    assert np.median(rel) <= 0.02 and np.quantile(rel, 0.95) <= 0.06


def test_face_points_3d_prism_world():
    """3-D: boxes spanning the whole height, so the exact distance is known,
    sqrt(d_2D(x, y)^2 + (z - z_goal)^2) from the exact 2-D geodesic of the footprint;
    the approximation (refine=4, the default) is an upper bound within its documented
    error (docs/field.md: median <= 15 %, 95th percentile <= 22 % for points farther
    than one cell diameter), and refine=8 halves it."""
    rng = np.random.default_rng(0)
    boxes = []
    for _ in range(5):
        c = rng.uniform(0.15, 0.85, 2)
        s = rng.uniform(0.05, 0.12, 2)
        boxes.append(np.vstack([np.round(np.stack([c - s, c + s], 1), 2), [0.0, 1.0]]))
    cx = jf.decompose_boxes(np.array([[0.0, 1.0]] * 3), boxes)
    footprint = box(0, 0, 1, 1).difference(
        shapely.union_all([box(b[0, 0], b[1, 0], b[0, 1], b[1, 1]) for b in boxes]))
    goal = np.array([0.93, 0.91, 0.37])
    pts = rng.uniform(0, 1, (600, 3))
    pts = pts[shapely.contains_xy(footprint, pts[:, 0], pts[:, 1])]
    d2 = jf.geodesic(jf.Environment(footprint, goal=goal[:2])).distance(pts[:, :2])
    exact = np.sqrt(d2 ** 2 + (pts[:, 2] - goal[2]) ** 2)
    geo = jf.geodesic(cx, goal)  # "auto" in 3-D: face points, refine=4
    assert not geo.exact and geo.method == "face-points"
    approx = geo.distance(pts)
    assert np.all(approx >= exact - 1e-9)
    far = exact > np.median([np.ptp(v, axis=0).max() for v in cx.vertices])
    rel = ((approx - exact) / exact)[far]
    assert np.median(rel) <= 0.15 and np.quantile(rel, 0.95) <= 0.22
    with pytest.raises(ValueError, match="2-D"):
        jf.geodesic(cx, goal, method="exact")


# ------------------------------------------------------------------ the geodesic plan


def _chain_ok(plan):
    """Every reachable cell's successor chain ends at the goal cell, without a cycle."""
    C = len(plan.successor)
    for c in np.flatnonzero(plan.reachable):
        seen, x = set(), int(c)
        while x != plan.goal_cell:
            if x in seen or x < 0 or len(seen) > C:
                return False
            seen.add(x)
            x = int(plan.successor[x])
    return True


@pytest.mark.parametrize("kind,seed", CASES[::2])
def test_geodesic_plan_is_a_tree(kind, seed):
    env = random_map(seed, kind)
    for method in ("convex", "triangles", "trapezoids"):
        cx = jf.decompose(env, method)
        plan = jf.make_plan(cx, env.goal)  # "auto" in 2-D: geodesic
        assert plan.method == "geodesic" and plan.geodesic is not None
        assert _chain_ok(plan), method
        inter = plan.reachable & (np.arange(cx.n_cells) != plan.goal_cell)
        assert np.all(plan.exit_face[inter] >= 0) and plan.exit_face[plan.goal_cell] == -1
        # the exit face is the face shared with the successor
        for c in np.flatnonzero(inter):
            assert cx.neighbors[c][plan.exit_face[c]] == plan.successor[c]
        # most of each cell's area takes its exit face
        area = np.array([p.area for p in cx.polygons()])
        assert np.sum(plan.exit_share * area) / area.sum() > 0.8


def test_geodesic_plan_with_cycles_in_the_votes_is_repaired():
    """Preferences that form a cycle are re-attached to the tree."""
    from jaxfield._plan import _tree

    env = u_trap()
    cx = jf.decompose(env)
    plan = jf.make_plan(cx, env.goal)
    pref = plan.successor.copy()
    # make two neighbours prefer each other
    a, fa, b, fb = cx.interior_faces()
    k = next(i for i in range(len(a)) if plan.goal_cell not in (a[i], b[i]))
    pref[a[k]], pref[b[k]] = b[k], a[k]
    votes = np.ones(len(cx.face_offset))
    succ = _tree(cx, pref, votes, plan.goal_cell, plan.reachable)
    fixed = dataclasses.replace(plan, successor=succ)
    assert _chain_ok(fixed)


def length_ratio(env, r, starts):
    """Each trajectory's length (its chords plus the last state's distance to the
    goal) over the exact shortest path; every saved state checked to be free."""
    length = []
    for p in np.asarray(r.positions, np.float64):
        p = p[np.all(np.isfinite(p), axis=1)]
        assert shapely.intersects_xy(env.free, p[:, 0], p[:, 1]).all()
        length.append(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() + np.linalg.norm(p[-1] - env.goal))
    return np.array(length) / jf.geodesic(env).distance(starts)


def test_geodesic_field_certifies_and_is_short():
    """The geodesic field (geodesic plan, route splits, geodesic families) certifies on
    random maps; on the U-trap its median trajectory is within 5 % of the shortest
    path (the full table: experiments/path_quality.py)."""
    for kind, seed in CASES[:3] + CASES[4:6]:
        env = random_map(seed, kind)
        field = jf.build_field(env, plan="geodesic")
        assert field.info.options["face_field"] == "geodesic"
        assert field.info.options["cell_field"] == "geodesic"
        cert = jf.certify(field)
        assert cert.ok, cert.summary()
    env = u_trap()
    field = jf.build_field(env, plan="geodesic", strict=True)
    starts = sample_free(env, 32, 5)
    r = jf.rollout(field, starts, dt=0.02, steps=2000)
    assert np.asarray(r.reached).all()
    assert np.median(length_ratio(env, r, starts)) <= 1.05


def test_geodesic_field_is_short_on_a_random_occupancy_grid():
    """A 64 x 64 grid map: the cells whose paths part ways are small against the
    map, and the route cuts they need were all refused while the cut floor was
    1e-4 of the bounding box (0.41 grid cells here: median 1.050, max 1.142 over
    these starts); the floor is now 1e-6. Also safe: every state in the free space."""
    env = random_grid(0, 64)
    field = jf.build_field(env, plan="geodesic")
    starts = sample_free(env, 16, 0)
    r = jf.rollout(field, starts, dt=0.05, steps=4000)
    assert np.asarray(r.reached).all()
    ratio = length_ratio(env, r, starts)
    assert np.median(ratio) <= 1.04 and ratio.max() <= 1.10, (np.median(ratio), ratio.max())


@pytest.fixture(scope="module")
def office_geodesic():
    env = jf.example_environment("office")
    return env, jf.build_field(env, plan="geodesic")


def test_geodesic_field_is_short_behind_a_door_and_along_a_wall(office_geodesic):
    """Office: below the door at (15-16, 6.9) one cell held starts whose paths pass
    the door's left jamb, its right jamb, or see through it; along the top wall a
    cell's anchor (the goal) was out of reach of its attractor (the wall at y = 11.2
    runs on from its exit face). One attractor each made these paths 1.21-1.37 x the
    shortest; cells split between their anchors bring them within 3 %."""
    env, field = office_geodesic
    starts = np.array([[16.1, 11.56], [16.8, 6.11], [17.53, 5.66], [16.55, 4.91], [16.71, 3.38]])
    r = jf.rollout(field, starts, dt=0.06, steps=3000)
    assert np.asarray(r.reached).all()
    ratio = length_ratio(env, r, starts)
    assert ratio.max() <= 1.03, ratio
    assert jf.certify(field).ok


def test_geodesic_plan_follows_every_cells_majority_vote(office_geodesic):
    """The cells' preferred exits (the face most of each cell's shortest paths leave
    by) form a tree without repair. In a thin fan cell at a corner anchor the exit
    was the corner face whose normal best matched the next leg, which can point
    back to the wall side: two fan cells at the door's jamb preferred each other,
    and breaking that cycle re-routed the corridor through another door."""
    from jaxfield._geometry.geodesic import cell_samples, path_exit_faces

    _, field = office_geodesic
    cx, plan = field.info.complex, field.info.plan
    geo = plan.geodesic
    pts, cell, w = cell_samples(cx)
    face = path_exit_faces(geo, pts, cell, geo.query(pts, cell)[1])
    for c in np.flatnonzero(plan.exit_face >= 0):
        m = (cell == c) & (face >= 0)
        votes = np.bincount(face[m], w[m], minlength=len(cx.normals[c]))
        assert plan.exit_face[c] == np.argmax(votes), (c, votes)


def test_route_split_is_face_to_face_and_helps_the_u_trap():
    from jaxfield._geometry.decompose.routes import split_routes

    env = u_trap()
    cx = jf.decompose(env)
    split = split_routes(cx, env.goal)
    assert split.n_cells > cx.n_cells
    assert abs(sum(p.area for p in split.polygons()) - env.free.area) < 1e-9 * env.free.area
    again = jf.CellComplex.from_polygons(list(split.vertices))  # checks T-junctions
    assert again.n_cells == split.n_cells
    plain = jf.make_plan(cx, env.goal)
    better = jf.make_plan(split, env.goal)
    area = lambda c: np.array([p.area for p in c.polygons()])  # noqa: E731
    lost = lambda c, pl: float(np.sum((1 - pl.exit_share) * area(c)))  # noqa: E731
    assert lost(split, better) < 0.5 * lost(cx, plain)
    assert jf.certify(jf.build_field(split, env.goal)).ok
    # a geodesic build splits; routes=False does not, nor does the paper's plan
    assert jf.build_field(env, plan="geodesic").n_cells == split.n_cells
    assert jf.build_field(env, plan="geodesic", routes=False).n_cells == cx.n_cells
    assert jf.build_field(env, plan="dijkstra").n_cells == cx.n_cells
    assert jf.build_field(env).n_cells == split.n_cells   # the default is geodesic in 2-D


def test_geodesic_field_rounds_corners_safe_stepping_can_pass():
    """Where a cell's shortest paths bend at a corner past its exit face (often the
    face's own end), the crossed face's vector aims at that corner's offset point,
    not past the bend: aiming past it made the vector near-tangent to the face, and
    trajectories slid along the face into the corner closer than safe stepping's
    wall margin and halted there (2 of 100 starts on this box world at dt 0.01, 1 of
    100 on the spiral with trapezoids at dt 0.02, before)."""
    from maps import spiral
    from test_nd import box_free, box_world, roomy_goal, sample

    bounds, boxes = box_world(2)
    cx = jf.decompose_boxes(bounds, boxes)
    field = jf.build_field(cx, goal=roomy_goal(cx), plan="geodesic")
    starts = sample(box_free(boxes, bounds), bounds, 100, 3)
    r = jf.rollout(field, starts, dt=0.01, steps=3000)
    assert np.asarray(r.reached).all() and not np.asarray(r.halted).any()
    env = spiral(0)
    field = jf.build_field(env, method="trapezoids", plan="geodesic")
    r = jf.rollout(field, sample_free(env, 100, 1), dt=0.02, steps=3000)
    assert np.asarray(r.reached).all() and not np.asarray(r.halted).any()
    assert jf.certify(field).ok


def test_route_split_far_from_the_origin_cuts_the_same_cells():
    """The cut's convexity test scaled its rounding allowance with the coordinates,
    not with the piece: 5e6 m from the origin it refused every cut (61 cells, not
    64 on the office map)."""
    from test_frames import OFFSET, moved

    from jaxfield._geometry.decompose.routes import split_routes

    env = jf.example_environment("office")
    near = split_routes(jf.decompose(env), env.goal)
    env_far = moved(env, OFFSET, 1.0)
    far = split_routes(jf.decompose(env_far), env_far.goal)
    assert near.n_cells > jf.decompose(env).n_cells
    assert far.n_cells == near.n_cells
    key = lambda vs: sorted(np.round(np.asarray(v), 5).tobytes() for v in vs)  # noqa: E731
    assert key(v - OFFSET for v in far.vertices) == key(near.vertices)


def test_cells_whose_paths_end_at_an_exit_face_corner_keep_their_anchor():
    """In a fan of thin cells around an obstacle corner (office: the door at (15,
    6.9)), the shortest paths of each cell end at the shared corner, and
    `path_exit_faces` labels them with the face the path turns to, which the
    tree repair did not keep: those cells had no anchor (5 on the office map)
    and aimed at their exit face's centroid, zig-zagging through the fan. A path
    to an end of the exit face now counts as leaving by it."""
    env = jf.example_environment("office")
    plan = jf.build_field(env, plan="geodesic").info.plan
    assert np.all(plan.anchor[plan.reachable] >= 0)
