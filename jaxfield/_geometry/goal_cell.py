"""A new goal on an existing 2-D complex: the goal cell, without decomposing again.

Host side (numpy + shapely), not jitted. `place_goal(cx, goal)` follows the rule
`decompose_polygons(..., goal=...)` applies to a fresh decomposition:

* the goal lies strictly inside exactly one cell, at least
  `max(GOAL_KEEP_REL_SCALE * scale, GOAL_KEEP_REL_CLEARANCE * d)` from its
  boundary (`d` = the goal's distance to the free-space boundary, `scale` = the
  diagonal of the bounding box): the complex is kept and that cell is the goal
  cell (the field's regions of influence there are the cones from the goal over
  its faces, the goal cell's star);
* otherwise a goal cell is cut out: the axis-aligned square of half size
  `GOAL_CELL_REL_SIZE * d` centred on the goal, as the decomposition cuts it. Only
  the cells that meet the square are re-decomposed (their union with the square as
  a hole, by the constrained Delaunay triangulation, merged into convex cells
  unless the complex is made of triangles); the other cells keep their vertices,
  faces and order, and the new cells and then the goal cell are appended. Every
  edge on the border of the re-decomposed region is kept exactly (bitwise), so the
  result is face-to-face; this is checked, not assumed.

The free space is the union of the cells: nothing here needs the `Environment`.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import shapely

from .._errors import DecompositionError, GoalError
from .complex import CellComplex, row_keys
from .decompose import (
    GOAL_CELL_REL_SIZE,
    GOAL_KEEP_REL_CLEARANCE,
    GOAL_KEEP_REL_SCALE,
    _goal_cell_square,
)
from .decompose.common import GOAL_REL_CLEARANCE, goal_in_cells
from .decompose.convex import convex_cells, triangle_cells

__all__ = ["GoalPlacement", "place_goal"]


@dataclass(frozen=True, eq=False)
class GoalPlacement:
    """Where a goal went (host side).

    Attributes:
        complex: the complex with the goal strictly inside its cell `goal_cell`
            (the input complex itself when nothing was split).
        goal_cell: index of the goal's cell in `complex`.
        old_to_new: `(C_old,)` new index of every input cell, -1 for the cells
            that were re-decomposed.
        replaced: indices (input numbering) of the re-decomposed cells; empty when
            nothing was split.
        added: how many cells replace them (the goal cell included, last).
        half_size: half size of the square goal cell (0 when nothing was split).
    """

    complex: CellComplex
    goal_cell: int
    old_to_new: np.ndarray
    replaced: np.ndarray
    added: int
    half_size: float

    @property
    def split(self) -> bool:
        return self.replaced.size > 0


class _Facts:
    """What `place_goal` needs of a complex on every call, computed once per complex
    (column by column: numpy reduces an `(N, 2)` array along axis 0 ~100x slower)."""

    def __init__(self, cx: CellComplex):
        x, y = cx.vertex[:, 0], cx.vertex[:, 1]
        self.lo = np.array([x.min(), y.min()])
        self.hi = np.array([x.max(), y.max()])
        self.scale = float(np.hypot(*(self.hi - self.lo)))
        s = cx.vertex_start[:-1]
        self.box_lo = np.stack([np.minimum.reduceat(x, s), np.minimum.reduceat(y, s)], 1)
        self.box_hi = np.stack([np.maximum.reduceat(x, s), np.maximum.reduceat(y, s)], 1)
        b = np.flatnonzero(cx.face_neighbor < 0)
        self.seg_a = cx.vertex[b]
        self.seg_ab = cx.vertex[cx._next_vertex[b]] - self.seg_a
        self.seg_len2 = np.maximum(np.einsum("kd,kd->k", self.seg_ab, self.seg_ab), 1e-300)


_FACTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _facts(cx: CellComplex) -> _Facts:
    f = _FACTS.get(cx)
    if f is None:
        f = _FACTS[cx] = _Facts(cx)
    return f


def boundary_distance(cx: CellComplex, point) -> float:
    """Distance of `point` to the free-space boundary of a 2-D complex: its faces
    with no cell across them (numpy, one pass over the boundary faces)."""
    f = _facts(cx)
    if f.seg_a.shape[0] == 0:
        return np.inf
    ap = np.asarray(point, dtype=np.float64) - f.seg_a
    t = np.clip((ap[:, 0] * f.seg_ab[:, 0] + ap[:, 1] * f.seg_ab[:, 1]) / f.seg_len2, 0.0, 1.0)
    qx = ap[:, 0] - t * f.seg_ab[:, 0]
    qy = ap[:, 1] - t * f.seg_ab[:, 1]
    return float(np.sqrt(np.min(qx * qx + qy * qy)))


def _edge_keys(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """One bitwise key per directed edge a[i] -> b[i] (-0.0 normalised)."""
    return row_keys(np.concatenate([a, b], axis=1))


def _rows(cx: CellComplex, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vertex rows of `cells`, concatenated, and the vertex count of each."""
    counts = np.diff(cx.vertex_start)[cells]
    first = np.cumsum(counts) - counts
    return np.repeat(cx.vertex_start[cells] - first, counts) + np.arange(counts.sum()), counts


