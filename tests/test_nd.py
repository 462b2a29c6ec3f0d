"""Complexes and fields in R^d: from_polytopes and its errors, box worlds,
arrangements, sampled configuration spaces, n-D save/load.

Collisions are judged with exact geometry (coordinate tests for boxes, the
obstacles' own inequalities, shapely for the arm), never with the library's
own point location.
"""

import numpy as np
import pytest
import shapely
import jax

import jaxfield as jf
from helpers import chords_into_boxes, collisions, collisions_sampled
from jaxfield._errors import DecompositionError, EmptyFreeSpaceError


def box_h(lo, hi):
    """(A, b) of the box [lo, hi] in R^d."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = len(lo)
    return np.concatenate([-np.eye(d), np.eye(d)]), np.concatenate([-lo, hi])


def box_free(boxes, bounds):
    """Exact free-space test for a box world (closed free space)."""
    bounds = np.asarray(bounds, float)

    def free(q):
        q = np.asarray(q, float)
        ok = np.all((q >= bounds[:, 0]) & (q <= bounds[:, 1]), axis=-1)
        for b in boxes:
            ok &= ~np.all((q > b[:, 0]) & (q < b[:, 1]), axis=-1)
        return ok

    return free


def box_world(d):
    """A small box world in R^d with a goal at the centre of a roomy cell."""
    bounds = np.array([[0.0, 1.0]] * d)
    if d == 2:
        boxes = [np.array([[0.2, 0.45], [0.1, 0.8]]), np.array([[0.6, 0.8], [0.3, 1.0]])]
    elif d == 3:
        boxes = [np.array([[0.2, 0.45], [0.0, 0.7], [0.1, 0.9]]),
                 np.array([[0.6, 0.8], [0.3, 1.0], [0.0, 0.8]])]
    else:
        boxes = [np.array([[0.3, 0.7]] * d)]
    return bounds, boxes


def roomy_goal(cx):
    V = np.asarray(cx.vertex).reshape(cx.n_cells, -1, cx.dim)
    side = (V.max(1) - V.min(1)).min(1)
    return V[int(np.argmax(side))].mean(0) + 1e-3 * np.arange(1, cx.dim + 1) / cx.dim


def sample(free, bounds, n, seed=0):
    rng = np.random.default_rng(seed)
    bounds = np.asarray(bounds, float)
    out = []
    while sum(map(len, out)) < n:
        q = bounds[:, 0] + rng.random((4 * n, len(bounds))) * (bounds[:, 1] - bounds[:, 0])
        out.append(q[free(q)])
    return np.concatenate(out)[:n]


# ------------------------------------------------------------- from_polytopes
def test_from_polytopes_2d_matches_the_2d_pipeline():
    from maps import random_clutter

    env = random_clutter()
    cx0 = jf.decompose(env)
    polys = [(cx0.normals[c], cx0.offsets[c]) for c in range(cx0.n_cells)]
    cx1 = jf.CellComplex.from_polytopes(polys)
    assert cx1.n_cells == cx0.n_cells
    np.testing.assert_array_equal(cx1.face_start, cx0.face_start)
    np.testing.assert_array_equal(cx1.face_neighbor, cx0.face_neighbor)
    np.testing.assert_array_equal(cx1.face_neighbor_face, cx0.face_neighbor_face)
    np.testing.assert_allclose(cx1.vertex, cx0.vertex, atol=1e-9)
    f0 = jf.build_field(cx0, goal=env.goal)
    f1 = jf.build_field(cx1, goal=env.goal)
    from maps import sample_free

    p = sample_free(env, 400, 1)
    v0, v1 = np.asarray(jf.evaluate(f0, p)), np.asarray(jf.evaluate(f1, p))
    np.testing.assert_allclose(v1, v0, atol=2e-4)


def test_from_polytopes_3d_equals_the_box_builder():
    bounds, boxes = box_world(3)
    cb = jf.decompose_boxes(bounds, boxes)
    cp = jf.CellComplex.from_polytopes([(cb.normals[c], cb.offsets[c]) for c in range(cb.n_cells)])
    np.testing.assert_array_equal(cp.face_neighbor, cb.face_neighbor)
    np.testing.assert_array_equal(cp.face_neighbor_face, cb.face_neighbor_face)
    np.testing.assert_allclose(cp.face_centroids, cb.face_centroids, atol=1e-12)
    for c in (0, cb.n_cells // 2):
        assert {tuple(v) for v in np.round(cp.vertices[c], 12)} == {tuple(v) for v in np.round(cb.vertices[c], 12)}


def test_from_polytopes_removes_redundant_and_duplicate_rows():
    A, b = box_h([0, 0, 0], [1, 1, 1])
    A = np.r_[A, [[1.0, 1.0, 1.0]], 2 * A[:1]]  # x+y+z <= 5 (redundant), -2x <= 0 (duplicate)
    b = np.r_[b, 5.0, 2 * b[:1]]
    cx = jf.CellComplex.from_polytopes([(A, b)])
    assert cx.face_counts.tolist() == [6]
    assert len(cx.vertices[0]) == 8
    assert all(len(f) == 4 for f in cx.face_vertices[0])


def test_from_polytopes_simplices_4d_adjacency():
    # the unit 4-cube cut into 4! simplices x_{p0} <= x_{p1} <= ... (Kuhn triangulation)
    import itertools

    cells = []
    for p in itertools.permutations(range(4)):
        rows = [-np.eye(4)[p[0]]]
        rows += [np.eye(4)[p[k]] - np.eye(4)[p[k + 1]] for k in range(3)]
        rows += [np.eye(4)[p[3]]]
        cells.append((np.array(rows), np.array([0, 0, 0, 0, 1.0])))
    cx = jf.CellComplex.from_polytopes(cells)
    assert cx.n_cells == 24 and set(cx.face_counts.tolist()) == {5}
    # adjacency is symmetric
    c, j = cx.face_cell, cx.face_local
    m, mj = cx.face_neighbor, cx.face_neighbor_face
    k = m >= 0
    assert np.all(cx.face_neighbor[cx.face_start[m[k]] + mj[k]] == c[k])
    assert np.all(cx.face_neighbor_face[cx.face_start[m[k]] + mj[k]] == j[k])
    # boundary faces are exactly those on the cube's boundary
    on_cube = np.any(np.isclose(np.abs(cx.face_normal), 1.0), axis=1)
    np.testing.assert_array_equal(cx.face_neighbor < 0, on_cube)


@pytest.mark.parametrize("d", [2, 3])
def test_error_overlap_names_cells(d):
    a = box_h([0] * d, [1] * d)
    b = box_h([0.5] + [0.2] * (d - 1), [1.5] + [0.8] * (d - 1))
    c = box_h([2] * d, [3] * d)
    with pytest.raises(DecompositionError, match=r"cells 0 and 1 overlap"):
        jf.CellComplex.from_polytopes([a, b, c])


def test_error_same_cell_twice_is_overlap():
    a = box_h([0, 0, 0], [1, 1, 1])
    with pytest.raises(DecompositionError, match=r"overlap"):
        jf.CellComplex.from_polytopes([a, a])


@pytest.mark.parametrize("d", [2, 3])
def test_error_unbounded(d):
    A, b = box_h([0] * d, [1] * d)
    with pytest.raises(DecompositionError, match=r"cell 1 is unbounded"):
        jf.CellComplex.from_polytopes([box_h([2] * d, [3] * d), (A[:-1], b[:-1])])


@pytest.mark.parametrize("d", [2, 3])
def test_error_lower_dimensional(d):
    hi = np.ones(d)
    hi[0] = 0.0  # x_0 in [0, 0]
    with pytest.raises(DecompositionError, match=r"cell 0 is lower-dimensional"):
        jf.CellComplex.from_polytopes([box_h(np.zeros(d), hi)])


def test_error_empty():
    A = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]])
    with pytest.raises(DecompositionError, match=r"cell 0 is empty"):
        jf.CellComplex.from_polytopes([(A, np.array([0.0, -1, 1, 1]))])


@pytest.mark.parametrize("d", [2, 3])
def test_error_t_junction_names_cells(d):
    big = box_h([0] * d, [1] * d)
    lo1 = np.r_[1.0, [0.0] * (d - 1)]
    hi1 = np.r_[2.0, 0.5, [1.0] * (d - 2)]
    lo2 = np.r_[1.0, 0.5, [0.0] * (d - 2)]
    hi2 = np.r_[2.0, [1.0] * (d - 1)]
    with pytest.raises(DecompositionError, match=r"T-junction: face \d of cell 0 and face \d of cell [12]"):
        jf.CellComplex.from_polytopes([big, box_h(lo1, hi1), box_h(lo2, hi2)])


def test_error_bad_shapes():
    with pytest.raises(DecompositionError, match="cell 1"):
        jf.CellComplex.from_polytopes([box_h([0, 0], [1, 1]), box_h([0, 0, 0], [1, 1, 1])])
    with pytest.raises(DecompositionError, match="no cells"):
        jf.CellComplex.from_polytopes([])


# ------------------------------------------------------------------ box worlds
def test_decompose_boxes_counts_and_errors():
    bounds, boxes = box_world(3)
    cx = jf.decompose_boxes(bounds, boxes)
    assert cx.dim == 3 and set(cx.face_counts.tolist()) == {6}
    vol = np.prod(np.ptp(np.asarray(cx.vertex).reshape(cx.n_cells, 8, 3), axis=1), axis=1).sum()
    obstacle = sum(np.prod(b[:, 1] - b[:, 0]) for b in boxes)
    np.testing.assert_allclose(vol, 1.0 - obstacle, rtol=1e-12)
    free = box_free(boxes, bounds)
    assert free(cx.centroids).all()
    with pytest.raises(EmptyFreeSpaceError):
        jf.decompose_boxes(bounds, [np.array([[-1, 2]] * 3)])
    with pytest.raises(DecompositionError, match="box 0"):
        jf.decompose_boxes(bounds, [np.array([[0.5, 0.5]] * 3)])
    with pytest.raises(DecompositionError, match="bounds"):
        jf.decompose_boxes([[0, 1, 2]], [])


def test_decompose_boxes_2d_matches_polygon_complex():
    bounds, boxes = box_world(2)
    cx = jf.decompose_boxes(bounds, boxes)
    cy = jf.CellComplex.from_polygons(cx.vertices)
    np.testing.assert_array_equal(cx.face_neighbor, cy.face_neighbor)
    np.testing.assert_array_equal(cx.face_neighbor_face, cy.face_neighbor_face)
    np.testing.assert_allclose(cx.face_normal, cy.face_normal, atol=1e-15)


@pytest.fixture(scope="module", params=[2, 3, 4])
def world(request):
    d = request.param
    bounds, boxes = box_world(d)
    cx = jf.decompose_boxes(bounds, boxes)
    goal = roomy_goal(cx)
    field = jf.build_field(cx, goal=goal)
    return d, bounds, boxes, cx, field


def test_field_unit_norm(world):
    d, bounds, boxes, cx, field = world
    p = sample(box_free(boxes, bounds), bounds, 2000, 1)
    v = np.asarray(jf.evaluate(field, p))
    far = np.linalg.norm(p - np.asarray(field.goal), axis=1) > float(field.geometry.goal_radius)
    assert np.all(np.isfinite(v))
    np.testing.assert_allclose(np.linalg.norm(v[far], axis=1), 1.0, atol=1e-5)


def test_field_continuous_across_faces(world):
    d, bounds, boxes, cx, field = world
    rng = np.random.default_rng(2)
    a, fa, b, fb = cx.interior_faces()
    pts, ca, cb = [], [], []
    for k in range(len(a)):
        fv = cx.face_vertices[a[k]][fa[k]]
        w = rng.dirichlet(np.ones(len(fv)), size=4)
        pts.append(w @ fv)
        ca += [a[k]] * 4
        cb += [b[k]] * 4
    pts = np.concatenate(pts)
    va = np.asarray(jf.evaluate(field, pts, cells=np.array(ca)))
    vb = np.asarray(jf.evaluate(field, pts, cells=np.array(cb)))
    # the field is continuous across the faces the plan crosses (one shared face
    # vector); a face neither side exits through has an inward field on each side
    exit_a = field.info.plan.exit_face[np.array(ca)] == np.repeat(fa, 4)
    exit_b = field.info.plan.exit_face[np.array(cb)] == np.repeat(fb, 4)
    crossed = exit_a | exit_b
    assert crossed.sum() > 0
    np.testing.assert_allclose(va[crossed], vb[crossed], atol=1e-4)


def test_field_converges_without_collision(world):
    d, bounds, boxes, cx, field = world
    free = box_free(boxes, bounds)
    starts = sample(free, bounds, 100, 3)
    r = jf.rollout(field, starts, dt=0.01, steps=1500)
    P = np.asarray(r.positions)
    assert np.asarray(r.reached).all(), f"{(~np.asarray(r.reached)).sum()} of 100 did not reach"
    assert np.all(np.isfinite(P))
    assert free(P.reshape(-1, d)).all()
    # the segments between saved states stay free too (exact slab test per box)
    assert chords_into_boxes(P, boxes) == 0


def test_check_field_nd(world):
    """check_field in any d: the complex's own cells or the user's exact checker."""
    d, bounds, boxes, cx, field = world
    free = box_free(boxes, bounds)
    kw = dict(n=40, seed=4, dt=0.01, steps=1500)
    chk = jf.check_field(field, **kw)
    assert chk.success_rate == 1.0 and chk.collisions == 0 and chk.continuity_defect < 1e-4
    assert chk.max_turning_rate > 0
    if d > 2:
        assert np.isnan(chk.min_clearance)
        assert jf.check_field(field, is_free=free, **kw).collisions == 0
        # a checker that calls the goal's neighbourhood blocked: every trajectory collides
        g, r = np.asarray(field.goal), 2 * float(field.geometry.goal_radius)
        blocked = lambda q: free(q) & (np.linalg.norm(q - g, axis=1) > r)  # noqa: E731
        starts = sample(free, bounds, 40, 4)
        starts = starts[np.linalg.norm(starts - g, axis=1) > r]
        chk = jf.check_field(field, starts=starts, is_free=blocked, dt=0.01, steps=1500)
        assert chk.collisions == len(starts)
    else:
        assert chk.min_clearance > 0


def test_locate_matches_exact_cells(world):
    d, bounds, boxes, cx, field = world
    p = sample(box_free(boxes, bounds), bounds, 3000, 4)
    c = np.asarray(jf.locate(field, p))
    assert np.all(c >= 0)
    lo = np.asarray(cx.vertex).reshape(cx.n_cells, -1, d).min(1)
    hi = np.asarray(cx.vertex).reshape(cx.n_cells, -1, d).max(1)
    tol = 1e-6
    assert np.all((p >= lo[c] - tol) & (p <= hi[c] + tol))


def test_breakpoint_grid_locates_faces_and_boundary_points(world, tmp_path):
    """Box worlds get a location grid whose bucket edges are the cells' own
    coordinates (about one candidate per bucket); points on cell faces, on the
    free space's boundary and at box corners are still located."""
    d, bounds, boxes, cx, field = world
    g = field.geometry
    if d == 2:
        assert g.grid_edges.shape[1] == 0  # 2-D keeps the uniform shapely-built grid
        return
    assert g.grid_edges.shape[1] > 0 and g.grid_cells.shape[1] <= 2
    V = np.asarray(cx.vertex).reshape(cx.n_cells, -1, d)
    lo, hi = V.min(1), V.max(1)
    rng = np.random.default_rng(7)
    # face points: a random cell, one coordinate pinned to its lower or upper side
    c = rng.integers(0, cx.n_cells, 600)
    p = lo[c] + rng.random((600, d)) * (hi[c] - lo[c])
    axis = rng.integers(0, d, 600)
    side = rng.random(600) < 0.5
    p[np.arange(600), axis] = np.where(side, lo[c, axis], hi[c, axis])
    p = np.concatenate([p, lo[c[:50]], hi[c[:50]]])  # and corners
    got = np.asarray(jf.locate(field, p.astype(np.float32)))
    assert np.all(got >= 0), f"{(got < 0).sum()} face / corner points not located"
    tol = 1e-5
    assert np.all((p >= lo[got] - tol) & (p <= hi[got] + tol))
    # obstacle interiors stay outside
    inside = np.array([(b[:, 0] + b[:, 1]) / 2 for b in boxes])
    assert np.all(np.asarray(jf.locate(field, inside)) == -1)
    # the grid survives save / load; a file without grid_edges (written before
    # breakpoint grids, whose grids were uniform) loads with the uniform default
    path = tmp_path / "f.npz"
    jf.save_field(field, path)
    back = jf.load_field(path)
    np.testing.assert_array_equal(np.asarray(back.geometry.grid_edges), np.asarray(g.grid_edges))
    data = dict(np.load(path, allow_pickle=False))
    data.pop("geometry/grid_edges")
    old = tmp_path / "old.npz"
    np.savez(old, **data)
    assert jf.load_field(old).geometry.grid_edges.shape == (d, 0)


