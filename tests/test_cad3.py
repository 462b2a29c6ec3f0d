"""jaxfield.cad in 3-D: the cylindrical algebraic decomposition of a box minus
spheres and cylinders, and its smooth field (issue 9, 3-D part).

Hand-derived decompositions (one sphere; cylinders along x, y and z), section
values and implicit derivatives against numpy / sympy roots, the field's
properties, windows, continuity across the 2-cells trajectories cross, convergence
with collisions checked by the polynomial signs (not by `locate`), input errors.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy

import jaxfield as jf
from helpers import collisions_sampled
from jaxfield import cad as jc
from jaxfield.cad._algebra import X as XR
from jaxfield.cad._algebra import Y as YR
from jaxfield.cad._decompose3 import Z as ZR
from jaxfield.cad._field3 import bounds3

x, y, z = sympy.symbols("x y z")
R = sympy.Rational
BOX = ((-2, 2), (-2, 2), (-2, 2))


def sphere(cx, cy, cz, r):
    return (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2 - r**2


@pytest.fixture(scope="module")
def one_sphere():
    return jc.decompose([sphere(0, 0, 0, 1)], BOX)


@pytest.fixture(scope="module")
def sphere_field(one_sphere):
    # goal under the sphere: the columns beside it exit through windows (z < 0)
    return jc.build_field(one_sphere, (0.1, 0.05, -1.6))


@pytest.fixture(scope="module")
def mixed():
    """Two spheres, a cylinder along z (a pillar through the box) and one along x."""
    obs = [sphere(R(-6, 5), R(4, 5), R(3, 10), R(4, 5)),
           sphere(R(13, 10), -1, R(-1, 5), R(9, 10)),
           (x - R(1, 5)) ** 2 + (y + R(1, 10)) ** 2 - R(1, 4),
           (y - R(19, 10)) ** 2 + (z + R(9, 10)) ** 2 - R(9, 20) ** 2]
    return jc.decompose(obs, ((-3, 3), (-3, 3), (-2, 2)))


@pytest.fixture(scope="module")
def mixed_field(mixed):
    return jc.build_field(mixed, (2.5, 2.5, 1.5))


def free_points(cad, n, seed=0):
    rng = np.random.default_rng(seed)
    b = np.asarray(cad.box)
    p = rng.uniform(b[:, 0], b[:, 1], (20 * n, 3))
    return p[cad.is_free(p)][:n]


def cells_by_sample(cad):
    return {tuple(np.round(c.sample, 3)): c.id for c in cad.cells}


# ------------------------------------------------------ decomposition -------

def test_one_sphere_hand_derived(one_sphere):
    """Projection: disc_z = -4 (x^2 + y^2 - 1) (the silhouette circle) and the wall
    values x^2 + y^2 + 3 (no real points); base: critical x = -1, 1 (the circle's
    vertical tangents), 5 base 2-cells, 6 base 1-cells (2 arcs, 4 fibre segments).
    Lifting: 1 free 3-cell over each of the 4 base cells outside the disc, 3 over the
    disc (below / sphere / above): 7 3-cells, 6 free. Faces: each arc's stack
    (a double root at z = 0) has 2 free sectors, joining the column beside the disc
    to the cells below and above the sphere (windows); each fibre segment joins two
    columns: 8 faces."""
    cad = one_sphere
    assert cad.dim == 3
    assert cad.counts["critical_values"] == 2
    assert np.allclose(cad.base.critical, [-1, 1])
    assert cad.counts["base_cells_2"] == 5 and cad.counts["base_cells_1"] == 6
    assert cad.counts["cells_3"] == 7 and cad.counts["free_3"] == 6
    assert cad.counts["faces"] == 8
    names = {(-1.5, 0.0, 0.0): "left", (0.0, -1.5, 0.0): "front", (0.0, 0.0, -1.5): "below",
             (0.0, 0.0, 1.5): "above", (0.0, 1.5, 0.0): "back", (1.5, 0.0, 0.0): "right"}
    ids = cells_by_sample(cad)
    assert set(ids) == set(names)
    n = {ids[k]: v for k, v in names.items()}
    adj = {frozenset((n[f.left], n[f.right])) for f in cad.faces}
    want = {frozenset(p) for p in [("front", "below"), ("front", "above"), ("back", "below"),
                                   ("back", "above"), ("left", "front"), ("left", "back"),
                                   ("right", "front"), ("right", "back")]}
    assert adj == want
    # the column in front of the sphere meets "below" and "above" through the two
    # halves of its face over the arc y = -sqrt(1 - x^2): windows
    front = ids[(0.0, -1.5, 0.0)]
    arc = next(e for e in cad.edges if e.kind == "sec" and e.lower == (1, 0))
    assert np.allclose([float(p) for p in arc.points], [-2, 0, 2])
    assert cad.cells[front].runs[arc.id] == (0, 2)
    assert cad.cells[ids[(0.0, 0.0, -1.5)]].runs[arc.id] == (0, 1)
    assert cad.cells[ids[(0.0, 0.0, 1.5)]].runs[arc.id] == (1, 2)
    # exact signs at the rational sample points
    p = cad.polys[0]
    for c in cad.cells:
        assert p.eval(c.exact) > 0


@pytest.mark.parametrize("obstacle, crit, free, faces", [
    # along x: disc_z = y^2 - 1 gives the horizontal lines y = -1, 1 (no critical x)
    (y**2 + z**2 - 1, [], 4, 4),
    # along y: disc_z = x^2 - 1 gives the vertical lines x = -1, 1 (critical values)
    (x**2 + z**2 - 1, [-1, 1], 4, 4),
    # along z: independent of z, its own projection factor; the disc's column is all
    # obstacle, the 4 columns around it form a ring
    (x**2 + y**2 - 1, [-1, 1], 4, 4),
])
def test_cylinders_hand_derived(obstacle, crit, free, faces):
    cad = jc.decompose([obstacle], BOX)
    assert np.allclose(cad.base.critical, crit)
    assert cad.counts["free_3"] == free and cad.counts["faces"] == faces
    pts = free_points(cad, 200)
    ex = np.array([cad.locate_exact(q) for q in pts])
    assert (ex >= 0).all()


def test_mixed_map_decomposes(mixed):
    # (its decomposition time is reported by experiments/cad3_example.py)
    assert mixed.counts["free_3"] == 55 and mixed.counts["faces"] == 104
    assert mixed.counts["cells_3"] == 73 and mixed.counts["critical_values"] == 8
    # every free 3-cell is reachable through faces (the free space is connected)
    seen, todo = {0}, [0]
    while todo:
        c = todo.pop()
        for _, _, _, o in mixed.cells[c].neighbors:
            if o not in seen:
                seen.add(o)
                todo.append(o)
    assert len(seen) == len(mixed.cells)


@pytest.mark.parametrize("obs, box, match", [
    ([x**2 + y**2 + z**3 - 1], BOX, "degree 3 in z"),
    ([x * z**2 + y**2 + z - 1], BOX, "leading coefficient in z"),
    ([(x**2 + y**2 + z**2 - 1) ** 2], BOX, "even multiplicity"),
    ([x**2 + y**2 + z**2 + 1], BOX, "empty interior"),
    ([x**2 + y**2 + z**2 - 1 + sympy.Symbol("w")], BOX, "unknown symbols"),
    ([x**2 + y**2 + z**2 - 1], ((-1, 1), (1, -1), (0, 1)), "empty or inverted"),
])
def test_input_errors(obs, box, match):
    with pytest.raises(jc.CADInputError, match=match):
        jc.decompose(obs, box)


def test_goal_errors(one_sphere):
    with pytest.raises(jc.CADGoalError):
        jc.build_field(one_sphere, (0.0, 0.0, 0.0))  # inside the sphere
    with pytest.raises(jc.CADGoalError):
        jc.build_field(one_sphere, (-1.0, 0.5, 0.5))  # on the critical plane x = -1
    with pytest.raises(jc.CADError, match="shape"):
        jc.build_field(one_sphere, (0.5, 0.5))


# ---------------------------------------------------------- sections --------

def test_sections_and_implicit_derivatives(mixed, mixed_field):
    """z-bounds against numpy's roots of p(x, y, .), base-section bounds against
    sympy's roots; derivatives against the implicit function theorem at the exact
    root (-p_x / p_z, -p_y / p_z) computed with sympy."""
    f = mixed_field
    pts = free_points(mixed, 120, seed=1)
    cells = np.asarray(jf.locate(f, pts))
    assert (cells >= 0).all()
    fb = jax.jit(jax.vmap(lambda q, c: bounds3(f, q, c)))
    lo, hi, dlo, dhi = (np.asarray(a, float) for a in fb(jnp.asarray(pts, f.dtype),
                                                          jnp.asarray(cells)))
    tol = 2e-4 if f.dtype == jnp.float32 else 1e-9
    checked_z = checked_y = 0
    for n, (q, c) in enumerate(zip(pts, cells)):
        cell = mixed.cells[c]
        for lev, zs in ((0, cell.zlo), (1, cell.zhi)):
            val = (lo, hi)[lev][n, 2]
            der = (dlo, dhi)[lev][n, 2]
            if zs.poly < 0:
                assert val == pytest.approx(mixed.box[2][lev])
                continue
            p = mixed.polys[zs.poly].as_expr()
            pz = sympy.Poly(p.subs({XR: sympy.Float(q[0], 30), YR: sympy.Float(q[1], 30)}), ZR)
            roots = np.roots([float(v) for v in pz.all_coeffs()])
            roots = roots[np.abs(roots.imag) < 1e-12].real
            assert np.min(np.abs(roots - val)) < tol
            r = roots[np.argmin(np.abs(roots - val))]
            sub = {XR: q[0], YR: q[1], ZR: r}
            gz = float(sympy.diff(p, ZR).subs(sub))
            if abs(gz) > 0.05:
                want = [-float(sympy.diff(p, XR).subs(sub)) / gz,
                        -float(sympy.diff(p, YR).subs(sub)) / gz]
                np.testing.assert_allclose(der, want, atol=50 * tol, rtol=50 * tol)
            checked_z += 1
        cyl = mixed.base.cylinders[cell.k]
        for lev, sec in ((0, cyl.sections[cell.j]), (1, cyl.sections[cell.j + 1])):
            if sec.poly < 0:
                continue
            g = mixed.base.polys[sec.poly].as_expr()
            gy = sympy.Poly(g.subs(XR, sympy.Float(q[0], 30)), YR)
            ys = sorted(float(sympy.re(r)) for r in gy.nroots(n=30)
                        if abs(sympy.im(r)) < 1e-20 and mixed.box[1][0] < sympy.re(r) < mixed.box[1][1])
            val = (lo, hi)[lev][n, 1]
            assert val == pytest.approx(ys[sec.branch], abs=tol)
            sub = {XR: q[0], YR: ys[sec.branch]}
            gyd = float(sympy.diff(g, YR).subs(sub))
            if abs(gyd) > 0.05:
                want = -float(sympy.diff(g, XR).subs(sub)) / gyd
                assert (dlo, dhi)[lev][n, 1, 0] == pytest.approx(want, abs=50 * tol, rel=50 * tol)
            checked_y += 1
    assert checked_z >= 10 and checked_y >= 10


def test_zsection_gradient_is_implicit():
    """`zsection`'s custom JVP is -p_x / p_z, -p_y / p_z (upper root of a sphere)."""
    from jaxfield.cad._field3 import zsection
    # x^2 + y^2 + z^2 - 1 = z^2 + 0 z + (x^2 + y^2 - 1)
    Bc = jnp.zeros((3, 3))
    Cc = jnp.zeros((3, 3)).at[0, 0].set(-1.0).at[2, 0].set(1.0).at[0, 2].set(1.0)
    g = jax.grad(lambda q: zsection(q[0], q[1], 1.0, Bc, Cc, 1.0))(jnp.array([0.3, -0.4]))
    zz = np.sqrt(1 - 0.09 - 0.16)
    np.testing.assert_allclose(np.asarray(g), [-0.3 / zz, 0.4 / zz], rtol=1e-5)


