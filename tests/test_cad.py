"""jaxfield.cad: 2-D cylindrical algebraic decomposition and its smooth field (issue 9).

Hand-derived decompositions (tangency, vertical tangents, crossing curves), section
evaluation against sympy, the field's properties, windows, continuity across the
1-cells trajectories cross, convergence with collisions checked by the polynomial
signs (not by `locate`).
"""

import numpy as np
import pytest
import sympy

import jax
import jax.numpy as jnp

import jaxfield as jf
from helpers import collisions_sampled
from jaxfield import cad as jc

x, y = sympy.symbols("x y")
R = sympy.Rational
BOX = ((-3, 3), (-3, 3))


def disc(cx, cy, r):
    return (x - cx) ** 2 + (y - cy) ** 2 - r**2


# ---------------------------------------------------------------- maps -------

@pytest.fixture(scope="module")
def one_disc():
    return jc.decompose([disc(0, 0, 1)], BOX)


@pytest.fixture(scope="module")
def crossing():
    """Two crossing discs and an ellipse (vertical tangents, a crossing, windows)."""
    obs = [disc(R(-1, 2), 0, 1), disc(R(1, 2), 0, 1),
           ((x - 2) * 2) ** 2 + ((y - R(9, 5)) / R(4, 5)) ** 2 - 1]
    return jc.decompose(obs, BOX)


@pytest.fixture(scope="module")
def crossing_field(crossing):
    return jc.build_field(crossing, (2.7, -2.5))


@pytest.fixture(scope="module")
def crossing_rollout(crossing, crossing_field):
    rng = np.random.default_rng(0)
    p = rng.uniform(-2.98, 2.98, (2000, 2))
    starts = p[crossing.is_free(p)][:200]
    r = jf.rollout(crossing_field, starts, dt=0.02, steps=2400)  # every state saved
    return starts, r


def adjacency(cad):
    return sorted({(min(f.left, f.right), max(f.left, f.right)) for f in cad.faces})


# ------------------------------------------------------ decomposition --------

def test_one_disc_hand_derived(one_disc):
    cad = one_disc
    # projection: the discriminant 4(1 - x^2) has the vertical tangents x = -1, 1
    assert cad.critical == pytest.approx([-1.0, 1.0], abs=1e-15)
    assert [len(c.sections) - 2 for c in cad.cylinders] == [0, 2, 0]
    assert [c.sector_free for c in cad.cylinders] == [[True], [True, False, True], [True]]
    # fibres over the vertical tangents: one point (the tangency) splits the line
    for fb in cad.fibres[1:-1]:
        assert len(fb.points) == 3 and abs(fb.points[1]) < 1e-30 and fb.free == [True, True]
    assert cad.counts == {"critical_values": 2, "cells_2": 5, "free_2": 4, "cells_1": 6,
                          "free_1": 4, "cells_0": 2, "faces": 4}
    # left strip 0, below 1, above 2, right strip 3: 0-1, 0-2, 1-3, 2-3
    assert adjacency(cad) == [(0, 1), (0, 2), (1, 3), (2, 3)]
    # the left strip's right face is the whole fibre, made of two 1-cells (windows)
    assert cad.cells[0].right == (0, 2)
    assert sorted(f.index for f in cad.faces if f.left == 0) == [0, 1]


def test_tangent_discs_hand_derived():
    cad = jc.decompose([disc(-1, 0, 1), disc(1, 0, 1)], BOX)
    # discriminants: x = -2, 0 (twice), 2; the resultant 8x^2... has the double root 0
    assert cad.critical == pytest.approx([-2.0, 0.0, 2.0], abs=1e-15)
    mid = cad.fibres[2]
    assert len(mid.points) == 3 and abs(mid.points[1]) < 1e-20  # the tangency point
    assert mid.free == [True, True]
    assert cad.counts["free_2"] == 6 and cad.counts["faces"] == 6
    # strips 0, 5; below/above the left disc 1/2, the right disc 3/4
    assert adjacency(cad) == [(0, 1), (0, 2), (1, 3), (2, 4), (3, 5), (4, 5)]


