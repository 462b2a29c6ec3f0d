"""Decomposition of a 2-D free space into a face-to-face complex of convex cells.

Host-side only (numpy + shapely); nothing here is jitted.

Methods (`METHODS`):

* ``"convex"`` (default): constrained Delaunay triangulation, then
  Hertel–Mehlhorn merging into strictly convex cells (at most 4x the optimum).
* ``"triangles"``: the constrained Delaunay triangulation itself.
* ``"trapezoids"``: vertical decomposition into trapezoids (and triangles where
  a wall ends on a side of a trapezoid).

Every result satisfies the contract checked by `check_cells`.
"""

from __future__ import annotations

import numpy as np

from ..._errors import DecompositionError
from .common import (
    CONVEX_REL_TOL,
    GOAL_REL_CLEARANCE,
    add_hole,
    check_cells,
    components,
    geometry_scale,
    goal_in_cells,
    goal_point,
    _pt,
)
from .convex import convex_cells, hertel_mehlhorn, triangle_cells
from .trapezoid import ring_edges, snap_x, trapezoid_cells

__all__ = ["METHODS", "check_cells", "decompose_polygons", "hertel_mehlhorn"]

METHODS = ("convex", "triangles", "trapezoids")

_FUNCS = {"convex": convex_cells, "triangles": triangle_cells, "trapezoids": trapezoid_cells}

#: The plain decomposition is kept when the goal is at least
#: ``max(GOAL_KEEP_REL_SCALE * scale, GOAL_KEEP_REL_CLEARANCE * d)`` inside its cell
#: (``d`` = distance of the goal to the boundary of free); otherwise a goal cell is cut.
GOAL_KEEP_REL_SCALE = 1e-5
GOAL_KEEP_REL_CLEARANCE = 1e-2
#: Half-size of the goal cell relative to ``d``.
GOAL_CELL_REL_SIZE = 0.25


def _goal_cell_square(g: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    x0, x1, y0, y1 = g[0] - h, g[0] + h, g[1] - h, g[1] + h
    cell = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64) + 0.0
    return cell, cell[::-1].copy()  # (CCW cell, CW hole ring)


def _goal_cell_round(
    g: np.ndarray, h: float, vx: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Goal cell for the vertical decomposition: a strictly convex polygon inscribed
    in the circle of radius ``h`` around ``g`` with a top and a bottom vertex at
    every vertex x of the map that falls strictly inside ``(gx - h, gx + h)``, so
    walls from those vertices end at goal-cell vertices instead of inside its
    edges (plus x = gx, gx +- h/2 where no map x is near). ``h`` is shrunk until
    the x positions are well separated. ``vx`` are the (snapped) x-coordinates of
    the map's vertices. Returns (CCW cell, CW hole ring, clearance
    of the goal inside the cell)."""
    gx, gy = float(g[0]), float(g[1])
    tol = 16.0 * CONVEX_REL_TOL * scale * scale
    vx = np.unique(vx)
    for _ in range(80):
        sep = 1e-3 * h
        lo, hi = gx - h, gx + h
        req = vx[(vx > lo) & (vx < hi)]
        opt = [x for x in (gx - 0.5 * h, gx, gx + 0.5 * h)
               if req.size == 0 or np.min(np.abs(req - x)) > 0.25 * h]
        own = np.array([lo, hi, *opt])
        xs = np.unique(np.concatenate([own, req]))
        # the cell's own x must stay clear of every map x (or snapping would move
        # it), and all its x must be well apart (strict convexity)
        clear = vx.size == 0 or np.min(np.abs(own[:, None] - vx[None, :])) > sep
        if clear and np.all(np.diff(xs) > sep):
            r = np.sqrt(np.maximum(h * h - (xs - gx) ** 2, 0.0))
            r[0] = r[-1] = 0.0
            bottom = np.column_stack([xs, gy - r])
            top = np.column_stack([xs[1:-1], gy + r[1:-1]])[::-1]
            cell = np.concatenate([bottom, top]) + 0.0
            e_in = cell - np.roll(cell, 1, axis=0)
            e_out = np.roll(cell, -1, axis=0) - cell
            cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
            if np.all(cross > tol) and len(np.unique(cell, axis=0)) == len(cell):
                e = e_out
                d = (e[:, 0] * (gy - cell[:, 1]) - e[:, 1] * (gx - cell[:, 0])) / np.hypot(
                    e[:, 0], e[:, 1]
                )
                return cell, cell[::-1].copy(), float(d.min())
        h *= 0.7
    return None, None, 0.0


def decompose_polygons(free, method: str = "convex", *, goal=None) -> list[np.ndarray]:
    """Decompose a 2-D free space into strictly convex, face-to-face cells.

    Host-side, not jitted.

    Args:
        free: a valid shapely ``Polygon`` or ``MultiPolygon`` (ideally cleaned: no
            repeated points, no collinear ring vertices; ring orientation is free).
        method: one of `METHODS`: ``"convex"`` (CDT + Hertel–Mehlhorn),
            ``"triangles"`` (CDT) or ``"trapezoids"`` (vertical decomposition).
        goal: optional ``(2,)`` point strictly inside ``free``. The result then
            has the goal strictly inside exactly one cell, well away from its
            boundary: if the plain decomposition puts the goal on or near a cell
            boundary, a small goal cell centred on the goal (an axis-aligned
            square for the CDT methods; for trapezoids, a polygon inscribed in a
            circle with vertices at the x of every map vertex within its x-range,
            so that walls end at its vertices) is cut out of ``free`` as a hole,
            the rest decomposed, and the goal cell appended last.

    Returns:
        A list of ``(k, 2)`` float64 vertex arrays, ``k >= 3``, each CCW and
        strictly convex; shared edges have bitwise-identical endpoints (see
        `check_cells` for the full contract).

    Raises:
        DecompositionError: bad method or geometry, or the goal is too close to
            the boundary of ``free`` (or, for trapezoids, a tight cluster of
            distinct vertex x-coordinates lies next to the goal's x).
    """
    if method not in _FUNCS:
        raise DecompositionError(
            f"unknown decomposition method {method!r}; expected one of {METHODS}"
        )
    polys = components(free)
    if goal is not None:
        g, d = goal_point(free, goal)
    fn = _FUNCS[method]
    cells = fn(polys, free)
    if goal is None:
        return cells
    scale = geometry_scale(free)
    clr, inside = goal_in_cells(cells, g)
    keep = max(GOAL_KEEP_REL_SCALE * scale, GOAL_KEEP_REL_CLEARANCE * d)
    if inside.size == 1 and clr[inside[0]] >= keep:
        return cells
    need = GOAL_REL_CLEARANCE * scale
    h = GOAL_CELL_REL_SIZE * d
    if method == "trapezoids":
        s, _ = ring_edges(polys)
        cell, ring, clearance = _goal_cell_round(g, h, snap_x(s[:, 0], scale), scale)
    else:
        cell, ring = _goal_cell_square(g, h)
        clearance = h
    if not clearance >= need:
        raise DecompositionError(
            f"goal {_pt(g)} is too close to the boundary of free (distance {d:.3e}) "
            f"{'or to a cluster of vertex x-coordinates ' if method == 'trapezoids' else ''}"
            f"to fit a goal cell with clearance >= {need:.3e}"
        )
    cells = fn(add_hole(polys, g, ring), free)
    cells.append(cell)
    return cells
