"""The kernel against the NumPy reference, its guarantees, and its gradients."""

import dataclasses

import numpy as np
import pytest
import jax
import jax.numpy as jnp
from scipy.spatial import Delaunay

import jaxfield as jf
from jaxfield._field.kernel import bump
from jaxfield._plan import make_plan

import reference


def delaunay_complex(seed, n=30):
    """A random face-to-face complex of triangles over a random point set."""
    rng = np.random.default_rng(seed)
    pts = np.concatenate([rng.uniform(0, 1, (n, 2)), [[0, 0], [1, 0], [1, 1], [0, 1]]])
    tri = Delaunay(pts)
    cells = []
    for s in tri.simplices:
        v = pts[s]
        e1, e2 = v[1] - v[0], v[2] - v[0]
        area = e1[0] * e2[1] - e1[1] * e2[0]
        if abs(area) < 1e-6:
            continue
        cells.append(v if area > 0 else v[::-1])
    return jf.CellComplex.from_polygons(cells, check=False)


def field_for(cx, seed, x64=False, perturb=True):
    """A field on cx with the goal at a cell centroid and perturbed admissible params."""
    rng = np.random.default_rng(seed)
    goal = cx.centroids[rng.integers(cx.n_cells)]
    plan = make_plan(cx, goal)
    field = jf.pack(cx, plan, dtype=jnp.float64 if x64 else jnp.float32)
    if perturb:
        p = field.params
        att = np.array(p.attractor, np.float64)
        fv = np.array(p.face_vectors, np.float64)
        # move attractors along their exit face, tilt face vectors a little
        for c in np.flatnonzero(plan.exit_face >= 0):
            a, b = cx.face_vertices[c][plan.exit_face[c]]
            att[c] = a + rng.uniform(0.2, 0.8) * (b - a)
        fv = fv + 0.2 * rng.normal(size=fv.shape)
        fv /= np.linalg.norm(fv, axis=1, keepdims=True)
        field = dataclasses.replace(
            field, params=jf.FieldParams(jnp.asarray(att, field.dtype), jnp.asarray(fv, field.dtype))
        )
    return field


def sample_in_cells(cx, n_per_cell, rng):
    pts, cells = [], []
    for c, v in enumerate(cx.vertices):
        w = rng.dirichlet(np.ones(len(v)), size=n_per_cell)
        pts.append(w @ v)
        cells.append(np.full(n_per_cell, c))
    return np.concatenate(pts), np.concatenate(cells)


def merged_convex_complex(seed):
    """Hertel-Mehlhorn cells (up to ~8 faces) of a box minus random rotated squares."""
    import shapely

    rng = np.random.default_rng(seed)
    holes = []
    for _ in range(6):
        c = rng.uniform(1.5, 8.5, 2)
        sq = shapely.box(*(c - 0.4), *(c + 0.4))
        holes.append(shapely.affinity.rotate(sq, rng.uniform(0, 90)))
    free = shapely.box(0, 0, 10, 10).difference(shapely.union_all(holes))
    return jf.decompose(jf.Environment(free=free), method="convex")


@pytest.fixture(scope="module")
def random_fields():
    """Three random triangle complexes and one of larger merged convex cells."""
    with jax.enable_x64(True):
        fields = [field_for(delaunay_complex(seed), seed, x64=True) for seed in range(3)]
        fields.append(field_for(merged_convex_complex(3), 3, x64=True))
        assert fields[-1].info.complex.face_counts.max() >= 5
        return fields


def test_bump_properties():
    s = jnp.linspace(-0.5, 1.5, 2001)
    b = bump(s)
    assert float(b[s <= 0].max()) == 0.0 and float(b[s >= 1].min()) == 1.0
    assert bool(jnp.all(jnp.diff(b) >= 0))
    # every derivative vanishes at 0 and 1: the first three are ~0 just inside
    d1 = jax.grad(bump)
    d2 = jax.grad(d1)
    d3 = jax.grad(d2)
    for f in (d1, d2, d3):
        for s0 in (1e-3, 1 - 1e-3, 0.0, 1.0, -1.0, 2.0):
            assert abs(float(f(jnp.float32(s0)))) < 1e-6


def test_kernel_matches_numpy_reference(random_fields):
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for field in random_fields:
            cx = field.info.complex
            pts, cells = sample_in_cells(cx, 4, rng)
            got = np.asarray(jf.evaluate(field, pts, cells=cells))
            want = np.stack([reference.field_vector(field, x, c) for x, c in zip(pts, cells)])
            np.testing.assert_allclose(got, want, atol=1e-10)
            # and with point location instead of known cells
            got2 = np.asarray(jf.evaluate(field, pts))
            np.testing.assert_allclose(got2, want, atol=1e-10)