def _cell_vertices(cx: CellComplex, cells: np.ndarray) -> list[np.ndarray]:
    rows, counts = _rows(cx, cells)
    return np.split(cx.vertex[rows], np.cumsum(counts)[:-1])


def _cell_polygons(cx: CellComplex, cells: np.ndarray) -> np.ndarray:
    """shapely Polygons of a few cells."""
    rows, counts = _rows(cx, cells)
    owner = np.repeat(np.arange(cells.size), counts)
    return shapely.polygons(shapely.linearrings(cx.vertex[rows], indices=owner))


def _touched(cx: CellComplex, g: np.ndarray, h: float) -> np.ndarray:
    """Cells meeting the closed square of half size h around g (sorted indices)."""
    f = _facts(cx)
    lo, hi = f.box_lo, f.box_hi
    cand = np.flatnonzero((lo[:, 0] <= g[0] + h) & (lo[:, 1] <= g[1] + h)
                          & (hi[:, 0] >= g[0] - h) & (hi[:, 1] >= g[1] - h))
    if cand.size == 0:
        return cand
    sq = shapely.box(g[0] - h, g[1] - h, g[0] + h, g[1] + h)
    return cand[shapely.intersects(_cell_polygons(cx, cand), sq)]


def _closed_inside(cx: CellComplex, touched: np.ndarray, closed) -> list[tuple[int, int]]:
    """Closed faces (input numbering) whose two cells are both re-decomposed."""
    mask = np.zeros(cx.n_cells, dtype=bool)
    mask[touched] = True
    out = []
    for c, j in closed:
        m = int(cx.face_neighbor[cx.face_start[c] + j])
        if mask[c] and m >= 0 and mask[m]:
            out.append((int(c), int(j)))
    return out


def place_goal(cx: CellComplex, goal, *, closed=()) -> GoalPlacement:
    """Put `goal` strictly inside one cell of the 2-D complex `cx` (see the module
    docstring); host side, not jitted.

    `closed`: faces `(cell, face)` of `cx` that are closed doors; the goal cell is
    never cut across one (the square is shrunk, by 4x at a time, until no closed
    face lies between two re-decomposed cells).

    Raises `GoalError` when the goal is not a finite point, lies outside the free
    space (the union of the cells) or on its boundary, is too close to the
    boundary for a goal cell, or sits on a closed face.
    """
    if cx.dim != 2:
        raise ValueError(f"place_goal needs a 2-D complex, this one is {cx.dim}-D")
    g = np.asarray(goal, dtype=np.float64).reshape(-1)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise GoalError(f"goal must be a finite point (x, y), got {np.asarray(goal).tolist()}")
    scale = _facts(cx).scale
    tol = 1e-9 * scale  # the environment's length tolerance (TOL_REL * diameter)
    slack = cx.slack(g[None])[0]
    if not np.min(slack) <= tol:
        raise GoalError(f"goal {tuple(g.tolist())} is outside the free space")
    d = boundary_distance(cx, g)
    if d < tol:
        raise GoalError(f"goal {tuple(g.tolist())} is on the free-space boundary "
                        f"(distance {d:.3g} < tol {tol:.3g})")
    # the decomposition's own test, on the few cells near the goal
    near = np.flatnonzero(slack <= tol)
    clr, inside = goal_in_cells(_cell_vertices(cx, near), g)
    keep = max(GOAL_KEEP_REL_SCALE * scale, GOAL_KEEP_REL_CLEARANCE * d)
    if inside.size == 1 and clr[inside[0]] >= keep:
        return GoalPlacement(cx, int(near[inside[0]]), np.arange(cx.n_cells),
                             np.zeros(0, dtype=np.int64), 0, 0.0)
    if not np.array_equal(cx.face_start, cx.vertex_start):
        raise DecompositionError("place_goal: a 2-D complex with face j = edge j of each cell "
                                 "(from CellComplex.from_polygons) is needed to cut a goal cell")
    need = GOAL_REL_CLEARANCE * scale
    h = GOAL_CELL_REL_SIZE * d
    closed = [(int(c), int(j)) for c, j in closed]
    while True:
        if not h >= need:
            raise GoalError(
                f"goal {tuple(g.tolist())} is too close to the boundary of the free space "
                f"(distance {d:.3e}) or to a closed face to fit a goal cell with clearance "
                f">= {need:.3e}")
        touched = _touched(cx, g, h)
        if not _closed_inside(cx, touched, closed):
            break
        h *= 0.25
    return _split(cx, g, h, touched, scale)