def test_certify_3d():
    bounds, boxes = box_world(3)
    cx = jf.decompose_boxes(bounds, boxes)
    field = jf.build_field(cx, goal=roomy_goal(cx))
    cert = jf.certify(field)
    assert cert.ok, cert.summary() if hasattr(cert, "summary") else str(cert)


def test_certify_3d_theorem1_identity_matches_exact_regions():
    """In d > 2 certify takes Theorem 1's margins from Proposition 2's slacks; they
    must equal (exit) or bound from below (bisector) the minima over the exact
    regions of influence, and a broken attractor must still be reported."""
    from jaxfield._checks.certify import region_vertices

    bounds, boxes = box_world(3)
    cx = jf.decompose_boxes(bounds, boxes)
    field = jf.build_field(cx, goal=roomy_goal(cx), cell_field="beyond-exit")
    cert = jf.certify(field)
    assert cert.ok and cert.margins["thm1-exit"] > 0
    g, P = field.geometry, np.asarray(field.params.attractor, np.float64)
    N, B = np.asarray(g.normals, np.float64), np.asarray(g.offsets, np.float64)
    worst_exit, worst_bis = np.inf, np.inf
    for c in np.flatnonzero(np.asarray(g.cell_kind) == 0):
        faces = np.flatnonzero(np.asarray(g.face_mask[c]))
        e, p = int(g.exit_face[c]), P[c]
        V = np.asarray(cx.vertices[c], np.float64)
        d_c = float(np.max(np.linalg.norm(V[:, None] - V[None], axis=-1)))
        s_e = N[c, e] @ p - B[c, e]
        for k, j in enumerate(faces):
            R = region_vertices(N[c, faces], B[c, faces], V, k)
            if j == e:
                exact = np.min((p - R) @ N[c, e])
                assert exact == pytest.approx(s_e, abs=1e-9)
                worst_exit = min(worst_exit, exact / d_c)
            else:
                exact = np.min((p - R) @ (N[c, e] - N[c, j]))
                assert s_e + (B[c, j] - N[c, j] @ p) <= exact + 1e-9
                worst_bis = min(worst_bis, exact / d_c)
    assert cert.margins["thm1-exit"] == pytest.approx(worst_exit, abs=1e-9)
    assert cert.margins["thm1-bisector"] <= worst_bis + 1e-9
    # an attractor inside its cell: Proposition 2 fails, the exact regions are used
    c = int(np.flatnonzero(np.asarray(g.cell_kind) == 0)[0])
    bad = P.copy()
    bad[c] = np.asarray(cx.vertices[c]).mean(0)
    broken = jf.build_field(cx, goal=roomy_goal(cx), cell_field=bad.astype(np.float32))
    conds = {(v.cell, v.condition) for v in jf.certify(broken).violations}
    assert (c, "prop2-exit") in conds and (c, "thm1-exit") in conds