def test_blocked_kernel_equals_one_point_kernel_and_its_gradients(random_fields):
    """`vectors_at` (one table row per point, the goal decay behind a per-block
    cond) equals the one-point `vector_at` with the field's params, on blocks
    with and without goal-cell rows and with invalid rows; so do the gradients
    with respect to the parameters."""
    from jaxfield._field.kernel import kernel_table, vector_at, vectors_at

    rng = np.random.default_rng(5)
    with jax.enable_x64(True):
        for field in (random_fields[0], random_fields[-1]):  # triangles; up to 8 faces
            g, prm = field.geometry, field.params
            pts, cells = sample_in_cells(field.info.complex, 3, rng)
            goal_cells = np.flatnonzero(np.asarray(g.cell_kind) == 1)
            near_goal = np.isin(cells, goal_cells)
            assert near_goal.any() and (~near_goal).any()
            pts[:2], cells[:2] = np.nan, -1  # invalid rows
            pts, cells = jnp.asarray(pts), jnp.asarray(cells, jnp.int32)
            one = jax.jit(lambda p, x, c: jax.vmap(lambda x, c: vector_at(g, p, x, c))(x, c))
            blocked = jax.jit(lambda p, x, c: vectors_at(g, kernel_table(g, p), x, c))
            want = one(prm, pts, cells)
            for rows in (np.arange(len(cells)), np.flatnonzero(~near_goal)):
                got = blocked(prm, pts[rows], cells[rows])
                np.testing.assert_allclose(np.asarray(got), np.asarray(want)[rows], atol=1e-14)
            w = jnp.asarray(rng.normal(size=want.shape))
            loss = lambda v: jnp.sum(jnp.where(jnp.isfinite(v), v, 0.0) * w)  # noqa: E731
            g1 = jax.jit(jax.grad(lambda p: loss(one(p, pts, cells))))(prm)
            g2 = jax.jit(jax.grad(lambda p: loss(blocked(p, pts, cells))))(prm)
            for a, b in zip(jax.tree_util.tree_leaves(g1), jax.tree_util.tree_leaves(g2)):
                assert np.isfinite(np.asarray(b)).all()
                np.testing.assert_allclose(np.asarray(b), np.asarray(a), atol=1e-12)


def test_locate_matches_brute_force(random_fields):
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        for field in random_fields:
            lo, hi = field.info.complex.bounds
            pts = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), (300, 2))
            got = np.asarray(jf.locate(field, pts))
            want = np.array([reference.locate(field, x) for x in pts])
            np.testing.assert_array_equal(got, want)


def test_locate_on_vertices_and_faces_is_deterministic(random_fields):
    with jax.enable_x64(True):
        field = random_fields[0]
        cx = field.info.complex
        pts = np.concatenate([np.concatenate(cx.vertices), np.stack(
            [cx.face_centroid(c, j) for c in range(cx.n_cells) for j in range(3)])])
        a = np.asarray(jf.locate(field, pts))
        b = np.asarray(jf.locate(field, pts[::-1]))[::-1]
        np.testing.assert_array_equal(a, b)
        assert np.all(a >= 0)
        for x, c in zip(pts, a):  # the chosen cell really contains the point
            assert np.max(cx.normals[c] @ x - cx.offsets[c]) <= float(field.geometry.locate_tol)


def test_outside_points_are_nan_and_minus_one(random_fields):
    field = random_fields[0]
    with jax.enable_x64(True):
        pts = np.array([[-1.0, 0.5], [0.5, 7.0], [np.nan, 0.5], [np.inf, 0.0]])
        assert np.all(np.asarray(jf.locate(field, pts)) == -1)
        assert np.all(np.isnan(np.asarray(jf.evaluate(field, pts))))
        # known-cell path: id -1 or out of range gives NaN rows too
        v = np.asarray(jf.evaluate(field, np.array([[0.5, 0.5]] * 2), cells=[-1, 10**6]))
        assert np.all(np.isnan(v))


def test_unit_norm_away_from_goal(random_fields):
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        for field in random_fields:
            cx = field.info.complex
            pts, cells = sample_in_cells(cx, 20, rng)
            v = np.asarray(jf.evaluate(field, pts, cells=cells))
            far = np.linalg.norm(pts - np.asarray(field.goal), axis=1) > float(field.geometry.goal_radius)
            np.testing.assert_allclose(np.linalg.norm(v[far], axis=1), 1.0, atol=1e-12)
            assert np.all(np.linalg.norm(v, axis=1) <= 1 + 1e-12)