def test_crossing_discs_hand_derived(crossing):
    cad = crossing
    # folds -1.5, -0.5, 0.5, 1.5 (discs), 1.5, 2.5 (ellipse); crossing x = 0
    assert cad.critical == pytest.approx([-1.5, -0.5, 0.0, 0.5, 1.5, 2.5], abs=1e-15)
    secs = [[(s.poly, s.branch) for s in c.sections[1:-1]] for c in cad.cylinders]
    assert secs[2] == [(0, 0), (1, 0), (1, 1), (0, 1)]  # left of the crossing
    assert secs[3] == [(1, 0), (0, 0), (0, 1), (1, 1)]  # the lower branches swapped
    fb = cad.fibres[3]  # over the crossing: two points +-sqrt(3)/2 (merged roots)
    assert [float(p) for p in fb.points[1:-1]] == pytest.approx([-3**0.5 / 2, 3**0.5 / 2])
    assert fb.free == [True, False, True]
    assert cad.counts["free_2"] == 12 and cad.counts["faces"] == 13
    # the ellipse's cylinder (1.5, 2.5) has 2 free cells, both next to the right strip
    right = cad.cylinders[-1].sector_cell[0]
    assert sorted(f.left for f in cad.faces if f.right == right) == \
        [c for c in cad.cylinders[-2].sector_cell if c >= 0]


def test_algebraic_sample_points(crossing):
    polys = crossing.polys
    for cyl in crossing.cylinders:
        for (sx, sy), free in zip(cyl.sector_sample, cyl.sector_free, strict=True):
            assert free == all(p.eval((sx, sy)) > 0 for p in polys)  # exact rationals
    for fc in crossing.faces:
        assert crossing.is_free(np.array([fc.point]))[0]


def test_coefficient_arrays_and_squarefree(one_disc):
    c = np.zeros((3, 3))
    c[0, 0], c[2, 0], c[0, 2] = -1, 1, 1
    cad = jc.decompose([c], BOX)
    assert cad.counts == one_disc.counts
    cube = jc.decompose([disc(0, 0, 1) ** 3], BOX)  # same set, squarefreed
    assert cube.counts == one_disc.counts


@pytest.mark.parametrize("obs, match", [
    ([sympy.sin(x) + y], "not a polynomial"),
    ([sympy.Integer(3)], "constant"),
    ([disc(0, 0, 1) ** 2 * disc(2, 0, R(1, 2))], "even multiplicity"),
    ([disc(2.5, 0, 1)], "reaches the right side"),
    ([y - x], "reaches"),  # a half-plane: unbounded
    ([x**2 + y**2], "empty interior"),  # a single point
    ([x**2 - 1], "does not depend on y"),
    ([disc(0, 0, 1), 2 * disc(0, 0, 1)], "share the factor"),
    ([disc(0, 0, 1) + sympy.Symbol("z")], "unknown symbols"),
])
def test_input_errors(obs, match):
    with pytest.raises(jc.CADInputError, match=match) as e:
        jc.decompose(obs, BOX)
    assert isinstance(e.value, jf.JaxfieldError) and isinstance(e.value, ValueError)


def test_box_and_goal_errors(one_disc):
    with pytest.raises(jc.CADInputError, match="empty or inverted"):
        jc.decompose([disc(0, 0, 1)], ((1, -1), (0, 1)))
    with pytest.raises(jc.CADGoalError, match="not in a free 2-cell"):
        jc.build_field(one_disc, (0.0, 0.0))  # inside the disc
    with pytest.raises(jc.CADGoalError, match="critical line"):
        jc.build_field(one_disc, (1.0, 2.0))  # on the vertical tangent's line
    with pytest.raises(jc.CADGoalError):
        jc.build_field(one_disc, (5.0, 0.0))


# ------------------------------------------------------------ sections -------

