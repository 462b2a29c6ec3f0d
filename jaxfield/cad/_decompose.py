"""`decompose(obstacles, box)`: the 2-D cylindrical algebraic decomposition of the
free space (host side, not jitted).

Collins' two phases (paper section V-A), in y over x:

1. projection: leading coefficients in y, discriminants and pairwise resultants
   (exact, sympy), their distinct irreducible factors and real roots in the open
   x-range of the box (the critical values, exact `CRootOf`);
2. lifting: over a rational sample of each open interval, the real roots in y of
   every obstacle polynomial (exact) give the sections, ordered bottom to top, with
   the box bottom and top as the first and last; the sectors between them are the
   2-cells, classified free or obstacle by the exact signs at a rational sample
   point. Over each critical value, the fibre's points (zeros of the polynomials,
   60 digits) split the vertical line into 1-cells, classified by signs at their
   midpoints. The limit of every section at both ends of its interval is matched to
   a fibre point, which gives each 2-cell's left and right face (a run of fibre
   1-cells) and, through the free 1-cells, the adjacency of the free 2-cells.

Free space is the open box minus the closed obstacles `{p <= 0}`, so sections
(zeros of some p) are never free and free 2-cells meet only through vertical
1-cells. A face of a cell (its whole left or right side) may hold several 1-cells,
each shared with a different neighbour: the shared 1-cell is then a *window* in the
larger face (the paper's Figures 11-12).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field as dc_field

import mpmath
import numpy as np
import sympy

from ._algebra import (
    X, Y, as_poly, coeff_matrix, critical_values, fibre_points, projection,
    rational_between, real_roots_in, section_near, _rational,
)
from ._errors import CADGoalError, CADInputError

__all__ = ["CAD", "Section", "Cylinder", "Fibre", "Cell", "Face", "decompose2"]

BOX_BOTTOM, BOX_TOP = -1, -2


@dataclass
class Section:
    """A section over one cylinder: the `branch`-th real root in y (in the box) of
    obstacle polynomial `poly` (or the box bottom/top, poly = -1/-2); `left`/`right`:
    the fibre point its limit reaches at the interval's ends."""

    poly: int
    branch: int
    value: float  # at the cylinder's sample x
    left: int = -1
    right: int = -1


@dataclass
class Cylinder:
    """The cylinder over the open interval (a, b) of critical values k and k+1."""

    k: int
    a: float
    b: float
    sample_x: sympy.Rational
    sections: list[Section]
    sector_free: list[bool]
    sector_cell: list[int]
    sector_sample: list[tuple]


@dataclass
class Fibre:
    """The vertical line over critical value k (k = 0 and K are the box sides):
    `points` (y0 first, y1 last; the inner ones are 0-cells) split it into 1-cells."""

    k: int
    x: float
    exact: object
    points: list
    free: list[bool]


@dataclass
class Cell:
    """A free 2-cell: sector between sections `lo` and `hi` of cylinder `k`;
    `left`/`right`: the fibre-point index ranges of its left and right faces."""

    id: int
    k: int
    lo: int
    hi: int
    sample: tuple
    left: tuple
    right: tuple
    neighbors: list = dc_field(default_factory=list)  # (face id, side 0 left / 1 right, cell)


@dataclass
class Face:
    """A free vertical 1-cell shared by two free 2-cells (left cell, right cell)."""

    id: int
    fibre: int
    index: int  # 1-cell index in the fibre
    left: int
    right: int
    y: tuple  # (t_lo, t_hi)
    point: tuple  # its algebraic (sample) point (x, y)