# -------------------------------------------------------------- field --------

def test_locate_and_unit_norm(mixed, mixed_field):
    rng = np.random.default_rng(2)
    b = np.asarray(mixed.box)
    p = rng.uniform(b[:, 0], b[:, 1], (3000, 3)) * 0.999
    c = np.asarray(jf.locate(mixed_field, p))
    ex = np.array([mixed.locate_exact(q) for q in p[:300]])
    np.testing.assert_array_equal(c[:300], ex)
    free = mixed.is_free(p)
    np.testing.assert_array_equal(c >= 0, free)
    v = np.asarray(jf.evaluate(mixed_field, p))
    assert np.isnan(v[~free]).all()
    far = free & (np.linalg.norm(p - np.asarray(mixed_field.goal), axis=1) > 0.5)
    np.testing.assert_allclose(np.linalg.norm(v[far], axis=1), 1, atol=1e-5)


def test_faces_push_away_from_obstacles(mixed, mixed_field):
    """Just outside every obstacle surface that bounds a cell in z, grad p . V > 0."""
    f = mixed_field
    pts = free_points(mixed, 600, seed=3)
    cells = np.asarray(jf.locate(f, pts))
    lo, hi, _, _ = (np.asarray(a, float) for a in jax.jit(jax.vmap(
        lambda q, c: bounds3(f, q, c)))(jnp.asarray(pts, f.dtype), jnp.asarray(cells)))
    qs, ps = [], []
    for n, c in enumerate(cells):
        cell = mixed.cells[c]
        for lev, zs in ((0, cell.zlo), (1, cell.zhi)):
            if zs.poly >= 0:
                q = pts[n].copy()
                q[2] = (lo, hi)[lev][n, 2] + (1e-3 if lev == 0 else -1e-3)
                qs.append(q)
                ps.append(zs.poly)
    qs = np.array(qs)
    v = np.asarray(jf.evaluate(f, qs), float)
    ok = np.isfinite(v).all(axis=1)
    # every such point is free and gets a vector (129 points for this seed): a NaN
    # 1e-3 from a surface would be a located point outside its cell
    assert len(qs) > 100
    assert ok.all(), f"{(~ok).sum()} of {len(qs)} points 1e-3 inside a cell got NaN: {qs[~ok][:5]}"
    grads = []
    for q, i in zip(qs, ps):
        p = mixed.polys[i].as_expr()
        grads.append([float(sympy.diff(p, s).subs({XR: q[0], YR: q[1], ZR: q[2]}))
                      for s in (XR, YR, ZR)])
    gv = np.sum(np.array(grads) * v, axis=1)
    assert (gv[ok] > 0).all()