def transition_faces(field):
    """(cell, face, neighbour) for every face the plan crosses."""
    plan = field.info.plan
    return [(c, int(plan.exit_face[c]), int(plan.successor[c])) for c in np.flatnonzero(plan.exit_face >= 0)]


def test_face_field_on_faces_from_both_sides(random_fields):
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        for field in random_fields:
            cx = field.info.complex
            fv = np.asarray(field.params.face_vectors)
            for c, j, m in transition_faces(field):
                a, b = cx.face_vertices[c][j]
                n = cx.normals[c][j]
                t = rng.uniform(0.1, 0.9, 5)
                on = a + t[:, None] * (b - a)
                want = fv[int(field.geometry.face_slot[c, j])]
                want = want / np.linalg.norm(want)
                inside = np.asarray(jf.evaluate(field, on - 1e-9 * n, cells=[c] * 5))
                across = np.asarray(jf.evaluate(field, on + 1e-9 * n, cells=[m] * 5))
                np.testing.assert_allclose(inside, want[None].repeat(5, 0), atol=1e-7)
                np.testing.assert_allclose(across, want[None].repeat(5, 0), atol=1e-7)
                # located (no cells given) points on either side agree too
                v1 = np.asarray(jf.evaluate(field, on - 1e-6 * n))
                v2 = np.asarray(jf.evaluate(field, on + 1e-6 * n))
                np.testing.assert_allclose(v1, v2, atol=1e-6)


def test_non_transition_faces_point_into_each_cell(random_fields):
    with jax.enable_x64(True):
        for field in random_fields:
            cx, plan = field.info.complex, field.info.plan
            for c in range(cx.n_cells):
                for j in range(len(cx.offsets[c])):
                    m = cx.neighbors[c][j]
                    crossing = plan.exit_face[c] == j or (m >= 0 and plan.exit_face[m] == cx.neighbor_faces[c][j])
                    if crossing:
                        continue
                    a, b = cx.face_vertices[c][j]
                    x = 0.5 * (a + b) - 1e-9 * cx.normals[c][j]
                    v = np.asarray(jf.evaluate(field, x[None], cells=[c]))[0]
                    # the unperturbed default would be exactly inward; perturbed ones still enter
                    assert v @ cx.normals[c][j] < 0


def test_cell_field_on_voronoi_bisectors(random_fields):
    with jax.enable_x64(True):
        for field in random_fields:
            cx, plan = field.info.complex, field.info.plan
            att = np.asarray(field.params.attractor)
            for c in range(cx.n_cells):
                if c == plan.goal_cell:
                    continue
                v = cx.vertices[c]
                k = len(v)
                for j in range(k):
                    # vertex j joins face j-1 and face j; the inward angle bisector is the GVD there
                    ni, nj = cx.normals[c][j - 1], cx.normals[c][j]
                    d = -(ni + nj)
                    d /= np.linalg.norm(d)
                    x = v[j] + 1e-3 * d
                    got = np.asarray(jf.evaluate(field, x[None], cells=[c]))[0]
                    want = reference.unit(att[c] - x)
                    np.testing.assert_allclose(got, want, atol=1e-9)


def test_smooth_along_segments_crossing_faces(random_fields):
    """One-sided finite differences of V agree on both sides of a crossed face."""
    with jax.enable_x64(True):
        field = random_fields[1]
        cx = field.info.complex
        rng = np.random.default_rng(4)
        h = 1e-4
        for c, j, m in transition_faces(field)[:15]:
            a, b = cx.face_vertices[c][j]
            x0 = a + rng.uniform(0.3, 0.7) * (b - a)
            u = cx.normals[c][j] + 0.5 * rng.normal(size=2) * 0.3
            u /= np.linalg.norm(u)
            # just past the face on each side, the second point further along
            xs = np.stack([x0 - 2 * h * u, x0 - h * u, x0 + h * u, x0 + 2 * h * u])
            vs = np.asarray(jf.evaluate(field, xs))
            left = (vs[1] - vs[0]) / h
            right = (vs[3] - vs[2]) / h
            scale = 1 + np.abs(left).max()
            assert np.abs(left - right).max() <= 1e-2 * scale