# --------------------------------------------------------------- save / load
def test_save_load_nd_roundtrip(tmp_path):
    bounds, boxes = box_world(3)
    cx = jf.decompose_boxes(bounds, boxes)
    field = jf.build_field(cx, goal=roomy_goal(cx))
    jf.save_field(field, tmp_path / "f.npz")
    g = jf.load_field(tmp_path / "f.npz")
    cy = g.info.complex
    assert cy.dim == 3 and cy.n_cells == cx.n_cells
    for name in ("face_start", "face_normal", "face_offset", "face_neighbor", "face_neighbor_face",
                 "vertex_start", "vertex"):
        np.testing.assert_array_equal(getattr(cy, name), getattr(cx, name))
    np.testing.assert_array_equal(cy.face_centroids, cx.face_centroids)
    for c in (0, cx.n_cells - 1):
        for f0, f1 in zip(cx.face_vertices[c], cy.face_vertices[c]):
            np.testing.assert_array_equal(f0, f1)
    p = sample(box_free(boxes, bounds), bounds, 500, 5)
    np.testing.assert_array_equal(np.asarray(jf.evaluate(g, p)), np.asarray(jf.evaluate(field, p)))


def test_save_load_polytope_complexes_2d_and_4d(tmp_path):
    for d in (2, 4):
        cells = [box_h([0] * d, [1] * d), box_h([1] + [0] * (d - 1), [2] + [1] * (d - 1))]
        cx = jf.CellComplex.from_polytopes(cells)
        goal = np.full(d, 0.4)
        field = jf.build_field(cx, goal=goal)
        jf.save_field(field, tmp_path / f"f{d}.npz")
        g = jf.load_field(tmp_path / f"f{d}.npz")
        np.testing.assert_array_equal(g.info.complex.face_neighbor, cx.face_neighbor)
        p = np.random.default_rng(0).random((50, d)) * np.r_[2, [1] * (d - 1)]
        np.testing.assert_array_equal(np.asarray(jf.evaluate(g, p)), np.asarray(jf.evaluate(field, p)))


