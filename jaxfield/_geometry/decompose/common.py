"""Shared helpers of the 2-D decompositions: input normalisation, tolerances,
the cell checker and the goal-cell construction.

Host-side only (numpy + shapely); nothing here is jitted.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Point, Polygon

from ..._errors import DecompositionError

__all__ = [
    "CONVEX_REL_TOL",
    "GOAL_REL_CLEARANCE",
    "check_cells",
    "components",
    "geometry_scale",
    "goal_in_cells",
    "normalise_zero",
]

#: Cross products of consecutive cell edges must exceed ``CONVEX_REL_TOL * scale**2``
#: (``scale`` = diagonal of the bounding box of the free space).
CONVEX_REL_TOL = 1e-12
#: The goal must lie at least ``GOAL_REL_CLEARANCE * scale`` inside its cell.
GOAL_REL_CLEARANCE = 1e-6
#: A vertex closer than ``TJUNCTION_REL_TOL * scale`` to the interior of an edge of
#: another cell is a T-junction.
TJUNCTION_REL_TOL = 1e-12
#: Relative tolerance on areas (sum of cells, union, symmetric difference).
AREA_REL_TOL = 1e-9
#: Distance (relative to scale) within which an unmatched edge counts as boundary.
BOUNDARY_REL_TOL = 1e-9


def _pt(p) -> tuple[float, ...]:
    """A point as a tuple of Python floats (for messages)."""
    return tuple(float(v) for v in np.asarray(p).reshape(-1))


def normalise_zero(a: np.ndarray) -> np.ndarray:
    """Return a float64 copy with ``-0.0`` replaced by ``0.0`` (so that value-equal
    coordinates are also bitwise equal)."""
    return np.asarray(a, dtype=np.float64) + 0.0


def components(free) -> list[Polygon]:
    """The non-empty polygon components of ``free`` (Polygon or MultiPolygon)."""
    if isinstance(free, Polygon):
        polys = [free]
    elif isinstance(free, MultiPolygon):
        polys = list(free.geoms)
    else:
        raise DecompositionError(
            f"free space must be a shapely Polygon or MultiPolygon, got {type(free).__name__}"
        )
    polys = [p for p in polys if not p.is_empty]
    if not polys:
        raise DecompositionError("free space is empty")
    for i, p in enumerate(polys):
        if not p.is_valid:
            reason = shapely.is_valid_reason(p)
            raise DecompositionError(f"free space component {i} is not a valid polygon: {reason}")
        if not p.area > 0:
            raise DecompositionError(f"free space component {i} has zero area")
    coords = shapely.get_coordinates(shapely.MultiPolygon(polys) if len(polys) > 1 else polys[0])
    if not np.all(np.isfinite(coords)):
        raise DecompositionError("free space has non-finite coordinates")
    return polys


def geometry_scale(free) -> float:
    """Diagonal of the bounding box of ``free``: the length unit of every tolerance."""
    x0, y0, x1, y1 = free.bounds
    return float(np.hypot(x1 - x0, y1 - y0))


def _flatten(cells):
    """Concatenate cells into one vertex array with next/prev indices."""
    arrs = []
    for i, c in enumerate(cells):
        a = np.asarray(c)
        if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 3:
            raise DecompositionError(
                f"cell {i}: expected a (k, 2) vertex array with k >= 3, got shape {a.shape}"
            )
        if a.dtype != np.float64:
            raise DecompositionError(f"cell {i}: expected float64 vertices, got {a.dtype}")
        if not np.all(np.isfinite(a)):
            raise DecompositionError(f"cell {i}: non-finite vertex coordinates")
        arrs.append(a)
    counts = np.array([len(a) for a in arrs], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    V = np.ascontiguousarray(np.concatenate(arrs, axis=0))
    cell_of = np.repeat(np.arange(len(arrs)), counts)
    start = offsets[cell_of]
    local = np.arange(len(V)) - start
    k = counts[cell_of]
    nxt = start + (local + 1) % k
    prv = start + (local - 1) % k
    return V, counts, offsets, cell_of, local, nxt, prv


def _signed_clearance(V, nxt, offsets, p):
    """Per cell: min over edges of the signed distance of ``p`` to the edge line
    (positive on the left, i.e. inside a CCW cell)."""
    e = V[nxt] - V
    length = np.hypot(e[:, 0], e[:, 1])
    d = (e[:, 0] * (p[1] - V[:, 1]) - e[:, 1] * (p[0] - V[:, 0])) / length
    return np.minimum.reduceat(d, offsets[:-1])


def goal_in_cells(cells, goal) -> tuple[np.ndarray, np.ndarray]:
    """For convex CCW cells: ``(clearance per cell, indices of cells with clearance > 0)``."""
    V, counts, offsets, cell_of, local, nxt, prv = _flatten(cells)
    clr = _signed_clearance(V, nxt, offsets, np.asarray(goal, dtype=np.float64))
    return clr, np.flatnonzero(clr > 0)


def _row_bytes(a: np.ndarray) -> list[bytes]:
    a = np.ascontiguousarray(a, dtype=np.float64)
    w = a.shape[1] * 8
    buf = a.tobytes()
    return [buf[i : i + w] for i in range(0, len(buf), w)]


def _off_boundary(free, p0: np.ndarray, p1: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the segments (p0[i], p1[i]) that do not lie within ``tol`` of the
    boundary of ``free``."""
    rings = []
    for poly in components(free):
        rings.extend([poly.exterior, *poly.interiors])
    rc = [np.asarray(r.coords) for r in rings]
    bseg = np.concatenate([np.stack([c[:-1], c[1:]], axis=1) for c in rc])
    blines = shapely.linestrings(bseg)
    tree = shapely.STRtree(blines)
    segs = shapely.linestrings(np.stack([p0, p1], axis=1))
    qi, bi = tree.query(segs, predicate="dwithin", distance=tol)
    # A segment whose two endpoints are within tol of one straight boundary
    # segment lies entirely within tol of it (convexity of the tol-neighbourhood).
    ok = (shapely.distance(shapely.points(p0[qi]), blines[bi]) <= tol) & (
        shapely.distance(shapely.points(p1[qi]), blines[bi]) <= tol
    )
    covered = np.zeros(len(p0), dtype=bool)
    covered[qi[ok]] = True
    rest = np.flatnonzero(~covered)
    if rest.size:  # e.g. an edge running along two collinear ring edges
        zone = shapely.buffer(shapely.union_all([r for r in rings]), tol)
        shapely.prepare(zone)
        rest = rest[~shapely.covers(zone, segs[rest])]
    return rest