def test_section_and_implicit_derivative_against_sympy():
    """A cubic curve with vertical tangents (folds at the real roots of
    x^2 - x^3/4 - 3/2 in the box, one more branch outside it): section values against
    sympy's roots and the custom_jvp derivative against -p_x / p_y at the root."""
    q = y**2 + x**2 - x**3 / 4 - R(3, 2)
    with jax.enable_x64(True):
        cad = jc.decompose([q], BOX)
        f = jc.build_field(cad, (-2.5, -2.5))
        tab = f.tab
        checked = 0
        for k, cyl in enumerate(cad.cylinders):
            for j, s in enumerate(cyl.sections):
                if s.poly < 0:
                    continue
                row = int(f.cyl_sections[k, j])
                for t in (1e-3, 0.02, 0.3, 0.5, 0.7, 0.98, 0.999):
                    xv = cyl.a + t * (cyl.b - cyl.a)
                    roots = sorted(float(r) for r in sympy.Poly(q.subs(x, R(xv)), y).nroots(n=30)
                                   if abs(sympy.im(r)) < 1e-20 and -3 < sympy.re(r) < 3)
                    yv = float(jc.section_value(jnp.float64(xv), row, tab))
                    assert abs(yv - roots[s.branch]) < 1e-11
                    dy = float(jax.grad(jc.section_value)(jnp.float64(xv), row, tab))
                    px = float(sympy.diff(q, x).subs({x: xv, y: roots[s.branch]}))
                    py = float(sympy.diff(q, y).subs({x: xv, y: roots[s.branch]}))
                    assert abs(dy - (-px / py)) < 1e-7 * max(1, abs(px / py))
                    checked += 1
        assert checked >= 14


# ---------------------------------------------------------------- field ------

def test_locate_and_evaluate(crossing, crossing_field):
    f = crossing_field
    rng = np.random.default_rng(1)
    p = rng.uniform(-3, 3, (4000, 2))
    free = crossing.is_free(p)
    c = np.asarray(jf.locate(f, p))
    assert ((c >= 0) == free).all()
    exact = np.array([crossing.locate_exact(q) for q in p[:60]])
    np.testing.assert_array_equal(exact, c[:60])
    v = np.asarray(jf.evaluate(f, p))
    assert np.isnan(v[~free]).all() and np.isfinite(v[free]).all()
    far = np.linalg.norm(p - np.array([2.7, -2.5]), axis=1) > float(f.goal_radius)
    np.testing.assert_allclose(np.linalg.norm(v[free & far], axis=1), 1, atol=1e-5)
    # shapes: leading dimensions are kept
    assert jf.evaluate(f, p[:6].reshape(2, 3, 2)).shape == (2, 3, 2)
    assert jf.locate(f, p[:6].reshape(3, 2, 2)).shape == (3, 2)


def test_locate_quartic_uses_the_fits():
    """An obstacle of degree 4 in y (a rounded square): the sector count comes from
    the section fits, not the quadratic closed form; it agrees with the exact
    locator and the polynomial signs."""
    cad = jc.decompose([x**4 + y**4 - 1, disc(2, 2, R(1, 2))], BOX)
    f = jc.build_field(cad, (-2.5, -2.5))
    assert f.tab.coeffs.shape[2] == 5
    rng = np.random.default_rng(4)
    p = rng.uniform(-3, 3, (1000, 2))
    c = np.asarray(jf.locate(f, p))
    assert ((c >= 0) == cad.is_free(p)).all()
    np.testing.assert_array_equal([cad.locate_exact(q) for q in p[:40]], c[:40])


def test_faces_push_inward(crossing, crossing_field):
    """Near every curved bottom/top face (a section) the field points into the free
    space: grad p . V > 0 for the obstacle polynomial p that is zero there."""
    f = crossing_field
    cad = crossing
    cf = cad.coeff_arrays()
    xs, rows, offs, polys = [], [], [], []
    for cell in cad.cells:
        cyl = cad.cylinders[cell.k]
        for j, sgn in ((cell.lo, 1), (cell.hi, -1)):
            if cyl.sections[j].poly < 0:
                continue
            for t in np.linspace(0.1, 0.9, 9):
                xs.append(cyl.a + t * (cyl.b - cyl.a))
                rows.append(int(f.cyl_sections[cell.k, j]))
                offs.append(sgn * 2e-3)
                polys.append(cyl.sections[j].poly)
    ys = jax.jit(jax.vmap(jc.section_value, in_axes=(0, 0, None)))(
        jnp.asarray(xs, jnp.float32), jnp.asarray(rows), f.tab)
    pts = np.stack([xs, np.asarray(ys) + np.asarray(offs)], 1)
    pts = np.array(pts)
    v = np.asarray(jf.evaluate(f, pts))
    assert np.isfinite(v).all()
    for q, vi, k in zip(pts, v, polys, strict=True):
        c = cf[k]
        P = np.polynomial.polynomial
        gx = P.polyval2d(q[0], q[1], P.polyder(c, axis=0))
        gy = P.polyval2d(q[0], q[1], P.polyder(c, axis=1))
        assert gx * vi[0] + gy * vi[1] > 0