# ---------------------------------------------------------------- arrangements
def test_arrangement_2d_triangle_and_square():
    bounds = np.array([[0.0, 1.0], [0.0, 1.0]])
    tri = np.array([[0.2, 0.2], [0.5, 0.25], [0.3, 0.6]])
    A, b = [], []
    for i in range(3):
        p, q = tri[i], tri[(i + 1) % 3]
        n = np.array([q[1] - p[1], p[0] - q[0]])
        A.append(n)
        b.append(n @ p)
    obstacles = [(np.array(A), np.array(b)), box_h([0.6, 0.5], [0.8, 0.9])]
    cx = jf.decompose_arrangement(bounds, obstacles)
    free_poly = shapely.box(0, 0, 1, 1).difference(shapely.Polygon(tri)).difference(shapely.box(0.6, 0.5, 0.8, 0.9))
    union = shapely.union_all(cx.polygons())
    assert abs(union.area - free_poly.area) < 1e-9
    goal = np.array([0.9, 0.1]) + 1e-3
    field = jf.build_field(cx, goal=goal)
    rng = np.random.default_rng(0)
    q = rng.random((400, 2))
    q = q[shapely.contains_xy(free_poly, q[:, 0], q[:, 1])][:100]
    r = jf.rollout(field, q, dt=0.01, steps=1500)
    P = np.asarray(r.positions)
    assert np.asarray(r.reached).all()
    c = collisions(free_poly, P)  # saved states and the chords between them
    assert not c, str(c)