@dataclass
class CAD:
    """A 2-D cylindrical algebraic decomposition of the free space (host data).

    Attributes: `polys` (sympy Polys, obstacle i = {polys[i] <= 0}), `box`,
    `critical` (interior critical x values, floats), `cylinders`, `fibres`
    (K + 1, the box sides included), `cells` (free 2-cells), `faces` (free
    1-cells between free 2-cells), `counts` (cells by dimension), `seconds`.
    """

    polys: list
    box: tuple
    critical: list
    cylinders: list
    fibres: list
    cells: list
    faces: list
    counts: dict
    seconds: float
    dim: int = 2

    def __repr__(self):
        return (f"CAD({len(self.polys)} obstacles, {len(self.critical)} critical values, "
                f"{len(self.cells)} free 2-cells, {len(self.faces)} free faces)")

    def coeff_arrays(self):
        """Obstacle coefficients as one float array `(P, Dx+1, Dy+1)` of x**i y**j."""
        cs = [coeff_matrix(p) for p in self.polys]
        dx = max(len(c) for c in cs)
        dy = max(len(c[0]) for c in cs)
        out = np.zeros((len(cs), dx, dy))
        for n, c in enumerate(cs):
            for i, row in enumerate(c):
                for j, v in enumerate(row):
                    out[n, i, j] = float(v)
        return out

    def is_free(self, points) -> np.ndarray:
        """Exact-sign membership test in float64: inside the open box and every
        obstacle polynomial > 0 (the collision check of the targets)."""
        p = np.asarray(points, float).reshape(-1, 2)
        (x0, x1), (y0, y1) = self.box
        ok = (p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1)
        for c in self.coeff_arrays():
            ok &= np.polynomial.polynomial.polyval2d(p[:, 0], p[:, 1], c) > 0
        return ok

    def locate_exact(self, point) -> int:
        """Free 2-cell containing a point (60-digit section values), -1 if none
        (obstacle, outside the box, or on a critical line / a section)."""
        px = mpmath.mpf(sympy.N(_rational(point[0]), 65))
        py = mpmath.mpf(sympy.N(_rational(point[1]), 65))
        kj = self.sector_exact(px, py)
        return -1 if kj is None else self.cylinders[kj[0]].sector_cell[kj[1]]

    def sector_exact(self, px, py, y_lo=None, y_hi=None):
        """`(cylinder k, sector j)` of the open 2-cell holding the mpf point
        (px, py), by 60-digit section values; None outside the box or on a
        critical line or a section. `y_lo`, `y_hi`: the box's y-range as mpf
        (default: from `box`). Shared by the 2-D locator and the 3-D one's base."""
        xs = [f.x for f in self.fibres]
        if not (xs[0] < px < xs[-1]):
            return None
        for f in self.fibres[1:-1]:
            if abs(px - f.x) < mpmath.mpf(10) ** -30:
                return None
        k = int(np.searchsorted(np.array([float(v) for v in xs]), float(px))) - 1
        k = min(max(k, 0), len(self.cylinders) - 1)
        cyl = self.cylinders[k]
        (_, _), (y0, y1) = self.box
        y0 = mpmath.mpf(y0) if y_lo is None else y_lo
        y1 = mpmath.mpf(y1) if y_hi is None else y_hi
        ys = []
        for s in cyl.sections:
            if s.poly == BOX_BOTTOM:
                ys.append(y0)
            elif s.poly == BOX_TOP:
                ys.append(y1)
            else:
                ys.append(section_near(self._C[s.poly], px, s.branch, y0, y1))
        j = next((i for i in range(len(ys) - 1) if ys[i] < py < ys[i + 1]), None)
        return None if j is None else (k, j)


def _check_box(box):
    try:
        (x0, x1), (y0, y1) = box
    except (TypeError, ValueError) as e:
        raise CADInputError(f"box must be ((xmin, xmax), (ymin, ymax)), got {box!r}") from e
    x0, x1, y0, y1 = (_rational(v) for v in (x0, x1, y0, y1))
    if not (x0 < x1 and y0 < y1):
        raise CADInputError(f"box ((xmin, xmax), (ymin, ymax)) is empty or inverted: {box!r}")
    return (x0, x1), (y0, y1)


def _check_inside(p, i, box):
    """p > 0 on the whole box boundary, so the obstacle {p <= 0} lies inside."""
    (x0, x1), (y0, y1) = box
    edges = [(p.as_expr().subs(Y, y0), X, x0, x1, "bottom"),
             (p.as_expr().subs(Y, y1), X, x0, x1, "top"),
             (p.as_expr().subs(X, x0), Y, y0, y1, "left"),
             (p.as_expr().subs(X, x1), Y, y0, y1, "right")]
    for e, v, lo, hi, name in edges:
        q = sympy.Poly(e, v)
        sample = e.subs(v, (lo + hi) / 2)
        if q.is_zero or q.count_roots(lo, hi) > 0 or sample <= 0:
            raise CADInputError(
                f"obstacle {i} ({p.as_expr()} <= 0) reaches the {name} side of the box: "
                "obstacles must be bounded and lie strictly inside the box (an unbounded "
                "set such as a half-plane or hyperbola always overflows)")