def test_exit_face_field(crossing, crossing_field):
    """On the inner part of each exit window the field is the outward face field."""
    f = crossing_field
    info = f.info
    for c in range(f.n_cells):
        e = info["exit_face"][c]
        if e < 0:
            continue
        fc = crossing.faces[e]
        t0, t1 = fc.y
        out = 1.0 if fc.left == c else -1.0
        ys = np.linspace(t0, t1, 9)[3:6]  # the inner part of the window
        xs = fc.point[0] - out * np.array([0.0, 1e-4])
        for xv in xs:
            q = np.stack([np.full_like(ys, xv), ys], 1)
            v = np.asarray(jf.evaluate(f, q, cells=np.full(len(ys), c)))
            np.testing.assert_allclose(v, np.tile([out, 0.0], (len(ys), 1)), atol=1e-4)


def test_check_field(crossing_field):
    r = jc.check_field(crossing_field, samples_per_face=4)  # batch sizes compiled above
    assert r["ok"], r
    assert r["plan"]["how"] == "exact" and r["inward"]["samples"] > 80
    # a broken field is caught: flip the exit sides (exits now point back inward)
    bad = jc.CADField(**{**crossing_field.__dict__,
                         "exit_side": jnp.where(crossing_field.exit_side >= 0,
                                                1 - crossing_field.exit_side, -1)})
    r = jc.check_field(bad, samples_per_face=4)
    assert not r["exit_window"]["ok"]


def test_convergence_no_collision(crossing, crossing_field, crossing_rollout):
    starts, r = crossing_rollout
    assert len(starts) == 200
    assert bool(np.all(r.reached))
    pos = np.asarray(r.positions, float)
    assert np.isfinite(pos).all()
    # every saved state and 4 points of every chord between consecutive ones, by
    # the polynomial signs (not by locate)
    c = collisions_sampled(crossing.is_free, pos, per_chord=4)
    assert not c, str(c)
    assert (np.asarray(r.cells) >= 0).all()


def test_transitions_follow_plan_and_field_is_continuous(crossing, crossing_field,
                                                         crossing_rollout):
    """Every 1-cell crossed by a trajectory is the planned exit, and the field is
    continuous across it: the values from both cells agree at the crossing and at
    points 1e-3 on either side."""
    f = crossing_field
    starts, r = crossing_rollout
    pos, cel = np.asarray(r.positions, float), np.asarray(r.cells)
    succ, exits = f.info["successor"], f.info["exit_face"]
    qs, ca, cb = [], [], []
    for i in range(len(starts)):
        for k in np.where(cel[i, 1:] != cel[i, :-1])[0]:
            a, b = cel[i, k], cel[i, k + 1]
            assert succ[a] == b
            fc = crossing.faces[exits[a]]
            p0, p1 = pos[i, k], pos[i, k + 1]
            t = (fc.point[0] - p0[0]) / (p1[0] - p0[0])
            q = p0 + t * (p1 - p0)
            assert fc.y[0] < q[1] < fc.y[1]  # through the exit 1-cell
            qs.append(q)
            ca.append(a)
            cb.append(b)
    qs = np.array(qs)
    assert len(qs) > 200
    va = np.asarray(jf.evaluate(f, qs, cells=ca))
    vb = np.asarray(jf.evaluate(f, qs, cells=cb))
    np.testing.assert_allclose(va, vb, atol=1e-5)
    side = np.array([1.0 if crossing.faces[exits[a]].left == a else -1.0 for a in ca])
    d = {}
    for eps in (1e-3, 1e-5):
        wa = np.asarray(jf.evaluate(f, qs - np.outer(side * eps, [1, 0]), cells=ca))
        wb = np.asarray(jf.evaluate(f, qs + np.outer(side * eps, [1, 0]), cells=cb))
        d[eps] = np.abs(wa - wb).max(axis=1)
    # a jump would stay O(1); here the gap closes (flat bump: V = face field + o(eps^k))
    assert d[1e-5].max() < 1e-4
    assert (d[1e-5] <= d[1e-3] + 1e-6).all()