def test_grad_finite_everywhere_that_matters(random_fields):
    with jax.enable_x64(True):
        field = random_fields[2]
        cx = field.info.complex
        g = np.asarray(field.goal)
        pts = [g, g + 1e-7, g + 0.5 * float(field.geometry.goal_radius)]
        for c in range(cx.n_cells):
            v = cx.vertices[c]
            pts += list(v)  # vertices
            pts += [0.5 * (v[k] + v[(k + 1) % len(v)]) for k in range(len(v))]  # on faces
            pts.append(v.mean(0))
            pts.append(v[0] + 1e-3 * (-(cx.normals[c][-1] + cx.normals[c][0])))  # bisector
        pts += list(np.asarray(field.params.attractor))  # x == p: unit(p - x) at 0/0
        pts = jnp.asarray(np.array(pts))

        def loss(params):
            f = dataclasses.replace(field, params=params)
            v = jf.evaluate(f, pts)
            return jnp.nansum(v * jnp.array([1.0, -0.7]))

        grads = jax.grad(loss)(field.params)
        for leaf in jax.tree_util.tree_leaves(grads):
            assert bool(jnp.all(jnp.isfinite(leaf)))
        assert float(jnp.abs(grads.attractor).sum()) > 0
        assert float(jnp.abs(grads.face_vectors).sum()) > 0


def test_check_grads_float64(random_fields):
    from jax.test_util import check_grads

    with jax.enable_x64(True):
        field = random_fields[0]
        rng = np.random.default_rng(5)
        pts, cells = sample_in_cells(field.info.complex, 2, rng)

        def f(att, fv):
            fl = dataclasses.replace(field, params=jf.FieldParams(att, fv))
            return jf.evaluate(fl, pts, cells=cells)

        check_grads(f, (field.params.attractor, field.params.face_vectors), order=1, modes=["rev", "fwd"], eps=1e-6)


def test_float32_by_default_and_no_promotion():
    cx = delaunay_complex(7, n=10)
    field = jf.pack(cx, make_plan(cx, cx.centroids[0]))
    assert field.dtype == jnp.float32
    v = jf.evaluate(field, np.random.default_rng(0).uniform(0, 1, (10, 2)))
    assert v.dtype == jnp.float32
    r = jf.rollout(field, np.asarray(cx.centroids[:3]), dt=0.02, steps=10)
    assert r.positions.dtype == jnp.float32


def test_padded_face_slots_have_no_influence(random_fields):
    """Changing padded geometry rows changes nothing; grads through them are zero."""
    with jax.enable_x64(True):
        field = random_fields[0]
        geom = field.geometry
        assert geom.max_faces > 3  # triangles padded to 4 slots
        rng = np.random.default_rng(6)
        pts, cells = sample_in_cells(field.info.complex, 3, rng)
        v0 = jf.evaluate(field, pts, cells=cells)
        mask = geom.face_mask
        junk = dataclasses.replace(
            geom,
            normals=jnp.where(mask[..., None], geom.normals, 123.0),
            offsets=jnp.where(mask, geom.offsets, -55.0),
        )
        v1 = jf.evaluate(dataclasses.replace(field, geometry=junk), pts, cells=cells)
        np.testing.assert_array_equal(np.asarray(v0), np.asarray(v1))

        def loss(g):
            return jnp.sum(jf.evaluate(dataclasses.replace(field, geometry=g), pts, cells=cells))

        gg = jax.grad(loss, allow_int=True)(geom)
        pad = ~np.asarray(mask)
        assert np.all(np.isfinite(np.asarray(gg.normals)))
        assert np.all(np.asarray(gg.normals)[pad] == 0)
        assert np.all(np.asarray(gg.offsets)[pad] == 0)


def test_evaluate_compiles_once_per_shape(random_fields):
    from jaxfield._field import evaluate as _field

    with jax.enable_x64(True):
        field = random_fields[0]
        pts = np.random.default_rng(8).uniform(0, 1, (17, 2))
        jf.evaluate(field, pts)
        n0 = _field._evaluate._cache_size()
        tuned = dataclasses.replace(field, params=jax.tree_util.tree_map(lambda a: a * 1.0, field.params))
        jf.evaluate(tuned, pts + 0.01)
        jf.evaluate(field, pts * 0.5)
        assert _field._evaluate._cache_size() == n0


def test_bump_derivatives_finite_in_float32():
    """Near the cut-off the chain rule squares exp(L): with L = 80 that overflowed
    float32 and gave NaN derivatives (seen by the tracking law's Jacobian)."""
    from jaxfield._field.kernel import bump

    s = jnp.linspace(1e-5, 1 - 1e-5, 400_001, dtype=jnp.float32)
    d1 = jax.vmap(jax.grad(bump))(s)
    d2 = jax.vmap(jax.grad(jax.grad(bump)))(s)
    assert bool(jnp.all(jnp.isfinite(d1))) and bool(jnp.all(jnp.isfinite(d2)))
    assert float(d1.min()) >= 0  # monotone