@pytest.fixture(scope="module")
def sphere_rollout(one_sphere, sphere_field):
    starts = free_points(one_sphere, 30, seed=4)
    starts[:5] = [[0.0, -1.6, 1.8], [0.3, -1.8, 1.5], [-0.2, 1.7, 1.9], [0.1, 1.5, 1.2],
                  [0.0, 0.0, 1.8]]  # high above the window of the columns / the sphere
    r = jf.rollout(sphere_field, starts, dt=0.02, steps=1500)
    return starts, r


def test_convergence_no_collision(one_sphere, sphere_rollout):
    _, r = sphere_rollout
    assert bool(np.all(r.reached))
    pos = np.asarray(r.positions, float)
    assert np.isfinite(pos).all()
    # every saved state (save_every = 1) and 4 points of every chord between
    # them, by the polynomial signs
    c = collisions_sampled(one_sphere.is_free, pos, per_chord=4)
    assert not c, str(c)


def test_crossing_spheres_convergence_no_collision():
    """Two intersecting spheres (their intersection circle projects to a base curve;
    thin cells next to it): 40 starts reach the goal without collision. Start 18
    once stalled at the exit of a 4e-3-thin cell (RK4 stages beyond the sliver); the
    rollout now redoes steps whose stages leave the plan."""
    cad = jc.decompose([sphere(0, 0, 0, 1), sphere(R(7, 10), R(3, 10), R(2, 5), R(4, 5))], BOX)
    assert cad.counts["free_3"] == 114
    f = jc.build_field(cad, (1.8, 1.8, 1.8))
    rng = np.random.default_rng(0)
    p = rng.uniform(-2, 2, (3000, 3))
    starts = p[cad.is_free(p)][:40]
    r = jf.rollout(f, starts, dt=0.02, steps=3000)  # every state saved
    assert bool(np.all(r.reached))
    c = collisions_sampled(cad.is_free, r.positions, per_chord=4)
    assert not c, str(c)