def test_window_steers_through_window(crossing, crossing_field, crossing_rollout):
    """Goal at the lower right: the left strip (cell 0) exits through the lower half
    of its right face x = -1.5 (a proper part of the face: a window; the upper half
    borders the cell above the discs). Trajectories started anywhere in the strip,
    also high above the window, slide down and cross x = -1.5 below y = 0, never
    entering the cell above."""
    f = crossing_field
    above = crossing.cylinders[1].sector_cell[2]
    assert f.info["successor"][0] == crossing.cylinders[1].sector_cell[0]
    assert bool(f.has_window[0]) and above >= 0
    starts, r = crossing_rollout
    pos, cel = np.asarray(r.positions, float), np.asarray(r.cells)
    mine = np.where(cel[:, 0] == 0)[0]
    assert len(mine) >= 20 and (starts[mine, 1] > 1.0).sum() >= 5
    for i in mine:
        assert not (cel[i] == above).any()
        k = np.argmax(pos[i, :, 0] > -1.5)
        assert k > 0 and pos[i, k, 1] < 0 and pos[i, k - 1, 1] < 0
    # the window's distance d_n: on the upper half of the face the field points back in
    v = np.asarray(jf.evaluate(f, np.array([[-1.5 - 1e-5, 1.5]]), cells=[0]))[0]
    assert v[0] < -0.99


def test_rollout_errors(one_disc):
    f = jc.build_field(one_disc, (0.3, -2.4))
    s = np.array([[-2.0, 2.0], [2.5, 2.5]])
    with pytest.raises(jc.CADError, match="multiple"):
        jf.rollout(f, s, dt=0.05, steps=10, save_every=3)
    with pytest.raises(jc.CADError, match="dt must be positive"):
        jf.rollout(f, s, dt=0.0, steps=10)
    with pytest.raises(jc.CADError, match="integrator"):
        jf.rollout(f, s, dt=0.05, steps=10, integrator="leapfrog")
    with pytest.raises(jc.CADError, match="shape"):
        jf.evaluate(f, np.zeros((4, 3)))


@pytest.mark.slow
def test_rollout_options(one_disc):
    f = jc.build_field(one_disc, (0.3, -2.4))
    s = np.array([[-2.0, 2.0], [2.5, 2.5], [0.0, 0.0]])  # the last one is in the obstacle
    r = jf.rollout(f, s, dt=0.05, steps=400, save_every=4, summary_only=True)
    assert r.positions.shape == (3, 2, 2)
    assert list(np.asarray(r.reached)) == [True, True, False]
    assert int(r.cells[2, 0]) == -1
    r2 = jf.rollout(f, s, dt=0.05, steps=400, save_every=4, summary_only=True, chunk_size=2,
                    integrator="heun")
    assert list(np.asarray(r2.reached)) == [True, True, False]


@pytest.mark.slow
def test_gradients_finite(crossing, crossing_field):
    """jax.grad through evaluate (sections by the implicit function theorem) is finite
    at random free points, on exit faces and near the goal."""
    f = crossing_field
    rng = np.random.default_rng(2)
    p = rng.uniform(-3, 3, (400, 2))
    p = p[crossing.is_free(p)]
    fc = crossing.faces[f.info["exit_face"][0]]
    p = np.concatenate([p, [[fc.point[0], fc.point[1]], [2.7 + 1e-3, -2.5]]])
    g = jax.grad(lambda q: jnp.sum(jf.evaluate(f, q) * jnp.array([0.3, 0.7])))(
        jnp.asarray(p, jnp.float32))
    assert jnp.isfinite(g).all()


@pytest.mark.slow
def test_plot(one_disc, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    f = jc.build_field(one_disc, (0.3, -2.4))
    ax = jc.plot(one_disc, f, trajectories=np.zeros((1, 3, 2)))
    ax.figure.savefig(tmp_path / "cad.png")
    assert (tmp_path / "cad.png").stat().st_size > 10_000