@pytest.mark.slow
def test_arrangement_3d_tetrahedron():
    bounds = np.array([[0.0, 1.0]] * 3)
    V = np.array([[0.3, 0.3, 0.3], [0.7, 0.3, 0.3], [0.3, 0.7, 0.3], [0.3, 0.3, 0.7]])
    A, b = [], []
    for i in range(4):
        o = [V[k] for k in range(4) if k != i]
        n = np.cross(o[1] - o[0], o[2] - o[0])
        if n @ (V[i] - o[0]) > 0:
            n = -n
        A.append(n)
        b.append(n @ o[0])
    A, b = np.array(A), np.array(b)
    cx = jf.decompose_arrangement(bounds, [(A, b)])
    assert cx.dim == 3
    # no cell centroid is inside the obstacle, and the volumes add up
    assert not np.any(np.all(cx.centroids @ A.T < b, axis=1))
    from scipy.spatial import ConvexHull

    vol = sum(ConvexHull(v).volume for v in cx.vertices)
    np.testing.assert_allclose(vol, 1 - ConvexHull(V).volume, rtol=1e-9)
    field = jf.build_field(cx, goal=np.array([0.85, 0.8, 0.9]))
    free = lambda q: np.all((q >= 0) & (q <= 1), -1) & ~np.all(q @ A.T < b - 1e-12, -1)  # noqa: E731
    starts = sample(free, bounds, 60, 7)
    r = jf.rollout(field, starts, dt=0.01, steps=1500)
    P = np.asarray(r.positions)
    assert np.asarray(r.reached).all()
    col = collisions_sampled(free, P, per_chord=4)  # states and 4 points of every chord
    assert not col, str(col)


