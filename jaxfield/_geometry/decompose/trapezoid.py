"""Vertical (trapezoidal) decomposition.

Host-side only (numpy + shapely); nothing here is jitted.

1. Slabs: the distinct vertex x-coordinates ``xs`` cut the plane into slabs. In
   each slab the non-vertical ring edges spanning it are sorted by their y at the
   slab's mid x; consecutive pairs (0,1), (2,3), ... bound the free intervals
   (rings do not cross, so parity holds).
2. Merging: a free interval bounded by the same two edges in consecutive slabs
   continues across the slab line (no vertex lies on that wall), so the run is
   one trapezoid. What remains is the classical vertical decomposition: walls
   only where a vertex sees up or down.
3. Corners are computed with ONE function `_y_at`, which returns the stored
   endpoint y when x is an endpoint x, so a point shared by cells is bitwise
   identical however it is computed.
4. T-junctions: on every vertical line, all trapezoid corners are collected; a
   trapezoid side containing other corners strictly inside is split by a ladder
   between its left and right chains into strictly convex trapezoids (when both
   chains advance) and triangles (when one does). Pieces never have three
   collinear vertices, so no straight angle appears.

Cost: O(I log I) numpy work for I edge-slab incidences (O(n^2) in the worst case,
e.g. long edges spanning many slabs, typically ~O(n sqrt n)), plus a Python loop
over the trapezoids that need splitting.
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon

from ..._errors import DecompositionError
from .common import geometry_scale, normalise_zero

__all__ = ["SNAP_REL_TOL", "ring_edges", "snap_x", "trapezoid_cells"]

#: Vertex x-coordinates closer than ``SNAP_REL_TOL * scale`` are snapped to the
#: smallest of their cluster before slabbing, so that no slab is a sliver (a
#: sliver slab gives trapezoids with near-straight angles and unreliable edge
#: order). The shift is far below the checker's boundary tolerance.
SNAP_REL_TOL = 1e-10


def snap_x(x: np.ndarray, scale: float) -> np.ndarray:
    """Snap each value of ``x`` to the smallest value of its cluster, clusters being
    runs of sorted distinct values within ``SNAP_REL_TOL * scale`` of the run's
    first value. Isolated values are returned unchanged (bitwise)."""
    x = np.asarray(x, dtype=np.float64)
    u = np.unique(x)
    tol = SNAP_REL_TOL * scale
    rep = u.copy()
    if u.size > 1 and np.any(np.diff(u) <= tol):
        r = u[0]
        for i in range(1, len(u)):
            if u[i] - r <= tol:
                rep[i] = r
            else:
                r = u[i]
    return rep[np.searchsorted(u, x)]


def ring_edges(polys: list[Polygon]) -> tuple[np.ndarray, np.ndarray]:
    """All ring edges of all components as (start, end) arrays of shape (E, 2)."""
    starts, ends = [], []
    for p in polys:
        for ring in [p.exterior, *p.interiors]:
            c = normalise_zero(np.asarray(ring.coords))
            starts.append(c[:-1])
            ends.append(c[1:])
    return np.concatenate(starts), np.concatenate(ends)


def _y_at(ax, ay, bx, by, x):
    """y of the non-vertical edge (a, b) (``ax < bx``) at ``x``; exact at endpoints."""
    with np.errstate(invalid="ignore", divide="ignore"):
        y = ay + (by - ay) * ((x - ax) / (bx - ax))
    y = np.where(x == ax, ay, np.where(x == bx, by, y))
    return y + 0.0


def _ladder(xl, left, xr, right):
    """Split the trapezoid with left chain ``left`` (ascending y on ``x = xl``) and
    right chain ``right`` (on ``x = xr``) into strictly convex CCW pieces."""
    out = []
    i = j = 0
    m, n = len(left) - 1, len(right) - 1
    while i < m or j < n:
        if i < m and j < n and max(left[i], right[j]) < min(left[i + 1], right[j + 1]):
            out.append(((xl, left[i]), (xr, right[j]), (xr, right[j + 1]), (xl, left[i + 1])))
            i += 1
            j += 1
        elif j >= n or (i < m and left[i + 1] <= right[j + 1]):
            out.append(((xl, left[i]), (xr, right[j]), (xl, left[i + 1])))
            i += 1
        else:
            out.append(((xl, left[i]), (xr, right[j]), (xr, right[j + 1])))
            j += 1
    return [np.array(c, dtype=np.float64) for c in out]


def trapezoid_cells(polys: list[Polygon], free=None) -> list[np.ndarray]:
    """``method="trapezoids"``: vertical decomposition (see the module docstring)."""
    s, e = ring_edges(polys)
    scale = geometry_scale(free if free is not None else polys[0])
    s[:, 0] = snap_x(s[:, 0], scale)
    e[:, 0] = snap_x(e[:, 0], scale)
    nonvert = s[:, 0] != e[:, 0]
    s, e = s[nonvert], e[nonvert]
    swap = s[:, 0] > e[:, 0]
    A = np.where(swap[:, None], e, s)
    B = np.where(swap[:, None], s, e)
    ax, ay, bx, by = A[:, 0], A[:, 1], B[:, 0], B[:, 1]
    xs = np.unique(np.concatenate([ax, bx]))
    ia = np.searchsorted(xs, ax)
    ib = np.searchsorted(xs, bx)
    span = ib - ia
    E = len(ax)

    # 1. edge-slab incidences, sorted by (slab, y at the slab's mid x)
    edge = np.repeat(np.arange(E), span)
    first = np.repeat(np.cumsum(span) - span, span)
    slab = ia[edge] + (np.arange(len(edge)) - first)
    xm = 0.5 * (xs[slab] + xs[slab + 1])
    ym = _y_at(ax[edge], ay[edge], bx[edge], by[edge], xm)
    order = np.lexsort((ym, slab))
    lo_i, hi_i = order[0::2], order[1::2]
    if len(order) % 2 or np.any(slab[lo_i] != slab[hi_i]):
        raise DecompositionError(
            "trapezoidal decomposition: odd number of edges over a slab (rings cross or "
            "the polygon is invalid)"
        )
    lo, hi, sl = edge[lo_i], edge[hi_i], slab[lo_i]

    # 2. merge runs of the same (lo, hi) pair over consecutive slabs
    key = lo.astype(np.int64) * E + hi
    o = np.lexsort((sl, key))
    key, sl, lo, hi = key[o], sl[o], lo[o], hi[o]
    brk = np.ones(len(key), dtype=bool)
    brk[1:] = (key[1:] != key[:-1]) | (sl[1:] != sl[:-1] + 1)
    starts = np.flatnonzero(brk)
    ends = np.append(starts[1:], len(key)) - 1
    lo, hi = lo[starts], hi[starts]
    xl, xr = xs[sl[starts]], xs[sl[ends] + 1]

    # 3. corners
    def y(ed, x):
        return _y_at(ax[ed], ay[ed], bx[ed], by[ed], x)

    bl, tl, br, tr = y(lo, xl), y(hi, xl), y(lo, xr), y(hi, xr)
    if np.any(tl < bl) or np.any(tr < br) or np.any((tl == bl) & (tr == br)):
        raise DecompositionError(
            "trapezoidal decomposition: edges cross or touch inside a slab (invalid polygon)"
        )

    # 4. T-junctions: rank of every corner among the corners on its vertical line
    K = len(lo)
    pts = np.concatenate(
        [np.column_stack([xl, bl]), np.column_stack([xl, tl]),
         np.column_stack([xr, br]), np.column_stack([xr, tr])]
    )
    uniq, inv = np.unique(pts, axis=0, return_inverse=True)
    inv = inv.reshape(4, K)
    r_bl, r_tl, r_br, r_tr = inv
    split = (r_tl - r_bl > 1) | (r_tr - r_br > 1)

    cells: list[np.ndarray] = []
    plain = np.flatnonzero(~split)
    quad = np.stack(
        [np.column_stack([xl, bl]), np.column_stack([xr, br]),
         np.column_stack([xr, tr]), np.column_stack([xl, tl])], axis=1
    )
    left_apex = tl == bl
    right_apex = tr == br
    for k in plain.tolist():
        if left_apex[k]:
            cells.append(quad[k, :3].copy())
        elif right_apex[k]:
            cells.append(quad[k, [0, 1, 3]].copy())
        else:
            cells.append(quad[k].copy())
    uy = uniq[:, 1]
    for k in np.flatnonzero(split).tolist():
        left = uy[r_bl[k] : r_tl[k] + 1].tolist()
        right = uy[r_br[k] : r_tr[k] + 1].tolist()
        cells.extend(_ladder(float(xl[k]), left, float(xr[k]), right))
    return cells