def test_plot_refuses_3d(one_sphere):
    with pytest.raises(jc.CADError, match="2-D"):
        jc.plot(one_sphere)


def test_check_field_3d(sphere_field, mixed_field):
    """`check_field` on 3-D fields: the exact checks (plan, exit points in 60 digits)
    and the sampled ones (inward next to obstacle surfaces, non-exit faces and walls;
    outward face field on the exit windows; unit norm) all pass."""
    for f in (sphere_field, mixed_field):
        r = jc.check_field(f)
        assert r["ok"], r
        assert r["plan"]["how"] == "exact" and r["exit_points"]["how"].startswith("exact")
        for k in ("inward", "exit_window", "unit"):
            assert r[k]["how"].startswith("sampled")
    # the mixed map has obstacle z-bounds, obstacle sectors on lateral sides (the
    # pillar along z), faces of both levels and windows
    kinds = r["inward"]["by_kind"]
    assert kinds["obstacle"] > 300 and kinds["face"] > 1000 and kinds["wall"] > 500
    assert r["exit_window"]["samples"] >= 16 * 50 and r["unit"]["samples"] > 3000


def test_check_field_3d_catches_broken_fields(sphere_field):
    f = sphere_field
    succ, g = f.info["successor"], f.info["goal_cell"]
    # a target moved out of its exit face (z above the window): exit_points only
    c = next(i for i in range(f.n_cells) if succ[i] >= 0 and bool(f.has_window[i]))
    r = jc.check_field(dataclasses.replace(f, target=f.target.at[c, 2].set(1.2)))
    assert not r["ok"] and r["exit_points"]["bad_cells"] == [c]
    assert r["plan"]["ok"] and r["exit_window"]["ok"]
    # a successor cycle a -> b -> a: plan
    a = next(i for i in range(f.n_cells) if succ[i] >= 0 and succ[i] != g)
    b = succ[a]
    r = jc.check_field(dataclasses.replace(f, successor=f.successor.at[b].set(a)))
    assert not r["plan"]["ok"] and {a, b} <= set(r["plan"]["bad_cells"])
    assert r["exit_points"]["ok"] and r["exit_window"]["ok"] and r["inward"]["ok"]
    # exits flipped to the opposite side: the sampled checks see the field leave
    # through non-exit faces and walls, and the windows pointing inward
    r = jc.check_field(dataclasses.replace(
        f, exit_side=jnp.where(f.exit_side >= 0, 1 - f.exit_side, -1)))
    assert not r["exit_window"]["ok"] and r["exit_window"]["max_error"] > 1
    assert not r["inward"]["ok"] and r["inward"]["violations"] > 0