# ------------------------------------------------------ sampled configuration spaces
def arm_checker(lengths, obstacles, margin=0.0):
    """Batched collision checker of a planar arm (base at the origin) among shapely obstacles."""
    obs = shapely.union_all(obstacles)
    if margin > 0:
        obs = obs.buffer(margin)
    shapely.prepare(obs)
    L = np.asarray(lengths)

    def joints(q):
        a = np.cumsum(q, axis=1)
        steps = np.stack([L * np.cos(a), L * np.sin(a)], -1)
        return np.concatenate([np.zeros((len(q), 1, 2)), np.cumsum(steps, 1)], 1)

    def is_free(q):
        q = np.asarray(q, dtype=np.float64)
        return ~shapely.intersects(obs, shapely.linestrings(joints(q)))

    return is_free


def dense_in_simplices(simplices, k, seed=0):
    """`k` random points (uniform barycentric weights) in each simplex of
    `simplices (S, d+1, d)`, plus every simplex's edge midpoints: `(S, k', d)`."""
    rng = np.random.default_rng(seed)
    S = np.asarray(simplices, np.float64)
    w = rng.dirichlet(np.ones(S.shape[1]), size=(len(S), k))
    inner = np.einsum("skv,svd->skd", w, S)
    ii, jj = np.triu_indices(S.shape[1], 1)
    mids = 0.5 * (S[:, ii] + S[:, jj])
    return np.concatenate([inner, mids], axis=1)


