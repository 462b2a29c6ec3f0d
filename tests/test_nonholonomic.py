"""Tests of jaxfield.nonholonomic: brackets, flags, the car with n trailers, privileged
coordinates, nilpotent approximation, ball-box."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sympy

import exact_flag
from jaxfield import nonholonomic as nh

R = sympy.Rational

PI2 = math.pi / 2


def _close(a, b, tol=1e-10):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol)


# ------------------------------------------------------------------------------------
# brackets
# ------------------------------------------------------------------------------------


def _random_field(rng, n):
    """A random smooth field on R^n: A sin(B q + c) + D q^2."""
    A, B, D = rng.normal(size=(n, n)), rng.normal(size=(n, n)), rng.normal(size=(n, n)) * 0.3
    c = rng.normal(size=n)

    def X(q):
        return jnp.asarray(A) @ jnp.sin(jnp.asarray(B) @ q + jnp.asarray(c)) + jnp.asarray(D) @ q**2

    return X


@pytest.mark.parametrize("seed", [0, 1])
def test_bracket_identities(seed):
    rng = np.random.default_rng(seed)
    n = 3
    with jax.enable_x64(True):
        X, Y, Z = (_random_field(rng, n) for _ in range(3))
        q = jnp.asarray(rng.normal(size=n))
        br = nh.bracket
        _close(br(X, Y)(q), -br(Y, X)(q))  # antisymmetry
        jac = br(X, br(Y, Z))(q) + br(Y, br(Z, X))(q) + br(Z, br(X, Y))(q)
        _close(jac, np.zeros(n), 1e-9)  # Jacobi

        # product rule of §2.4: [fX, gY] = fg [X, Y] - g (Y.f) X + f (X.g) Y
        def f(q):
            return jnp.sin(q[0]) + q[1] * q[2]

        def g(q):
            return jnp.exp(0.3 * q[2]) - q[0] ** 2

        def fX(q):
            return f(q) * X(q)

        def gY(q):
            return g(q) * Y(q)

        def lie(V, h):
            return jax.jvp(h, (q,), (V(q),))[1]

        rhs = f(q) * g(q) * br(X, Y)(q) - g(q) * lie(Y, f) * X(q) + f(q) * lie(X, g) * Y(q)
        _close(br(fX, gY)(q), rhs)
        # sign convention: [X, Y] = DY.X - DX.Y
        _close(br(X, Y)(q), jax.jacfwd(Y)(q) @ X(q) - jax.jacfwd(X)(q) @ Y(q))


def test_brackets_agree_with_sympy():
    sp = pytest.importorskip("sympy")
    x, y, z = sp.symbols("x y z")
    v = sp.Matrix([x, y, z])
    Xs = sp.Matrix([sp.cos(z) * y, x**2 - z, sp.sin(x * y)])
    Ys = sp.Matrix([1 + x * z, sp.cos(y), y**3 - x])

    def sbr(A, B):
        return B.jacobian(v) * A - A.jacobian(v) * B

    def X(q):
        return jnp.stack([jnp.cos(q[2]) * q[1], q[0] ** 2 - q[2], jnp.sin(q[0] * q[1])])

    def Y(q):
        return jnp.stack([1 + q[0] * q[2], jnp.cos(q[1]), q[1] ** 3 - q[0]])

    sys = nh.ControlSystem([X, Y], 3)
    exprs = {0: Xs, 1: Ys}
    trees = list(nh.hall_basis(2, 4))
    for t in trees:
        if not isinstance(t, int):
            exprs[t] = sbr(exprs[t[0]], exprs[t[1]])
    pts = np.array([[0.3, -0.7, 1.1], [1.2, 0.4, -0.5]])
    vals = nh.bracket_values(sys, pts, trees)
    for b, p in enumerate(pts):
        sub = dict(zip((x, y, z), p))
        for k, t in enumerate(trees):
            ref = np.array(exprs[t].subs(sub).evalf(), dtype=float).ravel()
            _close(vals[b, k], ref, 1e-9)


def test_taylor_engine_matches_nested_jvp():
    rng = np.random.default_rng(3)
    for sys in [nh.car_with_trailers(2, r=[0.8, 1.4]), nh.car(wheelbase=0.7), nh.brockett()]:
        q = rng.uniform(-1.5, 1.5, size=(3, sys.dim))
        trees = nh.hall_basis(sys.m, 3)
        a = nh.bracket_values(sys, q, trees, method="taylor")
        b = nh.bracket_values(sys, q, trees, method="jvp")
        _close(a, b, 1e-10)
    # iterated (left-normed) bracket of Theorem 2.5's notation
    s = nh.car_with_trailers(2)
    q5 = rng.uniform(-1.5, 1.5, size=5)
    with jax.enable_x64(True):
        w = [1, 0, 1, 1]
        ref = nh.bracket_values(s, q5, [nh.left_normed(w)])[0]
        assert np.linalg.norm(ref) > 0.1
        _close(nh.iterated_bracket(s, w)(jnp.asarray(q5)), ref, 1e-10)


def test_hall_basis_sizes_follow_witt():
    def witt(m, k):
        mob = {1: 1, 2: -1, 3: -1, 4: 0, 5: -1, 6: 1, 7: -1, 8: 0}
        return sum(mob[d] * m ** (k // d) for d in range(1, k + 1) if k % d == 0) // k

    for m in (2, 3):
        H = nh.hall_basis(m, 6 if m == 2 else 4)
        lens = [nh.tree_length(t) for t in H]
        for k in range(1, max(lens) + 1):
            assert lens.count(k) == witt(m, k)


# ------------------------------------------------------------------------------------
# the examples of §1
# ------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", [1, 2, 3])
def test_r2_example(k):
    s = nh.r2_example(k)
    assert nh.growth_vector(s, [0.0, 0.4]) == (1,) * k + (2,)
    assert nh.degree_of_nonholonomy(s, [0.0, 0.4]) == k + 1
    assert nh.growth_vector(s, [0.5, 0.4]) == (2,)
    assert not nh.is_regular(s, [0.0, 0.4])
    assert nh.is_regular(s, [0.5, 0.4])


def test_r3_example_privileged_coordinates():
    s = nh.r3_example()
    p = np.zeros(3)
    assert nh.growth_vector(s, p) == (2, 2, 3)
    assert nh.weights(s, p) == (1, 1, 3)
    pc = nh.privileged_coordinates(s, p)
    R = pc.ring
    expect = np.zeros((3, R.size(pc.degree)))
    expect[0, R.index[(1, 0, 0)]] = 1
    expect[1, R.index[(0, 1, 0)]] = 1
    expect[2, R.index[(0, 0, 1)]] = 1  # z3 = z - y^2 / 2
    expect[2, R.index[(0, 2, 0)]] = -0.5
    _close(pc.coeffs, expect, 1e-12)
    orders = [nh.nonholonomic_order(s, p, c, 4)[0] for c in pc.coeffs]
    assert orders == [1, 1, 3]
    # the adapted coordinate z itself has order 2 < w_3 = 3 (the text's counter-example)
    zc = np.zeros(R.size(pc.degree))
    zc[R.index[(0, 0, 1)]] = 1
    assert nh.nonholonomic_order(s, p, zc, 4)[0] == 2
    na = nh.nilpotent_approximation(s, p)
    assert na.info["terms"][1][2] == [(1.0, (2, 0, 0))]  # X2^ = d/dy + x^2 d/dz
    assert nh.growth_vector(na, p) == (2, 2, 3)


def test_brockett_unicycle_chained():
    assert nh.growth_vector(nh.brockett(), [0.3, -1.0, 2.0]) == (2, 3)
    assert nh.growth_vector(nh.unicycle(), [0.3, -1.0, 2.0]) == (2, 3)
    assert nh.growth_vector(nh.car(), [0.3, -1.0, 2.0]) == (2, 3)
    assert nh.growth_vector(nh.car(wheelbase=1.0), [0.3, -1.0, 2.0, 0.2]) == (2, 3, 4)
    for n in (3, 5, 6):
        q = np.linspace(-1, 1, n)
        assert nh.growth_vector(nh.chained_form(n), q) == tuple(range(2, n + 1))
        assert nh.is_regular(nh.chained_form(n), q)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_polynomial_example_plane(d):
    s = nh.polynomial_example_plane(d)
    r = nh.degree_of_nonholonomy(s, [0.0, 0.0])
    assert r == d * d + 2 * d + 1  # stated in §3.4
    assert r <= 6 * d * d - 2 * d + 2  # Theorem 3.4


@pytest.mark.parametrize("n,d", [(2, 2), (2, 4), (3, 2)])
def test_polynomial_example_chain(n, d):
    s = nh.polynomial_example_chain(n, d)
    r = nh.degree_of_nonholonomy(s, np.zeros(n))
    assert r == sum(d**k for k in range(n))
    assert r >= d ** (n - 1)


def _planar_system(C):
    """Two polynomial fields on R^2, `C[k, i, a, b]` the coefficient of x^a y^b in
    component i of field k (JAX functions)."""
    d = C.shape[2] - 1

    def mk(Ci):
        def V(q):
            comps = []
            for c in Ci:
                acc = 0.0 * q[0]
                for a in range(d + 1):
                    for b in range(d + 1 - a):
                        if c[a, b]:
                            acc = acc + c[a, b] * q[0] ** a * q[1] ** b
                comps.append(acc)
            return jnp.stack(comps)
        return V

    return nh.ControlSystem([mk(C[0]), mk(C[1])], 2)


def _degenerate_planar(rng, d):
    """Random integer fields of degree d with V1(0) = (1, 0) and V2(0) parallel to
    it, so that brackets are needed at 0 (the degree of nonholonomy is >= 2)."""
    C = rng.integers(-2, 3, size=(2, 2, d + 1, d + 1))
    C[:, :, np.add.outer(np.arange(d + 1), np.arange(d + 1)) > d] = 0  # degree <= d
    C[0, :, 0, 0] = [1, 0]
    C[1, :, 0, 0] = [rng.integers(-2, 3), 0]
    return C


def test_theorem_3_4_bound_on_random_planar_systems():
    """Theorem 3.4 for d = 1: the degree of nonholonomy at 0 is <= 6 d^2 - 2 d + 2 = 6.
    Brackets are computed to length 12, twice the bound, so a flag that found a
    longer one would fail here; each growth vector equals the exact one (sympy,
    rational arithmetic). (For d = 2 the bound is 22, beyond the 20,000 Hall
    brackets the flag computes: see the next test.)"""
    rng = np.random.default_rng(5)
    bound = 6 * 1 - 2 + 2
    seen = set()
    for _ in range(6):
        C = _degenerate_planar(rng, 1)
        f = nh.flag(_planar_system(C.astype(float)), [0.0, 0.0], max_length=2 * bound)
        assert f.full and len(f.growth) <= bound, f.describe()
        assert f.growth == exact_flag.plane_system(C).growth([0, 0], max_length=2 * bound)
        seen.add(len(f.growth))
    assert max(seen) >= 3  # not only the trivial degrees


def test_flag_equals_exact_growth_on_random_planar_systems():
    """The numeric flag against the exact one (sympy brackets, rational arithmetic)
    for random degenerate polynomial fields of degree 2, brackets to length 12."""
    rng = np.random.default_rng(5)
    for _ in range(4):
        C = _degenerate_planar(rng, 2)
        exact = exact_flag.plane_system(C).growth([0, 0], max_length=12)
        assert exact[0] == 1  # V1(0) = (1, 0), V2(0) parallel: one direction at length 1
        f = nh.flag(_planar_system(C.astype(float)), [0.0, 0.0], max_length=12)
        assert f.growth == exact, (C.tolist(), f.describe())


# ------------------------------------------------------------------------------------
# the car with n trailers (§2)
# ------------------------------------------------------------------------------------


def _config(deltas, theta0=0.1, x=0.3, y=-0.2):
    q = [x, y, theta0]
    for dlt in deltas:
        q.append(q[-1] + dlt)
    return np.array(q)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_trailers_regular_points(n):
    rng = np.random.default_rng(10 + n)
    s = nh.car_with_trailers(n)
    for _ in range(3):
        q = rng.uniform(-3, 3, size=n + 3)
        assert not nh.trailer_singular(q)
        f = nh.flag(s, q)
        assert f.full  # Theorem 2.1
        assert len(f.growth) == n + 2  # Theorem 2.3
        assert f.growth == tuple(range(2, n + 4))
        assert f.weights == (1, 1) + tuple(range(2, n + 3))  # Theorem 2.3, (23)
        assert nh.is_regular(s, q)  # Theorem 2.2


@pytest.mark.parametrize("n", [1, 2, 3])
def test_trailers_all_perpendicular_fibonacci(n):
    s = nh.car_with_trailers(n)
    for signs in ([0] + [1] * (n - 1), [0.4] + [-1] * (n - 1), [1.0] + [1, -1][: n - 1]):
        q = nh.all_perpendicular(n, theta0=0.2, signs=signs)
        r = nh.degree_of_nonholonomy(s, q)
        assert r == nh.fibonacci(n + 3)  # Theorem 2.4: the maximum F_{n+3}
        assert nh.beta_sequence(s, q) == nh.jean_beta(q)
    # and it is a maximum: strictly below elsewhere (random points, n >= 2)
    if n >= 2:
        rng = np.random.default_rng(n)
        q = rng.uniform(-3, 3, size=n + 3)
        assert nh.degree_of_nonholonomy(s, q) < nh.fibonacci(n + 3)


def test_trailers_singular_locus():
    s = nh.car_with_trailers(3)
    cases = [
        ((0.4, 0.7, 1.1), False),
        ((PI2, 0.7, 1.1), False),  # theta_1 - theta_0 = pi/2 is not singular (k >= 2)
        ((0.4, PI2, 1.1), True),
        ((0.4, 0.7, -PI2), True),
        ((0.4, -PI2, PI2), True),
    ]
    for deltas, singular in cases:
        q = _config(deltas)
        assert nh.trailer_singular(q) == singular
        assert nh.is_regular(s, q) == (not singular)


# exact (cos, sin) of relative angles: generic ones from Pythagorean triples, and
# the special values of Theorem 2.5 (a_1 = pi/2, a_2 = pi/4)
G1, G2 = (R(5, 13), R(12, 13)), (R(8, 17), R(15, 17))
P2, M2 = (0, 1), (0, -1)
S2 = sympy.sqrt(2) / 2
P4, M4, P4_PI = (S2, S2), (S2, -S2), (-S2, -S2)  # pi/4, -pi/4, pi/4 - pi
THETA0 = (R(3, 5), R(4, 5))
K2 = sympy.QQ.algebraic_field(sympy.sqrt(2))

# the default suite runs one point per reading the text needed (rule 1's second
# term, rule 2 with both signs, d_n modulo pi); the others are slow (in the CI
# subset, CI_SLOW in conftest.py)
SLOW = pytest.mark.slow
STRATA_3 = [
    pytest.param((G1, G2, P2), id="rule1"),
    # generic on theta_2 - theta_1 = pi/2: (1, 2, 3, 4, 6)
    pytest.param((G1, P2, G2), id="generic-on-pi_2", marks=SLOW),
    pytest.param((G1, P2, P4), id="rule2"),  # p = 1: (1, 2, 3, 4, 7)
    pytest.param((G1, M2, M4), id="rule2-minus"),  # e = -1
    pytest.param((G1, P2, M4), id="wrong-sign-rule3", marks=SLOW),
    pytest.param((G1, P2, P4_PI), id="d_n-modulo-pi"),
    pytest.param((G1, P2, M2), id="pi_2,-pi_2", marks=SLOW),
    pytest.param((P2, P2, P2), id="all-perpendicular", marks=SLOW),  # F_6 = 8 (Theorem 2.4)
]


@pytest.mark.parametrize("rel", STRATA_3)
def test_trailers_strata_against_exact_brackets(rel):
    """On the strata where the garbled Theorem 2.5 had to be read, the numeric flag
    and the reading (`jean_beta`) both equal the exact beta sequence: sympy brackets
    of the car with 3 trailers in cos/sin generators, ranks over QQ(sqrt 2) at
    points whose cosines and sines are exact."""
    vals, q = exact_flag.trailer_point(THETA0, rel)
    exact = exact_flag.weights_of(exact_flag.car_with_trailers(3).growth(vals, K2))
    assert nh.beta_sequence(nh.car_with_trailers(3), q) == exact
    assert nh.jean_beta(q) == exact


def test_trailers_random_strata_against_exact_brackets():
    """Random exact points of the car with 2 and 3 trailers, relative angles from
    Pythagorean triples with random signs, about half of them forced to +-pi/2: the
    numeric flag equals the exact beta sequence."""
    rng = np.random.default_rng(7)
    triples = [(3, 4, 5), (5, 12, 13), (8, 15, 17), (7, 24, 25), (20, 21, 29)]
    for n in (2, 3):
        for _ in range(3):
            rel = []
            for _k in range(n):
                if rng.random() < 0.5:
                    rel.append((0, int(rng.choice([1, -1]))))
                else:
                    a, b, c = triples[rng.integers(len(triples))]
                    sa, sb = rng.choice([1, -1], size=2)
                    rel.append((R(int(sa) * a, c), R(int(sb) * b, c)))
            vals, q = exact_flag.trailer_point(THETA0, rel)
            exact = exact_flag.weights_of(exact_flag.car_with_trailers(n).growth(vals))
            assert nh.beta_sequence(nh.car_with_trailers(n), q) == exact, rel


def test_trailers_stratum_sequences_of_section_2_7():
    # (beta_2..beta_{n+3}) on theta_2 - theta_1 = pi/2 and on (pi/2, a_2), n = 3
    s = nh.car_with_trailers(3)
    assert nh.beta_sequence(s, _config((0.4, PI2, 0.9)))[1:] == (1, 2, 3, 4, 6)
    a = nh.jean_angles(2)
    assert a[1] == pytest.approx(math.pi / 4)
    assert nh.beta_sequence(s, _config((0.4, PI2, a[1])))[1:] == (1, 2, 3, 4, 7)
    s2 = nh.car_with_trailers(2)
    assert nh.beta_sequence(s2, _config((0.4, PI2)))[1:] == (1, 2, 3, 5)
    assert nh.beta_sequence(s2, _config((0.4, 0.3)))[1:] == (1, 2, 3, 4)


def test_well_controllable_basis():
    rng = np.random.default_rng(2)
    for n, r in [(1, [0.6]), (2, [0.7, 1.3])]:
        s = nh.car_with_trailers(n, r=r)
        B = nh.well_controllable_basis(s)
        assert len(B) == n + 3
        with jax.enable_x64(True):
            for _ in range(2):
                q = jnp.asarray(rng.uniform(-3, 3, size=n + 3))
                M = np.stack([np.asarray(b(q)) for b in B], axis=1)
                assert abs(abs(np.linalg.det(M)) - 1.0) < 1e-10
                th0 = float(q[2])
                _close(M[:, n + 1], [math.cos(th0), math.sin(th0)] + [0] * (n + 1))
                _close(M[:, n + 2], [-math.sin(th0), math.cos(th0)] + [0] * (n + 1))


def test_flag_reports_margins():
    s = nh.car_with_trailers(2)
    f = nh.flag(s, _config((0.3, PI2)))
    assert f.growth == (2, 3, 4, 4, 5)
    assert min(f.kept_min) > 1e3 * f.tol > 1e3 * max(f.dropped_max)
    assert len(f.basis) == 5
    assert [nh.tree_length(t) for t in f.basis] == list(f.weights)


# ------------------------------------------------------------------------------------
# privileged coordinates, nilpotent approximation, ball-box, maps
# ------------------------------------------------------------------------------------


@pytest.mark.parametrize("deltas", [(0.9,), (0.6, 0.4), (0.6, PI2)])
def test_privileged_orders_equal_weights(deltas):
    n = len(deltas)
    s = nh.car_with_trailers(n)
    p = _config(deltas)
    pc = nh.privileged_coordinates(s, p)
    orders = [nh.nonholonomic_order(s, p, c, pc.degree + 1)[0] for c in pc.coeffs]
    assert tuple(orders) == pc.weights  # Proposition 1.4 / Theorem 1.5
    na = nh.nilpotent_approximation(s, p, coords=pc)
    z0 = np.zeros(s.dim)
    assert nh.growth_vector(na, z0) == nh.growth_vector(s, p)
    # homogeneous of degree -1 under the dilations z -> lambda^w z
    w = np.array(pc.weights, dtype=float)
    z = np.random.default_rng(0).normal(size=s.dim)
    lam = 1.7
    with jax.enable_x64(True):
        for F in na.fields:
            lhs = np.asarray(F(jnp.asarray(lam**w * z)))
            rhs = lam ** (w - 1) * np.asarray(F(jnp.asarray(z)))
            _close(lhs, rhs, 1e-9)


@pytest.mark.parametrize("model", ["unicycle", "trailer1"])
def test_ball_box_exponents(model):
    if model == "unicycle":
        s, q = nh.unicycle(), np.array([0.3, -0.2, 0.7])
    else:
        s, q = nh.car_with_trailers(1), np.array([0.1, 0.2, 0.3, 0.9])
    bb = nh.reachable_box(s, q, samples=1500, kind="bang-bang")
    assert np.all(np.abs(bb.exponents - np.array(bb.weights)) < 0.15)


def test_growth_map_singular_lines():
    s = nh.car_with_trailers(2)
    g = np.linspace(-math.pi, math.pi, 21)[:-1]  # contains -pi/2 and pi/2
    A, B = np.meshgrid(g, g, indexing="ij")
    Q = np.zeros((A.size, 5))
    Q[:, 2] = 0.3
    Q[:, 3] = Q[:, 2] + A.ravel()
    Q[:, 4] = Q[:, 3] + B.ravel()
    D = nh.degree_map(s, Q, 5)
    sing = np.isclose(np.abs(B.ravel()), PI2)
    assert np.all(D[sing] == 5) and np.all(D[~sing] == 4)
