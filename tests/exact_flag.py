"""An exact flag L^1(q) ⊂ L^2(q) ⊂ ... for polynomial and trigonometric vector
fields (sympy, rational arithmetic), independent of `jaxfield.nonholonomic`.

The fields are vectors of polynomials in a sympy `ring` over QQ; each coordinate
of the configuration acts on that ring by a derivation (`d/dx` on a polynomial
in x; on cos/sin generators `c, s` of an angle, `d/dtheta = -s d/dc + c d/ds`, the
ring then reduced modulo `c^2 + s^2 = 1`). Brackets `[X, Y] = DY.X - DX.Y` are
computed as polynomials, and for each length s only a basis of the rational span
of the right-normed brackets of that length is kept (they span L^s, and the
bracket is bilinear: the span of the brackets of length s + 1 is the span of
`[X_i, B]` over that basis). `dim L^s(q)` is the exact rank of the values at q
over the field of the point's coordinates (QQ, or QQ(sqrt 2) for angles such as
pi / 4), computed by sympy's `DomainMatrix`.

Used by `test_nonholonomic.py` to judge the numeric flag (float64 Taylor
brackets and a singular-value threshold) where the text is garbled or the
numeric rank decision could be wrong.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import sympy as sp
from sympy.polys.domains import QQ
from sympy.polys.matrices import DomainMatrix
from sympy.polys.matrices.sdm import SDM
from sympy.polys.rings import ring

__all__ = ["ExactLie", "car_with_trailers", "plane_system", "trailer_point", "weights_of"]


class ExactLie:
    """Vector fields `fields` (tuples of ring elements, one per coordinate) with
    `derivations[k](p)`: the derivative of p along coordinate k (None: p does not
    depend on it), and `reduce(p)`: the normal form of p in the ring."""

    def __init__(self, R, fields, derivations, reduce=None):
        self.R = R
        self.fields = [tuple(F) for F in fields]
        self.dim = len(self.fields[0])
        self.derivations = derivations
        self.reduce = reduce or (lambda p: p)
        self._levels = [self._basis(self.fields)]

    def bracket(self, X, Y):
        out = []
        for k in range(self.dim):
            acc = self.R.zero
            for i, D in enumerate(self.derivations):
                if D is None:
                    continue
                if X[i]:
                    acc += X[i] * D(Y[k])
                if Y[i]:
                    acc -= Y[i] * D(X[k])
            out.append(self.reduce(acc) if acc else acc)
        return tuple(out)

    def _basis(self, fields):
        """A basis of the rational span of `fields` (rref of their coefficients)."""
        fields = [F for F in fields if any(F)]
        keys = sorted({(k, m) for F in fields for k, p in enumerate(F) for m in p.keys()})
        if not keys:
            return []
        col = {key: j for j, key in enumerate(keys)}
        rows = {i: {col[(k, m)]: v for k, p in enumerate(F) for m, v in p.items()}
                for i, F in enumerate(fields)}
        M = DomainMatrix.from_rep(SDM(rows, (len(fields), len(keys)), QQ))
        rref, pivots = M.rref()
        rep = rref.rep.to_sdm()
        out = []
        for i in range(len(pivots)):
            comps = [dict() for _ in range(self.dim)]
            for j, v in rep.get(i, {}).items():
                k, m = keys[j]
                comps[k][m] = v
            out.append(tuple(self.R.from_dict(c) if c else self.R.zero for c in comps))
        return out

    def level(self, s: int):
        """A basis of the span of the right-normed brackets of length s (s >= 1)."""
        while len(self._levels) < s:
            last = self._levels[-1]
            self._levels.append(self._basis([self.bracket(X, B) for X in self.fields for B in last]))
        return self._levels[s - 1]

    def growth(self, values, domain=QQ, max_length: int = 12) -> tuple:
        """`(dim L^1(q), ...)` up to the first s with L^s(q) = R^n (or max_length):
        `values` are the ring generators' values at q (sympy numbers in `domain`)."""
        vals = [domain.from_sympy(sp.sympify(v)) for v in values]
        powers = {}

        def power(i, e):
            if (i, e) not in powers:
                powers[(i, e)] = vals[i] ** e
            return powers[(i, e)]

        def at(p):
            acc = domain.zero
            for monom, coeff in p.terms():
                t = domain.convert(coeff, QQ)
                for i, e in enumerate(monom):
                    if e:
                        t = t * power(i, e)
                acc = acc + t
            return acc

        cols, dims = [], []
        for s in range(1, max_length + 1):
            cols += [[at(p) for p in B] for B in self.level(s)]
            rank = DomainMatrix(cols, (len(cols), self.dim), domain).rank() if cols else 0
            dims.append(rank)
            if rank == self.dim:
                break
        return tuple(dims)