def simplices_of(cx):
    return np.stack([np.asarray(v, np.float64) for v in cx.vertices])


ARM = dict(lengths=(1.0, 0.8),
           obstacles=[shapely.box(1.1, -0.3, 1.5, 0.3), shapely.Point(-0.8, 1.0).buffer(0.3)])
ARM_RES = 0.1


@pytest.fixture(scope="module")
def arm():
    exact = arm_checker(**ARM)
    # a margin that covers how far the arm moves between checked configurations:
    # |dp| <= (L1 + L2) |dq|_1 <= (L1 + L2) sqrt(2) res
    safe = arm_checker(**ARM, margin=1.8 * np.sqrt(2) * ARM_RES)
    bounds = np.array([[-np.pi, np.pi]] * 2)
    cx, info = jf.decompose_sampled(safe, bounds, n_samples=600, resolution=ARM_RES, key=0,
                                    return_info=True)
    return exact, safe, bounds, cx, info


def test_sampled_kept_simplices_are_collision_free(arm):
    """decompose_sampled's promise: every kept simplex is free. With the inflated
    checker, 400 random points and the edge midpoints of every kept triangle are
    free for the exact checker. The same sampling finds collisions in the
    triangles a vertex-only check keeps (the Delaunay triangles of free samples),
    so it would see a decomposition that skipped the lattice check."""
    exact, safe, bounds, cx, info = arm
    assert info["kept"] == cx.n_cells and info["kept"] < info["simplices"]
    tri = simplices_of(cx)
    pts = dense_in_simplices(tri, 400)
    free = exact(pts.reshape(-1, 2)).reshape(pts.shape[:2])
    assert free.all(), f"{(~free.any(axis=1)).sum()} kept simplices hold a colliding point"
    # the naive decomposition: Delaunay of free samples, vertices checked only
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(0)
    q = bounds[:, 0] + rng.random((600, 2)) * (bounds[:, 1] - bounds[:, 0])
    q = q[safe(q)]
    naive = q[Delaunay(q).simplices]
    pts = dense_in_simplices(naive, 400)
    bad = ~exact(pts.reshape(-1, 2)).reshape(pts.shape[:2]).all(axis=1)
    assert bad.sum() >= 5, "the dense sampling would not see a vertex-only check"


