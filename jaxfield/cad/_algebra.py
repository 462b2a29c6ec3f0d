"""Exact algebra of the 2-D cylindrical algebraic decomposition (host side, sympy).

Not jitted. Polynomials are `sympy.Poly` over QQ in (x, y). The projection and
the real root isolation of the projection polynomials are exact (sympy's
`real_roots` returns `CRootOf` objects); sample points over the open intervals
are rational and their lifting is exact; the fibres over the (irrational)
critical values are computed with 60-digit interval-free arithmetic (mpmath),
see `fibre_points`.
"""

from __future__ import annotations

from itertools import combinations

import mpmath
import numpy as np
import sympy

from ._errors import CADInputError

X, Y = sympy.symbols("x y", real=True)
DPS = 60  # digits of the fibre arithmetic
mpmath.mp.dps = max(mpmath.mp.dps, DPS)

__all__ = ["X", "Y", "as_poly", "projection", "critical_values", "rational_between",
           "real_roots_in", "coeff_matrix", "fibre_points", "section_near"]


def _rational(v):
    if isinstance(v, (int, np.integer)):
        return sympy.Integer(int(v))
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            raise CADInputError(f"coefficient or bound {v} is not finite")
        return sympy.Rational(repr(float(v)))  # the decimal the user typed, exactly
    r = sympy.nsimplify(v, rational=True)
    if not r.is_Rational:
        raise CADInputError(f"{v!r} is not a rational number")
    return r


def as_poly(obstacle, index: int, gens=None) -> sympy.Poly:
    """One obstacle `{p(x, y) <= 0}` as a squarefree `Poly` over QQ.

    Accepts a sympy expression in two symbols named x and y (a relation `lhs <= rhs`
    means `lhs - rhs <= 0`), or a coefficient array `c[i, j]` of `x**i * y**j`.
    Odd-multiplicity factors are kept once (same set); an even-multiplicity factor
    would add a zero-width curve to the obstacle and is refused. `gens`: the
    variables (default `(X, Y)`; the 3-D constructor passes `(X, Y, Z)`, and a
    coefficient array then has one axis per variable).
    """
    gens = (X, Y) if gens is None else tuple(gens)
    names_ok = [g.name for g in gens]
    listed = ", ".join(names_ok[:-1]) + " and " + names_ok[-1]
    if isinstance(obstacle, sympy.Basic):
        expr = obstacle
        if isinstance(expr, sympy.core.relational.Relational):
            if not isinstance(expr, (sympy.LessThan, sympy.StrictLessThan)):
                raise CADInputError(
                    f"obstacle {index}: relation {expr} must be of the form lhs <= rhs")
            expr = expr.lhs - expr.rhs
        names = {s.name: s for s in expr.free_symbols}
        extra = set(names) - set(names_ok)
        if extra:
            raise CADInputError(f"obstacle {index}: unknown symbols {sorted(extra)} "
                                f"(use {listed})")
        expr = expr.subs({names[g.name]: g for g in gens if g.name in names})
        expr = sympy.nsimplify(sympy.expand(expr), rational=True)
    else:
        c = np.asarray(obstacle, dtype=object)
        if c.ndim != len(gens) or c.size == 0:
            mono = " ".join(f"{g.name}**{i}" for g, i in zip(gens, "ijk"))
            raise CADInputError(f"obstacle {index}: coefficient array must be {len(gens)}-D "
                                f"(c[{', '.join('ijk'[:len(gens)])}] of {mono}), got shape {c.shape}")
        expr = sum(_rational(c[idx]) * sympy.prod([g**e for g, e in zip(gens, idx)])
                   for idx in np.ndindex(*c.shape))
    try:
        p = sympy.Poly(expr, *gens, domain=sympy.QQ)
    except sympy.PolynomialError as e:
        raise CADInputError(f"obstacle {index}: not a polynomial in "
                            f"{', '.join(names_ok)}: {expr}") from e
    if p.total_degree() < 1:
        raise CADInputError(f"obstacle {index}: constant polynomial {expr} is degenerate "
                            "(empty or everything)")
    coeff, factors = p.factor_list()
    keep = sympy.Poly(1 if coeff > 0 else -1, *gens, domain=sympy.QQ)
    for f, m in factors:
        if m % 2 == 0:
            raise CADInputError(
                f"obstacle {index}: factor {f.as_expr()} has even multiplicity {m}, so its "
                "zero set is an obstacle of zero width; pass the squarefree part")
        keep = keep * f  # f**m has the sign of f: the same set {p <= 0}
    return keep


def coeff_matrix(p: sympy.Poly):
    """Rational coefficients `C[i][j]` of `x**i y**j` as a nested list."""
    dx, dy = p.degree(X), p.degree(Y)
    c = [[sympy.Integer(0)] * (dy + 1) for _ in range(dx + 1)]
    for (i, j), v in p.terms():
        c[i][j] = v
    return c