def _split(cx: CellComplex, g: np.ndarray, h: float, touched: np.ndarray, scale: float):
    region = shapely.union_all(_cell_polygons(cx, touched))
    if not isinstance(region, shapely.Polygon):
        raise DecompositionError(f"place_goal: the cells around the goal {tuple(g.tolist())} do "
                                 f"not form one polygon ({region.geom_type})")
    cell, ring = _goal_cell_square(g, h)
    holes = [np.asarray(r.coords) for r in region.interiors] + [ring]
    area = shapely.Polygon(np.asarray(region.exterior.coords), holes)
    if not area.is_valid:  # pragma: no cover - the square lies well inside the region
        raise DecompositionError(f"place_goal: could not cut a goal cell around "
                                 f"{tuple(g.tolist())}: {shapely.is_valid_reason(area)}")
    # the tolerances of the decomposition are relative to the whole map (its bounds)
    f = _facts(cx)
    frame = shapely.box(f.lo[0], f.lo[1], f.hi[0], f.hi[1])
    fn = triangle_cells if cx.method == "triangles" else convex_cells
    new_cells = list(fn([area], frame)) + [cell]
    ncx = CellComplex.from_polygons(new_cells, method=cx.method, check=False)

    C = cx.n_cells
    gone = np.zeros(C, dtype=bool)
    gone[touched] = True
    fc = cx.face_cell
    nb = cx.face_neighbor
    # the border of the region: faces of re-decomposed cells with no re-decomposed
    # cell across them; the new cells must have exactly these edges on their border
    border = np.flatnonzero(gone[fc] & ~((nb >= 0) & gone[np.maximum(nb, 0)]))
    nxt = cx._next_vertex
    k_old = _edge_keys(cx.vertex[border], cx.vertex[nxt[border]])
    nrows = np.flatnonzero(ncx.face_neighbor < 0)
    k_new = _edge_keys(ncx.vertex[nrows], ncx.vertex[ncx._next_vertex[nrows]])
    o_old, o_new = np.argsort(k_old), np.argsort(k_new)
    if k_old.size != k_new.size or not np.array_equal(k_old[o_old], k_new[o_new]):
        raise DecompositionError(
            f"place_goal: the re-decomposed cells around the goal {tuple(g.tolist())} do not "
            "keep the border of the region edge for edge")
    border, nrows = border[o_old], nrows[o_new]  # matched pairs, row for row

    kept = np.flatnonzero(~gone)
    K = kept.size
    old_to_new = np.full(C, -1, dtype=np.int64)
    old_to_new[kept] = np.arange(K)
    rows = np.flatnonzero(~gone[fc])
    new_nb = np.where(nb[rows] >= 0, old_to_new[np.maximum(nb[rows], 0)], -1)
    new_nbf = cx.face_neighbor_face[rows].copy()
    add_nb = np.where(ncx.face_neighbor >= 0, ncx.face_neighbor + K, -1)
    add_nbf = ncx.face_neighbor_face.copy()
    # the kept cells across the border <-> the new cells
    outer = nb[border]
    across = outer >= 0
    b_rows, n_rows = border[across], nrows[across]
    m, mj = outer[across], cx.face_neighbor_face[b_rows]
    pos = np.searchsorted(rows, cx.face_start[m] + mj)  # the kept cell's row in `rows`
    new_nb[pos] = K + ncx.face_cell[n_rows]
    new_nbf[pos] = ncx.face_local[n_rows]
    add_nb[n_rows] = old_to_new[m]
    add_nbf[n_rows] = mj
    counts = np.concatenate([cx.face_counts[kept], ncx.face_counts])
    start = np.concatenate([[0], np.cumsum(counts)])
    out = CellComplex(
        face_start=start,
        face_normal=np.concatenate([cx.face_normal[rows], ncx.face_normal]),
        face_offset=np.concatenate([cx.face_offset[rows], ncx.face_offset]),
        face_neighbor=np.concatenate([new_nb, add_nb]),
        face_neighbor_face=np.concatenate([new_nbf, add_nbf]),
        vertex_start=start.copy(),
        vertex=np.concatenate([cx.vertex[rows], ncx.vertex]),
        method=cx.method,
    )
    return GoalPlacement(out, out.n_cells - 1, old_to_new, touched.astype(np.int64),
                         ncx.n_cells, float(h))
