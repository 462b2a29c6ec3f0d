"""Privileged coordinates (Theorem 1.5), orders (Proposition 1.4) and the nilpotent
approximation (§1.8). Host side (numpy float64 polynomials); not jitted.

Polynomials here are coefficient vectors over `ring(n, K)` (all n coordinates,
graded monomial order) in the displacement `u = x - p`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ._brackets import TaylorBrackets, tree_length, tree_str
from ._flag import DEFAULT_RTOL, flag
from ._system import ControlSystem
from ._taylor import ring

__all__ = [
    "PrivilegedCoordinates",
    "privileged_coordinates",
    "nonholonomic_order",
    "nilpotent_approximation",
]


def _apply_field(R, Y, f, K):
    """(Y f) = sum_j Y_j d_j f, to degree K; Y (n, M), f (M,)."""
    out = np.zeros(R.size(K))
    for j in range(R.m):
        out += R.mul(Y[j], np.pad(R.deriv(f, j, K), (0, len(Y[j]) - R.size(K))), K)
    return out


def _monomial_str(e, names):
    parts = []
    for nm, k in zip(names, e):
        if k == 1:
            parts.append(nm)
        elif k > 1:
            parts.append(f"{nm}^{k}")
    return "*".join(parts) if parts else "1"


def _poly_str(c, R, names, tol=1e-12):
    terms = []
    for i in np.flatnonzero(np.abs(c) > tol):
        terms.append(f"{c[i]:+.6g}*{_monomial_str(R.exps[i], names)}")
    return " ".join(terms) if terms else "0"


@dataclass(frozen=True)
class PrivilegedCoordinates:
    """Privileged coordinates z_1..z_n at p (Theorem 1.5), as polynomials in u = x - p.

    Attributes:
        p: the centre.
        weights: w_1 <= ... <= w_n.
        frame: the adapted frame Y_1..Y_n (bracket trees; `Y_j` has length w_j), each
            scaled to unit norm at p with its largest component positive.
        A: the linear coordinates y = A u, dual to the frame (`A @ Y(p) = I`).
        coeffs: `(n, M)` coefficients of z_j over `ring(n, max weight)`.
    """

    p: np.ndarray
    weights: tuple
    frame: tuple
    A: np.ndarray
    coeffs: np.ndarray
    degree: int

    @property
    def ring(self):
        return ring(len(self.p), self.degree)

    def __call__(self, x):
        """z(x) for points `x` `(..., n)` (numpy or jax arrays; jnp is used)."""
        x = jnp.asarray(x)
        u = x - jnp.asarray(self.p, dtype=x.dtype)
        E = jnp.asarray(self.ring.exps)
        mon = jnp.prod(u[..., None, :] ** E, axis=-1)  # (..., M)
        return mon @ jnp.asarray(self.coeffs.T, dtype=x.dtype)

    def formulas(self, names=None) -> list:
        """Human-readable z_j as polynomials in the displacements `u_k = x_k - p_k`."""
        names = names or [f"u{k + 1}" for k in range(len(self.p))]
        return [_poly_str(c, self.ring, names) for c in self.coeffs]


def _frame_polys(sys, p, trees, K):
    """Taylor polynomials of the frame fields in all n variables, each valid to degree
    >= K."""
    Lmax = max(tree_length(t) for t in trees)
    tb = TaylorBrackets(sys, p[None], Lmax + K, active=np.arange(sys.dim))
    return tb, [tb.poly(t)[0] for t in trees]


def privileged_coordinates(sys: ControlSystem, p, max_length: int | None = None,
                           rtol: float = DEFAULT_RTOL) -> PrivilegedCoordinates:
    """Privileged coordinates at p by the algorithm of Theorem 1.5.

    1. An adapted frame Y_1..Y_n of right-normed brackets (15), from [`flag`][].
    2. Linear coordinates y = A (x - p) with dy_1..dy_n dual to Y_1(p)..Y_n(p).
    3. The polynomial correction (16), degree by degree:
       z_q = y_q - h_2 - ... - h_{w_q - 1}, with
       h_k = sum_{|a| = k, w(a) < w_q} (Y_1^{a_1} ... Y_{q-1}^{a_{q-1}} (y_q - h_2 - ... - h_{k-1}))(p)
             * y_1^{a_1} ... y_{q-1}^{a_{q-1}} / a!
       (nonholonomic derivatives applied right to left; Lemma 1.6 is what each step
       enforces). The OCR of (16) is garbled; the one-shot reading
       "y_q - sum_a (Y^a y_q)(p) z^a / a!" gives the right orders up to weight 3 only
       (it fails on the car with 2 trailers, weight 4), and this degree-by-degree form
       (Bellaiche; Jean) passes the check of Proposition 1.4 in the tests.
    Each z_q is a polynomial of degree <= w_q - 1 (or linear) in x - p.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1)
    n = sys.dim
    f = flag(sys, p, max_length, rtol)
    if not f.full:
        raise ValueError(f"privileged coordinates need Chow's condition at p; growth {f.growth}")
    w = f.weights
    r = max(w)
    trees = f.basis
    # frame fields to degree r - 2 (enough for derivatives of order <= r - 1 at p)
    Kf = max(r - 2, 0)
    _, Y = _frame_polys(sys, p, trees, Kf)
    Y0 = np.stack([y[:, 0] for y in Y], axis=1)  # (n, n) columns Y_j(p)
    scale = np.linalg.norm(Y0, axis=0)
    sign = np.sign(Y0[np.argmax(np.abs(Y0), axis=0), np.arange(n)])
    fac = 1.0 / (scale * sign)
    Y = [y * fac[j] for j, y in enumerate(Y)]
    Y0 = Y0 * fac
    A = np.linalg.inv(Y0)
    R = ring(n, r)
    M = R.size(r)
    Yr = [np.pad(y, ((0, 0), (0, max(0, M - y.shape[1]))))[:, :M] for y in Y]
    ylin = []
    for qi in range(n):
        yq = np.zeros(M)
        yq[1:1 + n] = A[qi]
        ylin.append(yq)
    z = []
    for qi in range(n):
        wq = w[qi]
        idx = [k for k in range(qi) if w[k] < wq]
        f = ylin[qi].copy()
        alphas = [a for a in _multi_indices([w[k] for k in idx], wq - 1) if sum(a) >= 2]
        # h_k, k = 2 .. w_q - 1: the degree-k correction, from the function corrected so far
        for k in range(2, wq):
            h = np.zeros(M)
            for a in alphas:
                if sum(a) != k:
                    continue
                coef = _derivative_at_p(R, Yr, idx, a, f, M) / np.prod(
                    [math.factorial(ak) for ak in a])
                if coef == 0.0:
                    continue
                mon = np.zeros(M)
                mon[0] = 1.0
                for kk, ak in zip(idx, a):
                    for _ in range(ak):
                        mon = R.mul(mon, ylin[kk])
                h += coef * mon
            f = f - h
        z.append(f)
    return PrivilegedCoordinates(p=p, weights=w, frame=trees, A=A, coeffs=np.stack(z), degree=r)