def check_cells(free, cells, goal=None) -> None:
    """Check that ``cells`` is a valid face-to-face convex decomposition of ``free``.

    Host-side, not jitted. Raises `DecompositionError` naming the first offending
    cell (by index) and the violated property; returns ``None`` when all hold:

    1. every cell is a ``(k, 2)`` float64 array, ``k >= 3``, counter-clockwise and
       strictly convex (cross product of consecutive edges
       ``> CONVEX_REL_TOL * scale**2``), winds once, has positive area and no
       repeated vertex;
    2. cells have disjoint interiors and their union is ``free`` (areas agree to
       ``AREA_REL_TOL`` relative);
    3. face-to-face: each directed edge occurs once; an edge either has its exact
       (bitwise) reverse in exactly one other cell or lies on the boundary of
       ``free``; no vertex lies in the interior of another cell's edge;
    4. if ``goal`` is given it lies strictly inside exactly one cell, at least
       ``GOAL_REL_CLEARANCE * scale`` from that cell's boundary.

    ``scale`` is the diagonal of the bounding box of ``free``.
    """
    components(free)  # validates the type / emptiness
    scale = geometry_scale(free)
    cells = list(cells)
    if not cells:
        raise DecompositionError("no cells")
    V, counts, offsets, cell_of, local, nxt, prv = _flatten(cells)

    # ---- 1. CCW, strictly convex, winds once, no repeated vertices -------------
    e_in = V - V[prv]
    e_out = V[nxt] - V
    cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
    dot = e_in[:, 0] * e_out[:, 0] + e_in[:, 1] * e_out[:, 1]
    tol = CONVEX_REL_TOL * scale * scale
    bad = np.flatnonzero(~(cross > tol))
    if bad.size:
        i = bad[0]
        c, j = cell_of[i], local[i]
        if not np.any(e_out[i]) or not np.any(e_in[i]):
            what = "repeated consecutive vertex"
        elif cross[i] < -tol:
            what = "clockwise turn (reflex angle or clockwise orientation)"
        else:
            what = "straight angle (consecutive edges collinear within tolerance)"
        raise DecompositionError(
            f"cell {c}: not strictly convex at vertex {j} {_pt(V[i])}: {what} "
            f"(cross={cross[i]:.3e}, tol={tol:.3e})"
        )
    turning = np.add.reduceat(np.arctan2(cross, dot), offsets[:-1])
    bad = np.flatnonzero(np.abs(turning - 2 * np.pi) > 1e-6)
    if bad.size:
        c = bad[0]
        raise DecompositionError(
            f"cell {c}: total turning {turning[c]:.6f} != 2*pi (polygon winds more than once)"
        )
    keyed = np.column_stack([cell_of.astype(np.float64), V])
    if len(np.unique(keyed, axis=0)) != len(V):
        _, first, cnt = np.unique(keyed, axis=0, return_index=True, return_counts=True)
        c = int(keyed[first[np.flatnonzero(cnt > 1)[0]], 0])
        raise DecompositionError(f"cell {c}: repeated vertex")
    x, y = V[:, 0], V[:, 1]
    areas = 0.5 * np.add.reduceat(x * y[nxt] - x[nxt] * y, offsets[:-1])
    bad = np.flatnonzero(~(areas > 0))
    if bad.size:
        raise DecompositionError(f"cell {bad[0]}: non-positive area {areas[bad[0]]:.3e}")

    # ---- 3. face-to-face -----------------------------------------------------
    fw = np.concatenate([V, V[nxt]], axis=1)
    rv = np.concatenate([V[nxt], V], axis=1)
    fkeys = _row_bytes(fw)
    rkeys = _row_bytes(rv)
    index: dict[bytes, int] = {}
    for i, k in enumerate(fkeys):
        j = index.setdefault(k, i)
        if j != i:
            raise DecompositionError(
                f"cell {cell_of[i]}: edge {local[i]} {_pt(V[i])}->{_pt(V[nxt[i]])} is also "
                f"edge {local[j]} of cell {cell_of[j]} in the same direction (overlapping cells)"
            )
    match = np.array([index.get(k, -1) for k in rkeys], dtype=np.int64)
    same = np.flatnonzero((match >= 0) & (cell_of[np.maximum(match, 0)] == cell_of))
    if same.size:
        i = same[0]
        raise DecompositionError(f"cell {cell_of[i]}: edge {local[i]} is traversed both ways")
    unmatched = np.flatnonzero(match < 0)
    if unmatched.size:
        off = _off_boundary(free, V[unmatched], V[nxt[unmatched]], BOUNDARY_REL_TOL * scale)
        if off.size:
            i = unmatched[off[0]]
            raise DecompositionError(
                f"cell {cell_of[i]}: edge {local[i]} {_pt(V[i])}->{_pt(V[nxt[i]])} is neither "
                "on the boundary of free nor (bitwise, reversed) an edge of another cell"
            )
    # T-junctions: a vertex within tolerance of an edge that is not one of its endpoints.
    uniq, first = np.unique(V, axis=0, return_index=True)
    tree = shapely.STRtree(shapely.linestrings(np.stack([V, V[nxt]], axis=1)))
    pi, ei = tree.query(
        shapely.points(uniq), predicate="dwithin", distance=TJUNCTION_REL_TOL * scale
    )
    if pi.size:
        bits = uniq.view(np.int64)
        vb = V.view(np.int64)
        at_start = np.all(bits[pi] == vb[ei], axis=1)
        at_end = np.all(bits[pi] == vb[nxt[ei]], axis=1)
        bad = np.flatnonzero(~(at_start | at_end))
        if bad.size:
            p, e = pi[bad[0]], ei[bad[0]]
            raise DecompositionError(
                f"cell {cell_of[first[p]]}: vertex {_pt(uniq[p])} lies on edge {local[e]} of "
                f"cell {cell_of[e]} without being one of its endpoints (T-junction or "
                "near-coincident vertices)"
            )

    # ---- 2. disjoint interiors, union == free ----------------------------------
    area_free = float(free.area)
    atol = AREA_REL_TOL * area_free
    total = float(areas.sum())
    polys = shapely.polygons(shapely.linearrings(V, indices=cell_of))
    if abs(total - area_free) > atol:
        raise DecompositionError(
            f"cells do not tile the free space: sum of cell areas {total!r} != area of free "
            f"{area_free!r}"
        )
    union = shapely.union_all(polys)
    sym = float(shapely.area(shapely.symmetric_difference(union, free)))
    if sym > atol or abs(float(union.area) - total) > atol:
        outside = shapely.area(shapely.difference(polys, free))
        bad = np.flatnonzero(outside > atol)
        if bad.size:
            raise DecompositionError(
                f"cell {bad[0]}: area {outside[bad[0]]:.3e} of it lies outside the free space"
            )
        tree = shapely.STRtree(polys)
        a, b = tree.query(polys, predicate="intersects")
        keep = a < b
        a, b = a[keep], b[keep]
        ov = shapely.area(shapely.intersection(polys[a], polys[b]))
        k = np.flatnonzero(ov > atol)
        if k.size:
            raise DecompositionError(
                f"cell {a[k[0]]}: interior overlaps cell {b[k[0]]} (area {ov[k[0]]:.3e})"
            )
        raise DecompositionError(
            f"cells do not tile the free space: symmetric difference area {sym:.3e}"
        )

    # ---- 4. goal ---------------------------------------------------------------
    if goal is not None:
        g = np.asarray(goal, dtype=np.float64)
        if g.shape != (2,) or not np.all(np.isfinite(g)):
            raise DecompositionError(f"goal must be a finite (2,) point, got {goal!r}")
        clr = _signed_clearance(V, nxt, offsets, g)
        inside = np.flatnonzero(clr > 0)
        if inside.size != 1:
            raise DecompositionError(
                f"goal {_pt(g)} lies strictly inside {inside.size} cells "
                f"({inside[:5].tolist()}), expected exactly one"
            )
        c = inside[0]
        need = GOAL_REL_CLEARANCE * scale
        if clr[c] < need:
            raise DecompositionError(
                f"cell {c}: goal {_pt(g)} is only {clr[c]:.3e} from the cell boundary "
                f"(< {need:.3e})"
            )