def test_transitions_follow_plan_windows_and_continuity(one_sphere, sphere_field,
                                                         sphere_rollout):
    """Every cell change is the planned exit, the columns beside the sphere are left
    through their window (z < 0: into the cell under the sphere, never the one above,
    even from starts high above the window), and the field from both cells agrees at
    the crossing (bisected to ~1e-6)."""
    f = sphere_field
    starts, r = sphere_rollout
    pos, cel = np.asarray(r.positions, float), np.asarray(r.cells)
    succ = f.info["successor"]
    ids = cells_by_sample(one_sphere)
    below, above = ids[(0.0, 0.0, -1.5)], ids[(0.0, 0.0, 1.5)]
    front, back = ids[(0.0, -1.5, 0.0)], ids[(0.0, 1.5, 0.0)]
    assert f.info["goal_cell"] == below
    assert succ[front] == below and succ[back] == below
    assert bool(f.has_window[front]) and bool(f.has_window[back])
    p0s, p1s, ca, cb = [], [], [], []
    for i in range(len(starts)):
        if cel[i, 0] in (front, back):
            assert not (cel[i] == above).any()
        for k in np.where(cel[i, 1:] != cel[i, :-1])[0]:
            a, b = cel[i, k], cel[i, k + 1]
            assert succ[a] == b
            if a in (front, back):
                assert b == below and pos[i, k + 1, 2] < 0
            p0s.append(pos[i, k])
            p1s.append(pos[i, k + 1])
            ca.append(a)
            cb.append(b)
    assert len(ca) >= 20
    p0, p1 = np.array(p0s), np.array(p1s)
    ca, cb = np.array(ca), np.array(cb)
    for _ in range(24):  # bisection on the chord
        m = 0.5 * (p0 + p1)
        cm = np.asarray(jf.locate(f, m))
        in_a = cm == ca
        p0 = np.where(in_a[:, None], m, p0)
        p1 = np.where(in_a[:, None], p1, m)
    # every crossing bisects cleanly: the chord passes from cell a straight into
    # cell b (48 crossings for these starts, none through a third cell)
    ok = (np.asarray(jf.locate(f, p0)) == ca) & (np.asarray(jf.locate(f, p1)) == cb)
    assert ok.all(), f"{(~ok).sum()} of {len(ok)} crossings did not bisect to a face of a and b"
    va = np.asarray(jf.evaluate(f, p0[ok], cells=ca[ok]))
    vb = np.asarray(jf.evaluate(f, p1[ok], cells=cb[ok]))
    np.testing.assert_allclose(va, vb, atol=1e-3)
    # one-sided values along the chord: the gap closes as the points approach the face
    u = (p1 - p0)[ok]
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    gap = {}
    for eps in (1e-2, 1e-4):
        wa = np.asarray(jf.evaluate(f, p0[ok] - eps * u, cells=ca[ok]))
        wb = np.asarray(jf.evaluate(f, p1[ok] + eps * u, cells=cb[ok]))
        gap[eps] = np.abs(wa - wb).max(axis=1)
    assert gap[1e-4].max() < 1e-3
    assert (gap[1e-4] <= gap[1e-2] + 1e-5).all()


@pytest.mark.slow
def test_jit_grad_finite(mixed_field, mixed):
    pts = free_points(mixed, 8, seed=6)
    cells = np.asarray(jf.locate(mixed_field, pts))
    from jaxfield.cad._field3 import vector_at3
    jac = jax.jit(jax.vmap(jax.jacfwd(lambda q, c: vector_at3(mixed_field, q, c)),
                           in_axes=(0, 0)))(jnp.asarray(pts, mixed_field.dtype),
                                            jnp.asarray(cells))
    assert np.isfinite(np.asarray(jac)).all()