def match_limits(secs, C, a, b, left, right, y0, y1, what: str = "obstacle"):
    """Set `left` / `right` of every section of the cylinder over (a, b): the index
    of the fibre point (in the fibres `left` at a and `right` at b) that the
    section tends to at that end (its root at `a + delta` / `b - delta`, 60
    digits). `CADInputError` when a branch disappears inside the interval or its
    limit is no fibre point (degenerate input). Used by the 2-D constructor and the
    3-D one's base CAD (`what` names the polynomials in the messages)."""
    delta = (b - a) * mpmath.mpf(10) ** -40  # a 4-fold root moves by ~1e-10
    for s in secs:
        for end, xe, fb in (("left", a + delta, left), ("right", b - delta, right)):
            if s.poly == BOX_BOTTOM:
                idx = 0
            elif s.poly == BOX_TOP:
                idx = len(fb.points) - 1
            else:
                v = section_near(C[s.poly], xe, s.branch, y0, y1)
                if v is None:
                    raise CADInputError(
                        f"{what} {s.poly}: a branch disappears inside an interval "
                        "(is the polynomial squarefree and in general position?)")
                dist = [abs(v - t) for t in fb.points]
                idx = int(np.argmin([float(d_) for d_ in dist]))
                if dist[idx] > mpmath.mpf(10) ** -8:
                    raise CADInputError(
                        f"{what} {s.poly}: the limit of a section at x = {float(xe):.6g} "
                        "is no fibre point (degenerate input)")
            setattr(s, end, idx)