def goal_point(free, goal) -> tuple[np.ndarray, float]:
    """Validate ``goal`` (finite (2,), strictly inside ``free``); return it and its
    distance to the boundary of ``free``."""
    g = np.asarray(goal, dtype=np.float64)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise DecompositionError(f"goal must be a finite (2,) point, got {goal!r}")
    pt = Point(g)
    if not free.contains(pt):
        raise DecompositionError(f"goal {_pt(g)} is not strictly inside the free space")
    return g, float(free.boundary.distance(pt))


def add_hole(polys: list[Polygon], goal: np.ndarray, ring: np.ndarray) -> list[Polygon]:
    """Add the (CW) ``ring`` as a hole of the component containing ``goal``.

    The ring coordinates are passed through unchanged (no overlay), so the goal
    cell built from the same array shares its vertices bitwise."""
    pt = Point(goal)
    out = []
    for p in polys:
        if p.contains(pt):
            holes = [np.asarray(r.coords) for r in p.interiors] + [ring]
            q = Polygon(np.asarray(p.exterior.coords), holes)
            if not q.is_valid:  # pragma: no cover - the ring is chosen well inside
                raise DecompositionError(
                    f"could not cut a goal cell around {_pt(goal)}: "
                    f"{shapely.is_valid_reason(q)}"
                )
            out.append(q)
        else:
            out.append(p)
    return out