def _derivative_at_p(R, Yr, idx, a, f, M):
    """(Y_{idx_1}^{a_1} ... Y_{idx_k}^{a_k} f)(p), the rightmost factor applied first."""
    ops = []
    for k, ak in zip(idx, a):
        ops += [k] * ak
    g, deg = f, len(ops)
    for t, k in enumerate(reversed(ops)):
        g = _apply_field(R, Yr[k], np.pad(g, (0, M - len(g))), deg - t - 1)
    return g[0]


def _multi_indices(ws, max_w):
    """All a in N^len(ws) with sum a_k ws_k <= max_w."""
    if not ws:
        yield ()
        return
    for a0 in range(max_w // ws[0] + 1):
        for rest in _multi_indices(ws[1:], max_w - a0 * ws[0]):
            yield (a0,) + rest


def nonholonomic_order(sys: ControlSystem, p, f_coeffs, K: int, rtol: float = 1e-9):
    """Order at p of the polynomial f (coefficients over `ring(n, K)` in u = x - p)
    (Proposition 1.4): the smallest s such that some X_{i1} ... X_{is} f (p) != 0.

    Returns `(s, largest |derivative| of order < s, largest of order s)`; s = K + 1
    when all derivatives of order <= K vanish. "Non-zero" is relative to `rtol` times
    the largest coefficient of f.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1)
    n = sys.dim
    R = ring(n, K)
    M = R.size(K)
    tb = TaylorBrackets(sys, p[None], K, active=np.arange(n))
    X = [np.pad(tb.poly(i)[0], ((0, 0), (0, 0)))[:, :M] for i in range(sys.m)]
    X = [np.pad(x, ((0, 0), (0, M - x.shape[1]))) for x in X]
    f = np.asarray(f_coeffs, dtype=np.float64)[:M]
    tol = rtol * max(np.abs(f).max(), 1e-300)
    level = [f]
    below = abs(f[0])
    if abs(f[0]) > tol:
        return 0, 0.0, abs(f[0])
    for s in range(1, K + 1):
        new = []
        for g in level:
            for i in range(sys.m):
                new.append(_apply_field(R, X[i], np.pad(g, (0, M - len(g))), K - s))
        level = new
        mx = max(abs(g[0]) for g in level)
        if mx > tol:
            return s, below, mx
        below = max(below, mx)
    return K + 1, below, 0.0


def _compose(R_in, c, subs, R_out, K):
    """c (over R_in, in variables u) evaluated at u = subs (list of polys over R_out with
    no constant term), to degree K."""
    M = R_out.size(K)
    out = np.zeros(M)
    cache = {0: np.eye(1, M)[0]}
    nz = np.flatnonzero(c)
    for i in sorted(nz, key=lambda i: R_in.degree[i]):
        if R_in.degree[i] > K:
            continue
        out += c[i] * _mono(R_in, i, subs, R_out, K, cache)
    return out


def _mono(R_in, i, subs, R_out, K, cache):
    if i in cache:
        return cache[i]
    e = R_in.exps[i].copy()
    j = int(np.flatnonzero(e)[0])
    e[j] -= 1
    prev = _mono(R_in, R_in.index[tuple(e)], subs, R_out, K, cache)
    v = R_out.mul(prev, subs[j][:R_out.size(K)], K)
    cache[i] = v
    return v


def nilpotent_approximation(sys: ControlSystem, p, max_length: int | None = None,
                            rtol: float = DEFAULT_RTOL, coords: PrivilegedCoordinates | None = None):
    """The nilpotent homogeneous approximation at p (§1.8) as a new [`ControlSystem`][] in
    the privileged coordinates z (centred at 0).

    Writing X_i = sum_j f_ij(z) d/dz_j in privileged coordinates, X^_i keeps from f_ij
    only its weighted-homogeneous part of degree w_j - 1 (weights w of z). The result's
    `info` holds the coefficient table (`"terms"`: for each i, j a list of
    (coefficient, exponent tuple)) and the weights.
    """
    pc = coords or privileged_coordinates(sys, p, max_length, rtol)
    n = sys.dim
    w = np.array(pc.weights)
    r = int(w.max())
    K = max(r - 1, 0)
    Rz = ring(n, max(r, 1))
    # x - p as a polynomial in z: u = A^{-1} (z - N(u)), iterated (each pass fixes a degree)
    Ainv = np.linalg.inv(pc.A)
    N = pc.coeffs.copy()
    N[:, : 1 + n] = 0.0  # nonlinear part of z(u)
    lin = np.zeros((n, Rz.size(r)))
    lin[:, 1:1 + n] = np.eye(n)  # z_j as polynomials in z
    u = [Ainv[k] @ lin for k in range(n)]
    for _ in range(r):
        Nu = np.stack([_compose(pc.ring, N[j], u, Rz, r) for j in range(n)])
        u = [Ainv[k] @ (lin[:, :Nu.shape[1]] - Nu) for k in range(n)]
    # X_i z_j as polynomials in u, then in z; keep the weighted-homogeneous part
    tb = TaylorBrackets(sys, pc.p[None], r + 1, active=np.arange(n))
    Ru = pc.ring
    terms = []
    for i in range(sys.m):
        Xi = tb.poly(i)[0]
        Mi = Ru.size(r)
        Xi = np.pad(Xi, ((0, 0), (0, max(0, Mi - Xi.shape[1]))))[:, :Mi]
        row = []
        for j in range(n):
            g = _apply_field(Ru, Xi, pc.coeffs[j], K)
            gz = _compose(Ru, g, u, Rz, K)
            wdeg = Rz.exps[: len(gz)] @ w
            keep = (np.abs(gz) > 1e-12 * max(1.0, np.abs(gz).max())) & (wdeg == w[j] - 1)
            row.append([(float(gz[k]), tuple(int(e) for e in Rz.exps[k]))
                        for k in np.flatnonzero(keep)])
        terms.append(row)

    def make_field(row):
        def F(z):
            comps = []
            for tlist in row:
                acc = 0.0 * z[0]
                for c, e in tlist:
                    mon = 1.0 + 0.0 * z[0]
                    for k, ek in enumerate(e):
                        if ek:
                            mon = mon * z[k] ** ek
                    acc = acc + c * mon
                comps.append(acc)
            return jnp.stack(comps)
        return F

    return ControlSystem(tuple(make_field(row) for row in terms), n,
                         names=tuple(f"{nm}^" for nm in sys.names),
                         coordinates=tuple(f"z{j + 1}" for j in range(n)),
                         info={"model": "nilpotent_approximation", "of": dict(sys.info),
                               "weights": tuple(int(x) for x in w), "terms": terms,
                               "frame": tuple(tree_str(t, sys.names) for t in pc.frame)})