def weights_of(growth) -> tuple:
    """The weights (beta sequence) of a growth vector: beta_i = min{s : dim L^s >= i}."""
    g = np.asarray(growth)
    return tuple(int(np.argmax(g >= i)) + 1 for i in range(1, int(g[-1]) + 1))


def plane_system(coeffs):
    """Two polynomial fields on R^2 from integer coefficients `coeffs[k, i, a, b]`
    of `x^a y^b` in component i of field k; derivations d/dx, d/dy."""
    R, X, Y = ring("x,y", QQ)
    C = np.asarray(coeffs)
    fields = []
    for k in range(C.shape[0]):
        comps = []
        for i in range(2):
            p = R.zero
            for a in range(C.shape[2]):
                for b in range(C.shape[3]):
                    if C[k, i, a, b]:
                        p += int(C[k, i, a, b]) * X**a * Y**b
            comps.append(p)
        fields.append(comps)
    return ExactLie(R, fields, [lambda p: p.diff(X), lambda p: p.diff(Y)])


@lru_cache(maxsize=None)
def car_with_trailers(n: int) -> ExactLie:
    """The car with n trailers (all r_i = 1), coordinates (x, y, theta_0..theta_n),
    in the generators c_i = cos theta_i, s_i = sin theta_i (the fields do not
    depend on x, y): X1 = d/dtheta_n, and X2 = (cos th0 f_0, sin th0 f_0,
    sin(th_i - th_{i-1}) f_i (i = 1..n), 0) with f_i = prod_{j > i} cos(th_j - th_{j-1})
    (the model of §2.2, eq. (18); cos(a - b) = c_a c_b + s_a s_b,
    sin(a - b) = s_a c_b - c_a s_b)."""
    names = ",".join(f"c{i},s{i}" for i in range(n + 1))
    R, *g = ring(names, QQ)
    c, s = g[0::2], g[1::2]
    f = [None] * (n + 1)
    f[n] = R.one
    for i in range(n - 1, -1, -1):
        f[i] = f[i + 1] * (c[i + 1] * c[i] + s[i + 1] * s[i])
    X2 = [c[0] * f[0], s[0] * f[0]]
    X2 += [(s[i] * c[i - 1] - c[i] * s[i - 1]) * f[i] for i in range(1, n + 1)] + [R.zero]
    X1 = [R.zero] * (n + 2) + [R.one]
    ic = [R.gens.index(v) for v in c]
    is_ = [R.gens.index(v) for v in s]

    def d_theta(i):
        return lambda p: -s[i] * p.diff(c[i]) + c[i] * p.diff(s[i])

    def reduce(p):
        """s_i^2 -> 1 - c_i^2: every exponent of every s_i becomes 0 or 1."""
        terms = dict(p)
        for a, b in zip(ic, is_):
            if not any(m[b] >= 2 for m in terms):
                continue
            out = {}
            for m, v in terms.items():
                k, r = divmod(m[b], 2)
                base = list(m)
                base[b] = r
                for j in range(k + 1):  # (1 - c^2)^k
                    mm = list(base)
                    mm[a] += 2 * j
                    mm = tuple(mm)
                    out[mm] = out.get(mm, 0) + v * (math.comb(k, j) * (-1) ** j)
            terms = {m: v for m, v in out.items() if v != 0}
        return R.from_dict(terms) if terms else R.zero

    return ExactLie(R, [X1, X2], [None, None] + [d_theta(i) for i in range(n + 1)], reduce)


def trailer_point(theta0, rel):
    """Exact (cos, sin) of theta_0..theta_n from those of theta_0 and of the relative
    angles d_k = theta_k - theta_{k-1} (pairs of sympy numbers), flattened as
    (c0, s0, c1, s1, ...), and the float configuration (x, y, theta_0, ...) with
    x = 0.3, y = -0.2 for the numeric flag."""
    cs = [tuple(sp.sympify(v) for v in theta0)]
    for cd, sd in rel:
        c0, s0 = cs[-1]
        cs.append((sp.expand(c0 * cd - s0 * sd), sp.expand(s0 * cd + c0 * sd)))
    q = [0.3, -0.2] + [math.atan2(float(si), float(ci)) for ci, si in cs]
    # unwrap so that theta_k - theta_{k-1} is the given relative angle, not +- 2 pi off
    for k, (cd, sd) in enumerate(rel, start=3):
        q[k] = q[k - 1] + math.atan2(float(sd), float(cd))
    return [v for pair in cs for v in pair], np.array(q)