def decompose2(obstacles, box) -> CAD:
    """Cylindrical algebraic decomposition of `box` minus the obstacles `{p <= 0}`
    in the plane (`jaxfield.cad.decompose` dispatches here for a 2-interval box).

    Args:
        obstacles: sympy expressions in `x`, `y` (each meaning `expr <= 0`), or
            coefficient arrays `c[i, j]` of `x**i y**j` (rationals or floats, which are
            taken as the exact decimals they print as).
        box: `((xmin, xmax), (ymin, ymax))`.

    Returns a `CAD` (host data). Not jitted; exact algebra in sympy (see
    `docs/cad.md`). Raises `CADInputError` naming the obstacle for non-polynomial,
    constant, non-squarefree (even-multiplicity factor), empty, zero-area or
    overflowing inputs.
    """
    t0 = time.perf_counter()
    box = _check_box(box)
    (x0, x1), (y0, y1) = box
    if isinstance(obstacles, sympy.Basic) or (
            isinstance(obstacles, np.ndarray) and obstacles.ndim == 2):
        obstacles = [obstacles]
    polys = [as_poly(o, i) for i, o in enumerate(obstacles)]
    for i, p in enumerate(polys):
        if p.degree(Y) < 1:
            raise CADInputError(f"obstacle {i} ({p.as_expr()} <= 0) does not depend on y: "
                                "it is a union of vertical strips and overflows the box")
        _check_inside(p, i, box)
    for i in range(len(polys)):
        for j in range(i):
            g = sympy.gcd(polys[i], polys[j])
            if g.total_degree() > 0:
                raise CADInputError(f"obstacles {j} and {i} share the factor {g.as_expr()}")
    C = [coeff_matrix(p) for p in polys]
    my0, my1 = mpmath.mpf(sympy.N(y0, 65)), mpmath.mpf(sympy.N(y1, 65))

    crit = critical_values(projection(polys), x0, x1) if polys else []
    xs = [(x0, mpmath.mpf(sympy.N(x0, 65)))] + crit + [(x1, mpmath.mpf(sympy.N(x1, 65)))]
    K = len(xs) - 1

    # fibres over the critical values (the box sides hold no obstacle point)
    fibres = []
    for k, (ex, vx) in enumerate(xs):
        pts = [my0] + (fibre_points(C, vx, my0, my1) if 0 < k < K else []) + [my1]
        free = []
        for j in range(len(pts) - 1):
            ym = (pts[j] + pts[j + 1]) / 2
            ok = all(_mp_eval(c, vx, ym) > 0 for c in C)
            free.append(ok)
        fibres.append(Fibre(k, float(vx), ex, pts, free))

    cylinders, cells = [], []
    for k in range(K):
        a, b = xs[k][1], xs[k + 1][1]
        r = rational_between(a, b)
        secs = [Section(BOX_BOTTOM, 0, float(y0))]
        for i, p in enumerate(polys):
            q = sympy.Poly(p.as_expr().subs(X, r), Y)
            for br, v in enumerate(real_roots_in(q, y0, y1)):
                secs.append(Section(i, br, float(v)))
                secs[-1]._mp = v
        secs[0]._mp = my0
        secs.append(Section(BOX_TOP, 0, float(y1)))
        secs[-1]._mp = my1
        secs.sort(key=lambda s: s._mp)
        match_limits(secs, C, a, b, fibres[k], fibres[k + 1], my0, my1, "obstacle")
        free, cell_of, samples = [], [], []
        for j in range(len(secs) - 1):
            lo, hi = secs[j]._mp, secs[j + 1]._mp
            ys = rational_between(lo, hi)
            ok = all(p.eval((r, ys)) > 0 for p in polys)
            free.append(ok)
            samples.append((r, ys))
            if ok:
                cid = len(cells)
                cells.append(Cell(cid, k, j, j + 1, (float(r), float(ys)),
                                  (secs[j].left, secs[j + 1].left),
                                  (secs[j].right, secs[j + 1].right)))
                cell_of.append(cid)
            else:
                cell_of.append(-1)
        cylinders.append(Cylinder(k, float(a), float(b), r, secs, free, cell_of, samples))

    # adjacency through the free fibre 1-cells
    def owner(k_cyl, side, m):
        cyl = cylinders[k_cyl]
        for j in range(len(cyl.sections) - 1):
            lo = getattr(cyl.sections[j], side)
            hi = getattr(cyl.sections[j + 1], side)
            if lo <= m and m + 1 <= hi:
                return cyl.sector_cell[j]
        return -1

    faces = []
    for k in range(1, K):
        fb = fibres[k]
        for m, ok in enumerate(fb.free):
            if not ok:
                continue
            L, R = owner(k - 1, "right", m), owner(k, "left", m)
            if L < 0 or R < 0:
                continue
            t0_, t1_ = fb.points[m], fb.points[m + 1]
            fid = len(faces)
            faces.append(Face(fid, k, m, L, R, (float(t0_), float(t1_)),
                              (fb.x, float((t0_ + t1_) / 2))))
            cells[L].neighbors.append((fid, 1, R))
            cells[R].neighbors.append((fid, 0, L))

    for i, p in enumerate(polys):
        inside = any(p.eval(s) < 0 for cyl in cylinders for s in cyl.sector_sample)
        if not inside:
            raise CADInputError(f"obstacle {i} ({p.as_expr()} <= 0) has empty interior in "
                                "the box (a point, a curve or nothing): degenerate obstacle")
    n2 = sum(len(c.sector_free) for c in cylinders)
    n1 = (sum(len(c.sections) - 2 for c in cylinders)
          + sum(len(f.free) for f in fibres[1:-1]))
    n0 = sum(len(f.points) - 2 for f in fibres[1:-1])
    counts = {"critical_values": K - 1, "cells_2": n2, "free_2": len(cells),
              "cells_1": n1, "free_1": sum(sum(f.free) for f in fibres[1:-1]),
              "cells_0": n0, "faces": len(faces)}
    cad = CAD(polys, ((float(x0), float(x1)), (float(y0), float(y1))),
              [float(v) for _, v in crit], cylinders, fibres, cells, faces, counts,
              time.perf_counter() - t0)
    cad._C = C
    cad._exact_box = box
    return cad


def _mp_eval(C, x, y):
    s = mpmath.mpf(0)
    for i in range(len(C) - 1, -1, -1):
        row = mpmath.mpf(0)
        for j in range(len(C[i]) - 1, -1, -1):
            row = row * y + mpmath.mpf(C[i][j].p) / C[i][j].q
        s = s * x + row
    return s


def goal_cell(cad, goal) -> int:
    """The free cell (2-D or 3-D CAD) of the goal; `CADGoalError` if there is none."""
    c = cad.locate_exact(goal)
    if c < 0:
        d = len(goal)
        raise CADGoalError(f"goal {tuple(map(float, goal))} is not in a free {d}-cell "
                           f"(outside the box, in an obstacle, or on a critical "
                           f"{'line' if d == 2 else 'plane'} or section; move it slightly)")
    return c