def projection(polys) -> list[sympy.Poly]:
    """Collins/McCallum-style projection in y: leading coefficients, discriminants and
    pairwise resultants, as the distinct irreducible non-constant factors in x."""
    out = []
    for p in polys:
        py = sympy.Poly(p.as_expr(), Y)  # coefficients in QQ[x]
        out.append(sympy.Poly(py.LC(), X))
        if p.degree(Y) >= 2:
            out.append(sympy.Poly(sympy.resultant(p.as_expr(), sympy.diff(p.as_expr(), Y), Y), X))
    for p, q in combinations(polys, 2):
        out.append(sympy.Poly(sympy.resultant(p.as_expr(), q.as_expr(), Y), X))
    facs = {}
    for f in out:
        if f.is_zero:
            raise CADInputError("two obstacle polynomials share a common factor; "
                                "merge them or remove the duplicate")
        if f.degree() < 1:
            continue
        for g, _ in f.factor_list()[1]:
            g = g.monic()
            facs[g.as_expr()] = g
    return list(facs.values())


def critical_values(factors, lo, hi):
    """Sorted real roots of the projection factors strictly inside (lo, hi), as
    `(exact CRootOf/Rational, mpf)` pairs. Distinct irreducible factors have no
    common root, so sorting the 60-digit values is exact."""
    vals = []
    for f in factors:
        for r in sympy.real_roots(f):
            v = mpmath.mpf(sympy.N(r, DPS + 5))
            if lo < r < hi:
                vals.append((r, v))
    vals.sort(key=lambda t: t[1])
    return vals


def rational_between(a, b):
    """A short rational strictly between the mpf values a < b."""
    mid = (a + b) / 2
    w = b - a
    den = 1
    while True:
        r = sympy.Rational(int(mpmath.nint(mid * den)), den)
        if a < mpmath.mpf(r.p) / r.q < b and abs(mpmath.mpf(r.p) / r.q - mid) < w / 4:
            return r
        den *= 2


def real_roots_in(q: sympy.Poly, lo, hi):
    """Sorted real roots (mpf, 60 digits) of the univariate rational `q` in (lo, hi)."""
    if q.is_zero:
        raise CADInputError("an obstacle polynomial vanishes on a whole vertical line "
                            "inside the box")
    if q.degree() < 1:
        return []
    out = []
    for r in sympy.real_roots(q):
        if lo < r < hi:
            out.append(mpmath.mpf(sympy.N(r, DPS + 5)))
    return sorted(out)


def _mp_coeffs(C, x):
    """Coefficients in y (highest first) of the polynomial at x (mpf)."""
    dy = len(C[0]) - 1
    cs = []
    for j in range(dy, -1, -1):
        s = mpmath.mpf(0)
        for i in range(len(C) - 1, -1, -1):
            s = s * x + mpmath.mpf(C[i][j].p) / C[i][j].q
        cs.append(s)
    while len(cs) > 1 and cs[0] == 0:
        cs.pop(0)
    return cs


def _mp_real_roots(cs, lo, hi, tol):
    if len(cs) <= 1:
        return []
    if all(abs(c) < tol for c in cs):
        raise CADInputError("an obstacle polynomial vanishes on a whole vertical line "
                            "inside the box")
    if len(cs) == 2:  # linear
        r = -cs[1] / cs[0]
        return [r] if lo < r < hi else []
    if len(cs) == 3:  # quadratic: closed form (most obstacles), same tolerance as below
        a, b, c = cs
        disc = b * b - 4 * a * c
        mid = -b / (2 * a)
        half = mpmath.sqrt(abs(disc)) / (2 * abs(a))
        if disc < 0:
            out = [mid] if half <= mpmath.mpf(10) ** -12 * max(1, abs(mid)) else []
        else:
            out = [mid - half, mid + half]
        return sorted(r for r in out if lo < r < hi)
    try:
        rts = mpmath.polyroots(cs, maxsteps=400, extraprec=4 * DPS)
    except mpmath.libmp.NoConvergence:
        rts = mpmath.polyroots(cs, maxsteps=4000, extraprec=12 * DPS)
    if not isinstance(rts, list):
        rts = [rts]
    scale = max(1, max(abs(r) for r in rts))
    # a root of multiplicity m is found to ~10^(-DPS / m): up to m = 4, 1e-12 is safe
    out = [mpmath.re(r) for r in rts if abs(mpmath.im(r)) <= mpmath.mpf(10) ** -12 * scale]
    return sorted(r for r in out if lo < r < hi)


def _cluster(vals, tol):
    out = []
    for v in sorted(vals):
        if out and v - out[-1] <= tol:
            continue
        out.append(v)
    return out


def fibre_points(Cs, x, lo, hi):
    """Distinct zeros in (lo, hi) of all polynomials over the critical value x (mpf):
    roots of each `p(x, y)` computed at 60 digits; multiple roots (tangencies,
    crossings, folds) are merged within 1e-12 (a root of multiplicity m <= 4 is
    found to ~1e-15 at 60 digits)."""
    tol = mpmath.mpf(10) ** (-12)
    vals = []
    for C in Cs:
        vals += _mp_real_roots(_mp_coeffs(C, x), lo, hi, mpmath.mpf(10) ** (-DPS + 5))
    return _cluster(vals, tol)


def section_near(C, x, branch, lo, hi):
    """The `branch`-th real root in (lo, hi) of p(x, y) for a non-critical x (mpf)."""
    r = _mp_real_roots(_mp_coeffs(C, x), lo, hi, mpmath.mpf(10) ** (-DPS + 5))
    return r[branch] if branch < len(r) else None
