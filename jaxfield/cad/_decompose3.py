"""`decompose(obstacles, box)` in 3-D: the cylindrical algebraic decomposition of a
box minus obstacles `{p(x, y, z) <= 0}` (host side, not jitted).

Collins' two phases, in z over (x, y) and then in y over x:

1. projection in z (exact, sympy): for every obstacle its discriminant in z, its
   values on the box bottom and top `p(x, y, z0)`, `p(x, y, z1)` (so a section never
   leaves the box inside a base cell), pairwise resultants in z and the first
   principal subresultant coefficient (the z-coefficient of `A_q p - A_p q`); an
   obstacle that does not depend on z (a cylinder along z) is its own projection.
   All are split into distinct irreducible factors over QQ: the *base factors*.
2. a 2-D CAD of the base rectangle from the base factors (all base cells, free or
   not): the 2-D projection in y (`_algebra.projection`) plus the factors'
   values on the base's y-walls and the factors that do not depend on y (vertical
   lines), their real roots as critical x values, base sections over the open
   intervals and fibres over the critical values (as in the 2-D constructor).
3. lifting: over a rational sample of every base 2-cell, the real roots in z (the
   sections) of every obstacle (closed form: degree <= 2 in z); the sectors are the
   3-cells, classified by the exact signs at a rational sample point.
4. stacks over the base 1-cells (base sections and fibre segments; 60 digits at a
   sample point of the 1-cell) and the limits of every 3-cell's z-bounds there: a
   3-cell's lateral face over a base 1-cell is a run of that stack's cells; a free
   sector of the stack is a 2-face shared by the free 3-cells on either side whose
   runs contain it (a *window* when it is a proper part of the run).

Free 3-cells never meet through horizontal 2-cells: those are z-sections, zeros of
an obstacle polynomial (a simple root over a base 2-cell, so the sign changes).

Supported inputs (`CADInputError` otherwise): every obstacle has degree <= 2 in z
with a constant leading coefficient in z (spheres, ellipsoids, cylinders along x, y
or z, paraboloids...). Sections are then closed-form roots of a quadratic that
never escape to infinity; the delineability of the Collins projection is not
re-proved, but every section limit is matched to a stack point and a mismatch
raises. Obstacles may run through the box (a cylinder along an axis reaches two
opposite walls): the wall values are projection factors.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from dataclasses import field as dc_field
from itertools import combinations

import mpmath
import numpy as np
import sympy

from ._algebra import (
    X,
    Y,
    _rational,
    as_poly,
    coeff_matrix,
    critical_values,
    fibre_points,
    projection,
    rational_between,
    real_roots_in,
)
from ._decompose import (BOX_BOTTOM, BOX_TOP, CAD, Cylinder, Fibre, Section, _mp_eval, goal_cell,
                         match_limits)
from ._errors import CADInputError

__all__ = ["CAD3", "Cell3", "Edge", "Face3", "Z", "as_poly3", "decompose3"]

Z = sympy.Symbol("z", real=True)
WALL_LO, WALL_HI = -1, -2
MERGE = mpmath.mpf(10) ** -12


def as_poly3(obstacle, index: int) -> sympy.Poly:
    """One obstacle `{p(x, y, z) <= 0}` as a squarefree `Poly` over QQ in (x, y, z),
    of degree <= 2 in z with a constant leading coefficient in z."""
    keep = as_poly(obstacle, index, (X, Y, Z))
    dz = keep.degree(Z)
    if dz > 2:
        raise CADInputError(
            f"obstacle {index} ({keep.as_expr()} <= 0) has degree {dz} in z: the 3-D "
            "constructor supports obstacles of degree <= 2 in z with a constant leading "
            "coefficient in z (spheres, ellipsoids, cylinders along x, y or z); pass a "
            "union of such obstacles as separate obstacles")
    if dz >= 1:
        lc = sympy.Poly(keep.as_expr(), Z).LC()
        if not sympy.sympify(lc).is_number:
            raise CADInputError(
                f"obstacle {index} ({keep.as_expr()} <= 0): its leading coefficient in z, "
                f"{lc}, is not a constant; the 3-D constructor needs a constant leading "
                "coefficient in z (then no section escapes to infinity over the base)")
    return keep


@dataclass
class Obstacle:
    """p = A z^2 + B(x, y) z + C(x, y) (deg 1: A = 0, B constant; deg 0: A = B = 0)."""

    poly: sympy.Poly
    deg: int
    A: sympy.Rational
    B: list  # coefficient matrix in (x, y)
    C: list


def _split(p: sympy.Poly) -> Obstacle:
    cz = sympy.Poly(p.as_expr(), Z).all_coeffs()  # highest first, coefficients in x, y
    d = len(cz) - 1
    cz = [sympy.Integer(0)] * (3 - len(cz)) + list(cz)
    mats = []
    for c in cz:
        q = sympy.Poly(c, X, Y, domain=sympy.QQ)
        mats.append([[sympy.Integer(0)]] if q.is_zero else coeff_matrix(q))
    A = mats[0][0][0]
    return Obstacle(p, d, A, mats[1], mats[2])


def _mpq(v):
    return mpmath.mpf(v.p) / v.q


def zroots(ob: Obstacle, x, y, z0, z1, merge=False):
    """Real roots in z of obstacle `ob` at (x, y) (mpf), in (z0, z1), as
    `(value, label)`: label s in {-1, +1} is the root (-B + s sqrt(D)) / 2A of a
    quadratic (0 for a linear one). `merge`: a discriminant within the merge
    tolerance is a double root (over base 1-cells)."""
    if ob.deg == 0:
        return []
    B, C = _mp_eval(ob.B, x, y), _mp_eval(ob.C, x, y)
    if ob.deg == 1:
        out = [(-C / B, 0)]
    else:
        A = _mpq(ob.A)
        D = B * B - 4 * A * C
        tol = (2 * abs(A) * MERGE) ** 2 if merge else 0
        if D < -tol:
            out = []
        elif abs(D) <= tol:
            out = [(-B / (2 * A), -1)]
        else:
            sq = mpmath.sqrt(D)
            out = [((-B - sq) / (2 * A), -1), ((-B + sq) / (2 * A), 1)]
    return sorted([(r, s) for r, s in out if z0 < r < z1], key=lambda t: t[0])


def zroot_label(ob: Obstacle, x, y, s):
    """The root with label s at (x, y), the discriminant clamped at 0 (so it is
    defined off the section's base cell too: there it is -B / 2A)."""
    B, C = _mp_eval(ob.B, x, y), _mp_eval(ob.C, x, y)
    if ob.deg == 1:
        return -C / B
    A = _mpq(ob.A)
    D = max(B * B - 4 * A * C, 0)
    return (-B + s * mpmath.sqrt(D)) / (2 * A)


def eval3(ob: Obstacle, x, y, z):
    return (_mpq(ob.A) * z * z + _mp_eval(ob.B, x, y) * z + _mp_eval(ob.C, x, y))


@dataclass
class ZSec:
    """A z-bound of a 3-cell: obstacle `poly` with root label `s`, or a wall
    (poly = WALL_LO / WALL_HI)."""

    poly: int
    s: int
    value: object = None  # mpf at the base cell's sample


@dataclass
class Stack:
    """The stack over a base 2-cell: z-sections bottom to top (walls first and last),
    and per sector its 3-cell id (-1: obstacle) and rational sample."""

    base: tuple  # (k, j)
    sample: tuple  # rational (x, y)
    sections: list
    sector_free: list
    sector_cell: list
    sector_sample: list


@dataclass
class Edge:
    """A base 1-cell between two base 2-cells: a base section (kind 'sec': cylinder k,
    section q, between sectors q-1 below and q above; level 1 face, y-normal) or a
    fibre segment (kind 'fib': fibre k, segment q, between a sector of cylinder k-1
    and one of cylinder k; level 0 face, x = critical value). `points`: the stack's
    z values over the edge's sample (walls first and last), `labels[i]`: the
    (poly, s) pairs whose root is point i; `free[m]`: sector m free."""

    id: int
    kind: str
    k: int
    q: int
    lower: tuple  # base cell (k, j) below / left
    upper: tuple  # base cell above / right
    sample: tuple  # (x, y) mpf
    points: list
    labels: list
    free: list


@dataclass
class Cell3:
    """A free 3-cell: sector [lo, hi] of the stack over base sector j of cylinder k.
    `zlo`, `zhi`: its z-bounds (`ZSec`); `runs[edge id] = (i_lo, i_hi)`: its lateral
    face over that edge as a run of stack points."""

    id: int
    k: int
    j: int
    lo: int
    hi: int
    zlo: ZSec
    zhi: ZSec
    sample: tuple  # floats
    exact: tuple  # rationals
    runs: dict = dc_field(default_factory=dict)
    neighbors: list = dc_field(default_factory=list)  # (face id, level, side, cell)


@dataclass
class Face3:
    """A free 2-cell of the stack over an edge, shared by free 3-cells `left`
    (below/left of the edge) and `right`; sector `m` of the edge's stack."""

    id: int
    edge: int
    m: int
    left: int
    right: int
    level: int  # 0: x = const face, 1: face over a base section y = r(x)
    point: tuple  # algebraic sample point (floats)
    mp_point: tuple


class _BaseCAD(CAD):
    def coeff_arrays(self):
        if not self.polys:
            return np.zeros((1, 1, 1))
        return super().coeff_arrays()


@dataclass
class CAD3:
    """A 3-D CAD of the free space (host data).

    Attributes: `polys` (obstacle Polys in x, y, z), `obstacles` (their split
    `A z^2 + B z + C`), `box` (3 float intervals), `base` (the 2-D CAD of the base
    rectangle from the base factors, every base cell kept), `base_factors`,
    `stacks[(k, j)]`, `edges` (base 1-cells with their stacks), `cells` (free
    3-cells), `faces` (free 2-cells between free 3-cells), `counts`, `seconds`.
    """

    polys: list
    obstacles: list
    box: tuple
    base: CAD
    base_factors: list
    stacks: dict
    edges: list
    cells: list
    faces: list
    counts: dict
    seconds: float
    dim: int = 3

    def __repr__(self):
        return (f"CAD3({len(self.polys)} obstacles, {len(self.base_factors)} base factors, "
                f"{len(self.base.critical)} critical x values, {len(self.cells)} free "
                f"3-cells, {len(self.faces)} free faces)")

    def coeff_arrays(self):
        """Obstacle coefficients `(P, Dx, Dy, 3)` of x**i y**j z**k (float)."""
        dx = max(max(len(o.B), len(o.C)) for o in self.obstacles)
        dy = max(max(len(o.B[0]), len(o.C[0])) for o in self.obstacles)
        out = np.zeros((len(self.obstacles), dx, dy, 3))
        for n, o in enumerate(self.obstacles):
            out[n, 0, 0, 2] = float(o.A)
            for kz, m in ((1, o.B), (0, o.C)):
                for i, row in enumerate(m):
                    for j, v in enumerate(row):
                        out[n, i, j, kz] = float(v)
        return out

    def poly_values(self, points) -> np.ndarray:
        """`(N, P)` obstacle polynomial values at points (float64)."""
        p = np.asarray(points, float).reshape(-1, 3)
        c = self.coeff_arrays()
        out = np.empty((p.shape[0], c.shape[0]))
        for n in range(c.shape[0]):
            out[:, n] = np.polynomial.polynomial.polyval3d(p[:, 0], p[:, 1], p[:, 2], c[n])
        return out

    def is_free(self, points) -> np.ndarray:
        """Inside the open box and every obstacle polynomial > 0 (float64; the
        collision check of the targets, independent of the decomposition)."""
        p = np.asarray(points, float).reshape(-1, 3)
        b = np.asarray(self.box)
        ok = np.all((p > b[:, 0]) & (p < b[:, 1]), axis=1)
        return ok & np.all(self.poly_values(p) > 0, axis=1)

    def locate_exact(self, point) -> int:
        """Free 3-cell containing a point (60-digit section values), -1 if none."""
        px, py, pz = (mpmath.mpf(sympy.N(_rational(v), 65)) for v in point)
        (_, _), (y0, y1), _ = self._exact_box
        kj = self.base.sector_exact(px, py, mpmath.mpf(sympy.N(y0, 65)), mpmath.mpf(sympy.N(y1, 65)))
        if kj is None:
            return -1
        k, j = kj
        st = self.stacks[(k, j)]
        zs = [self._zval(zs_, px, py) for zs_ in st.sections]
        for i in range(len(zs) - 1):
            if zs[i] < pz < zs[i + 1]:
                return st.sector_cell[i]
        return -1

    def _zval(self, zs: ZSec, x, y):
        (_, _), (_, _), (z0, z1) = self._exact_box
        if zs.poly == WALL_LO:
            return mpmath.mpf(sympy.N(z0, 65))
        if zs.poly == WALL_HI:
            return mpmath.mpf(sympy.N(z1, 65))
        return zroot_label(self.obstacles[zs.poly], x, y, zs.s)


def _check_box3(box):
    try:
        (x0, x1), (y0, y1), (z0, z1) = box
    except (TypeError, ValueError) as e:
        raise CADInputError("box must be ((xmin, xmax), (ymin, ymax), (zmin, zmax)), "
                            f"got {box!r}") from e
    vals = [_rational(v) for v in (x0, x1, y0, y1, z0, z1)]
    if not (vals[0] < vals[1] and vals[2] < vals[3] and vals[4] < vals[5]):
        raise CADInputError(f"box is empty or inverted: {box!r}")
    return (vals[0], vals[1]), (vals[2], vals[3]), (vals[4], vals[5])


def _factors(polys):
    """Distinct irreducible non-constant factors (in x, y) of a list of expressions."""
    facs = {}
    for e in polys:
        f = sympy.Poly(e, X, Y, domain=sympy.QQ)
        if f.is_zero:
            raise CADInputError("two obstacles share a common factor in z over a curve "
                                "(a zero resultant): degenerate input")
        if f.total_degree() < 1:
            continue
        for g, _ in f.factor_list()[1]:
            g = g.monic()
            facs[str(g.as_expr())] = g
    return [facs[k] for k in sorted(facs)]


def projection3(obs, z0, z1):
    """Base factors: the Collins projection in z of the obstacles (see module doc)."""
    out = []
    for o in obs:
        e = o.poly.as_expr()
        if o.deg == 0:
            out.append(e)
            continue
        if o.deg == 2:
            out.append(sympy.discriminant(e, Z))
        out += [e.subs(Z, z0), e.subs(Z, z1)]
    for o, q in combinations([o for o in obs if o.deg > 0], 2):
        out.append(sympy.resultant(o.poly.as_expr(), q.poly.as_expr(), Z))
        if o.deg == 2 and q.deg == 2:
            lin = sympy.expand(q.A * o.poly.as_expr() - o.A * q.poly.as_expr())
            psc1 = sympy.Poly(lin, Z).coeff_monomial(Z)
            if psc1 != 0:  # identically 0: S1 has lower degree, the resultant decides
                out.append(psc1)
    return _factors(out)


def _base_cad(factors, box2):
    """The 2-D CAD of the base rectangle from the base factors: every base cell."""
    (x0, x1), (y0, y1) = box2
    secf = [f for f in factors if f.degree(Y) >= 1]
    vert = [sympy.Poly(f.as_expr(), X) for f in factors if f.degree(Y) < 1]
    proj = projection(secf) if secf else []
    walls = []
    for f in secf:
        for yw in (y0, y1):
            g = sympy.Poly(f.as_expr().subs(Y, yw), X)
            if g.is_zero:
                raise CADInputError(f"base factor {f.as_expr()} vanishes on a y-wall of the box")
            if g.degree() >= 1:
                walls += [h.monic() for h, _ in g.factor_list()[1]]
    allf = {}
    for g in proj + vert + walls:
        if g.degree() >= 1:
            for h, _ in g.factor_list()[1]:
                allf[str(h.monic().as_expr())] = h.monic()
    crit = critical_values(list(allf.values()), x0, x1)
    C = [coeff_matrix(p) for p in secf]
    my0, my1 = mpmath.mpf(sympy.N(y0, 65)), mpmath.mpf(sympy.N(y1, 65))
    xs = [(x0, mpmath.mpf(sympy.N(x0, 65)))] + crit + [(x1, mpmath.mpf(sympy.N(x1, 65)))]
    K = len(xs) - 1
    fibres = []
    for k, (ex, vx) in enumerate(xs):
        pts = [my0] + (fibre_points(C, vx, my0, my1) if C else []) + [my1]
        fibres.append(Fibre(k, float(vx), ex, pts, [True] * (len(pts) - 1)))
    cylinders = []
    for k in range(K):
        a, b = xs[k][1], xs[k + 1][1]
        r = rational_between(a, b)
        secs = [Section(BOX_BOTTOM, 0, float(y0))]
        secs[0]._mp = my0
        for i, p in enumerate(secf):
            q = sympy.Poly(p.as_expr().subs(X, r), Y)
            for br, v in enumerate(real_roots_in(q, y0, y1)):
                secs.append(Section(i, br, float(v)))
                secs[-1]._mp = v
        secs.append(Section(BOX_TOP, 0, float(y1)))
        secs[-1]._mp = my1
        secs.sort(key=lambda s: s._mp)
        for u in range(len(secs) - 1):
            if secs[u + 1]._mp - secs[u]._mp < MERGE:
                raise CADInputError("two base sections meet over an open x-interval "
                                    "(degenerate projection)")
        match_limits(secs, C, a, b, fibres[k], fibres[k + 1], my0, my1, "base factor")
        samples = [(r, rational_between(secs[j]._mp, secs[j + 1]._mp))
                   for j in range(len(secs) - 1)]
        n = len(secs) - 1
        cylinders.append(Cylinder(k, float(a), float(b), r, secs, [True] * n,
                                  list(range(n)), samples))
    base = _BaseCAD(secf, ((float(x0), float(x1)), (float(y0), float(y1))),
                    [float(v) for _, v in crit], cylinders, fibres, [], [], {}, 0.0)
    base._C = C
    base._xs = xs
    return base


def _owner(cyl, side, m):
    for j in range(len(cyl.sections) - 1):
        if getattr(cyl.sections[j], side) <= m and m + 1 <= getattr(cyl.sections[j + 1], side):
            return j
    return -1


def decompose3(obstacles, box) -> CAD3:
    """Cylindrical algebraic decomposition of a 3-D box minus obstacles `{p <= 0}`.

    Args:
        obstacles: sympy expressions in `x`, `y`, `z` (each meaning `expr <= 0`) or
            coefficient arrays `c[i, j, k]` of `x**i y**j z**k`; each of degree <= 2
            in z with a constant leading coefficient in z.
        box: `((xmin, xmax), (ymin, ymax), (zmin, zmax))`.
    """
    t0 = time.perf_counter()
    box3 = _check_box3(box)
    (x0, x1), (y0, y1), (z0, z1) = box3
    if isinstance(obstacles, sympy.Basic) or (
            isinstance(obstacles, np.ndarray) and obstacles.ndim == 3):
        obstacles = [obstacles]
    polys = [as_poly3(o, i) for i, o in enumerate(obstacles)]
    if not polys:
        raise CADInputError("no obstacles: the free space is the box itself")
    for i in range(len(polys)):
        for j in range(i):
            g = sympy.gcd(polys[i], polys[j])
            if g.total_degree() > 0:
                raise CADInputError(f"obstacles {j} and {i} share the factor {g.as_expr()}")
    obs = [_split(p) for p in polys]
    mz0, mz1 = mpmath.mpf(sympy.N(z0, 65)), mpmath.mpf(sympy.N(z1, 65))
    factors = projection3(obs, z0, z1)
    base = _base_cad(factors, ((x0, x1), (y0, y1)))
    t_base = time.perf_counter() - t0

    # lifting over the base 2-cells
    stacks, cells = {}, []
    for cyl in base.cylinders:
        for j, (rx, ry) in enumerate(cyl.sector_sample):
            mx, my = _mpq(rx), _mpq(ry)
            secs = [ZSec(WALL_LO, 0, mz0)]
            for i, o in enumerate(obs):
                secs += [ZSec(i, s, v) for v, s in zroots(o, mx, my, mz0, mz1)]
            secs.append(ZSec(WALL_HI, 0, mz1))
            secs.sort(key=lambda s: s.value)
            free, cid, samp = [], [], []
            for u in range(len(secs) - 1):
                if secs[u + 1].value - secs[u].value <= 0:
                    raise CADInputError("two z-sections meet over a base 2-cell "
                                        "(degenerate projection)")
                rz = rational_between(secs[u].value, secs[u + 1].value)
                ok = all(p.eval((rx, ry, rz)) > 0 for p in polys)
                free.append(ok)
                samp.append((rx, ry, rz))
                if ok:
                    c = Cell3(len(cells), cyl.k, j, u, u + 1, secs[u], secs[u + 1],
                              (float(rx), float(ry), float(rz)), (rx, ry, rz))
                    cells.append(c)
                    cid.append(c.id)
                else:
                    cid.append(-1)
            for u in range(len(free) - 1):
                if free[u] and free[u + 1]:  # impossible for simple roots: guard
                    raise CADInputError(
                        "two free 3-cells are separated by a z-section over a base cell "
                        "(a root without sign change: degenerate input)")
            stacks[(cyl.k, j)] = Stack((cyl.k, j), (rx, ry), secs, free, cid, samp)

    # base 1-cells, their stacks and the runs of the 3-cells over them
    edges = []
    K = len(base.cylinders)
    for cyl in base.cylinders:
        for q in range(1, len(cyl.sections) - 1):
            edges.append(("sec", cyl.k, q, (cyl.k, q - 1), (cyl.k, q),
                          (_mpq(cyl.sample_x), cyl.sections[q]._mp)))
    for k in range(1, K):
        fb = base.fibres[k]
        for m in range(len(fb.points) - 1):
            jl = _owner(base.cylinders[k - 1], "right", m)
            jr = _owner(base.cylinders[k], "left", m)
            if jl < 0 or jr < 0:
                raise CADInputError("a fibre segment has no base cell on one side "
                                    "(input not in general position)")
            edges.append(("fib", k, m, (k - 1, jl), (k, jr),
                          (base._xs[k][1], (fb.points[m] + fb.points[m + 1]) / 2)))
    E = []
    for eid, (kind, k, q, lower, upper, (ex, ey)) in enumerate(edges):
        raw = []
        for i, o in enumerate(obs):
            raw += [(v, (i, s)) for v, s in zroots(o, ex, ey, mz0, mz1, merge=True)]
        raw.sort(key=lambda t: t[0])
        pts, labels = [mz0], [[(WALL_LO, 0)]]
        for v, lab in raw:
            if len(pts) > 1 and v - pts[-1] <= MERGE:
                labels[-1].append(lab)
                continue
            pts.append(v)
            labels.append([lab])
        pts.append(mz1)
        labels.append([(WALL_HI, 0)])
        free = [all(eval3(o, ex, ey, (pts[m] + pts[m + 1]) / 2) > 0 for o in obs)
                for m in range(len(pts) - 1)]
        edge = Edge(eid, kind, k, q, lower, upper, (ex, ey), pts, labels, free)
        E.append(edge)
        # limits of the z-bounds of the 3-cells on both sides
        for side, bc in ((0, lower), (1, upper)):
            st = stacks[bc]
            if kind == "sec":
                cy = base.cylinders[k]
                ylo, yhi = cy.sections[bc[1]]._mp, cy.sections[bc[1] + 1]._mp
                d = (yhi - ylo) * mpmath.mpf(10) ** -40
                near = (ex, ey + d) if side == 1 else (ex, ey - d)
            else:
                a_, b_ = base._xs[k - 1][1], base._xs[k][1]
                if side == 0:
                    near = (ex - (b_ - a_) * mpmath.mpf(10) ** -40, ey)
                else:
                    near = (ex + (base._xs[k + 1][1] - b_) * mpmath.mpf(10) ** -40, ey)
            lim = []
            for zs in st.sections:
                if zs.poly == WALL_LO:
                    lim.append(0)
                    continue
                if zs.poly == WALL_HI:
                    lim.append(len(pts) - 1)
                    continue
                v = zroot_label(obs[zs.poly], near[0], near[1], zs.s)
                dist = [abs(v - t) for t in pts]
                idx = int(np.argmin([float(t) for t in dist]))
                if dist[idx] > mpmath.mpf(10) ** -8:
                    raise CADInputError(
                        f"obstacle {zs.poly}: the limit of a z-section on a base 1-cell is no "
                        "stack point (input not in general position)")
                lim.append(idx)
            for u, c in enumerate(st.sector_cell):
                if c >= 0:
                    cells[c].runs[eid] = (lim[u], lim[u + 1])
            edge.__dict__.setdefault("_lims", {})[side] = lim

    # adjacency through the free sectors of the edges' stacks
    faces = []
    for edge in E:
        for m, ok in enumerate(edge.free):
            if not ok:
                continue
            own = []
            for side, bc in ((0, edge.lower), (1, edge.upper)):
                st, lim = stacks[bc], edge._lims[side]
                c = next((st.sector_cell[u] for u in range(len(st.sector_cell))
                          if lim[u] <= m and m + 1 <= lim[u + 1]), -1)
                own.append(c)
            L, R = own
            if L < 0 or R < 0:
                continue
            za = (edge.points[m] + edge.points[m + 1]) / 2
            mp = (edge.sample[0], edge.sample[1], za)
            fid = len(faces)
            level = 1 if edge.kind == "sec" else 0
            faces.append(Face3(fid, edge.id, m, L, R, level, tuple(float(v) for v in mp), mp))
            cells[L].neighbors.append((fid, level, 1, R))
            cells[R].neighbors.append((fid, level, 0, L))

    for i, p in enumerate(polys):
        if not any(p.eval(s) < 0 for st in stacks.values() for s in st.sector_sample):
            raise CADInputError(f"obstacle {i} ({p.as_expr()} <= 0) has empty interior in "
                                "the box (a point, a curve, a surface or nothing)")
    n3 = sum(len(st.sector_free) for st in stacks.values())
    counts = {"critical_values": K - 1, "base_factors": len(factors),
              "base_cells_2": sum(len(c.sector_free) for c in base.cylinders),
              "base_cells_1": len(E), "cells_3": n3, "free_3": len(cells),
              "faces": len(faces), "base_seconds": t_base}
    cad = CAD3(polys, obs, tuple((float(a), float(b)) for a, b in box3), base, factors,
               stacks, E, cells, faces, counts, time.perf_counter() - t0)
    cad._exact_box = box3
    return cad


goal_cell3 = goal_cell  # the same exact locator check in 3-D