def test_sampled_2link_arm_rollouts_collision_free_exactly(arm):
    exact, safe, bounds, cx, info = arm
    assert info["kept"] > 0
    goal_q = np.array([1.2, 0.3])
    assert safe(goal_q[None])[0]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jf.UnreachableCellsWarning)
        field = jf.build_field(cx, goal=goal_q)
    rng = np.random.default_rng(1)
    q = bounds[:, 0] + rng.random((3000, 2)) * 2 * np.pi
    q = q[exact(q)]
    c = np.asarray(jf.locate(field, q))
    reach = field.info.plan.reachable
    q = q[(c >= 0) & reach[np.maximum(c, 0)]][:100]
    assert len(q) == 100
    r = jf.rollout(field, q, dt=0.01, steps=2000)
    assert np.asarray(r.reached).all()
    # every saved configuration and the midpoint of every chord between them
    # (a step moves q by <= 0.01, far less than the checker's margin covers)
    col = collisions_sampled(exact, r.positions, per_chord=1)
    assert not col, str(col)


def test_sampled_3d_ball_obstacle():
    centre = np.array([0.5, 0.5, 0.5])

    def is_free(q):
        return np.linalg.norm(np.asarray(q) - centre, axis=1) > 0.25

    bounds = np.array([[0.0, 1.0]] * 3)
    cx, info = jf.decompose_sampled(is_free, bounds, n_samples=300, resolution=0.05,
                                    key=jax.random.key(0), return_info=True)
    assert cx.dim == 3 and set(cx.face_counts.tolist()) == {4}
    # every kept simplex's vertices and centroid are free
    assert is_free(cx.vertex).all() and is_free(cx.centroids).all()
    # and every point of it: 100 random points and the edge midpoints of each
    # tetrahedron are free for the checker itself (resolution-complete: the ball's
    # cap between two lattice points 0.05 apart could be 0.05^2 / (8 * 0.25) deep;
    # with this seed none of the 1656 tetrahedra holds such a point)
    tets = simplices_of(cx)
    assert tets.shape[1:] == (4, 3)
    pts = dense_in_simplices(tets, 100)
    assert is_free(pts.reshape(-1, 3)).all()
    # adjacency symmetric
    k = cx.face_neighbor >= 0
    m, mj = cx.face_neighbor[k], cx.face_neighbor_face[k]
    assert np.all(cx.face_neighbor[cx.face_start[m] + mj] == cx.face_cell[k])
    np.testing.assert_allclose(cx.face_normal[cx.face_start[m] + mj], -cx.face_normal[k], atol=1e-9)
