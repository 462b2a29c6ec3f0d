"""The `Environment`: a validated, cleaned polygonal free space with a goal and starts.

Everything in this module runs on the **host** (numpy + shapely). Nothing here is
jitted or traced: the environment decides the geometry once, and the later
stages (decomposition, packing) turn it into fixed-shape arrays for JAX.

Maps are read from GeoJSON (`.geojson`/`.json`) or WKT (`.wkt`) files, and from
occupancy grids (ROS map_server `.yaml` + image, MovingAI `.map`; see
`occupancy.py`) with [`load_environment`][jaxfield.load_environment]; one example
map ships with the package ([`example_environment`][jaxfield.example_environment]).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import json
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LinearRing, MultiPolygon, Point, Polygon, mapping, shape

from .._errors import (
    EmptyFreeSpaceError,
    EnvironmentError,
    EnvironmentFormatError,
    GoalError,
    InvalidGeometryError,
    NonFiniteCoordinateError,
    SelfIntersectionError,
    StartError,
)
from .occupancy import GRID_SUFFIXES, OccupancyGrid, load_occupancy_grid

__all__ = ["Environment", "load_environment", "example_environment"]

#: Relative tolerance: lengths below `TOL_REL * diameter` are treated as zero.
TOL_REL = 1e-9
#: Relative area below which a component (or hole) is a sliver: `AREA_REL * diameter**2`.
AREA_REL = 1e-12
#: Half diagonal, relative to the diameter, of the diamond cut out where two rings touch.
NOTCH_REL = 1e-6
#: Shortest edge, relative to the diameter, that the field can represent: about one
#: float32 ulp of the map's coordinates (measured from its centre); the direction
#: of a shorter edge, hence its face's normal, is lost in the default dtype.
FEATURE_REL = 1e-7

_ROLES = ("boundary", "obstacle", "goal", "starts")


# --------------------------------------------------------------------------------------
# validation helpers (host side)
# --------------------------------------------------------------------------------------


def _fmt(xy: Sequence[float]) -> str:
    return f"({float(xy[0]):.12g}, {float(xy[1]):.12g})"


def _check_finite(geom: Any, where: str) -> None:
    """Raise `NonFiniteCoordinateError` naming the first NaN/inf coordinate of `geom`."""
    if np.isfinite(shapely.get_coordinates(geom)).all():  # one vectorised pass; loop only to name it
        return
    parts = list(getattr(geom, "geoms", [geom]))
    for k, poly in enumerate(parts):
        if not isinstance(poly, Polygon):
            continue
        rings = [poly.exterior, *poly.interiors]
        for i, ring in enumerate(rings):
            xy = np.asarray(ring.coords, dtype=np.float64).reshape(-1, 2)
            bad = ~np.isfinite(xy).all(axis=1)
            if bad.any():
                j = int(np.argmax(bad))
                part = f"polygon {k}, " if len(parts) > 1 else ""
                kind = "exterior ring" if i == 0 else f"hole {i - 1}"
                raise NonFiniteCoordinateError(
                    f"{where}: non-finite coordinate {_fmt(xy[j])} at vertex {j} of "
                    f"{part}ring {i} ({kind})"
                )


def _check_polygon(poly: Polygon, where: str) -> None:
    """Validate one input polygon ring by ring, so the error names the broken ring.

    Raises `SelfIntersectionError` for a ring that crosses or touches itself or
    another ring, `InvalidGeometryError` for any other invalidity.
    """
    if poly.is_empty:
        raise InvalidGeometryError(f"{where}: the polygon is empty")
    if _rings_ok(poly):  # all rings pass the per-ring tests below (vectorised)
        rings = []
    else:
        rings = [poly.exterior, *poly.interiors]
    for i, ring in enumerate(rings):
        kind = "exterior ring" if i == 0 else f"hole {i - 1}"
        xy = np.asarray(ring.coords, dtype=np.float64)
        distinct = np.unique(xy[:-1], axis=0) if len(xy) > 1 else xy
        if len(distinct) < 3:
            raise InvalidGeometryError(
                f"{where}: ring {i} ({kind}) has {len(distinct)} distinct point(s); "
                f"a ring needs at least 3 (first point {_fmt(xy[0])})"
            )
        if not shapely.is_simple(LinearRing(xy)):
            alone = Polygon(xy)
            reason = shapely.is_valid_reason(alone)
            raise SelfIntersectionError(f"{where}: ring {i} ({kind}) is not simple: {reason}")
        if abs(Polygon(xy).area) == 0.0:
            raise InvalidGeometryError(f"{where}: ring {i} ({kind}) has zero area")
    reason = shapely.is_valid_reason(poly)
    if reason == "Valid Geometry":
        return
    if "Self-intersection" in reason:
        raise SelfIntersectionError(f"{where}: rings cross or touch each other: {reason}")
    raise InvalidGeometryError(f"{where}: invalid polygon: {reason}")


def _rings_ok(poly: Polygon) -> bool:
    """Whether every ring of `poly` has >= 3 distinct points, is simple and has
    non-zero area: the per-ring tests of `_check_polygon`, vectorised over the
    rings (maps from occupancy grids have thousands of holes). When it says no,
    `_check_polygon` runs the ring-by-ring loop to name the first bad ring."""
    rings = shapely.get_rings(poly)
    xy, rid = shapely.get_coordinates(rings, return_index=True)
    n = np.bincount(rid, minlength=len(rings))
    if np.any(n < 4):  # a ring of fewer than 4 positions: let the loop describe it
        return False
    last = np.cumsum(n) - 1
    keep = np.ones(len(xy), dtype=bool)
    keep[last] = False  # the closing repeat
    xy, rid = xy[keep], rid[keep]
    order = np.lexsort((xy[:, 1], xy[:, 0], rid))
    a, r = xy[order], rid[order]
    new = np.ones(len(a), dtype=bool)
    new[1:] = (r[1:] != r[:-1]) | np.any(a[1:] != a[:-1], axis=1)
    distinct = np.bincount(r[new], minlength=len(rings))
    if np.any(distinct < 3):
        return False
    if not np.all(shapely.is_simple(rings)):
        return False
    return bool(np.all(np.abs(shapely.area(shapely.polygons(rings))) != 0.0))


def _check_areal(geom: Any, where: str) -> None:
    """Finite coordinates and validity of each polygon of a Polygon/MultiPolygon input."""
    if not isinstance(geom, (Polygon, MultiPolygon)):
        raise InvalidGeometryError(
            f"{where}: expected a Polygon or MultiPolygon, got {geom.geom_type}"
        )
    _check_finite(geom, where)
    parts = list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]
    for k, poly in enumerate(parts):
        _check_polygon(poly, f"{where}, polygon {k}" if len(parts) > 1 else where)


def _as_point(goal: Any, what: str, err: type[EnvironmentError]) -> np.ndarray:
    arr = np.asarray(goal, dtype=np.float64)
    if arr.shape != (2,):
        raise err(f"{what} must be a pair (x, y), got an array of shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise NonFiniteCoordinateError(f"{what} has a non-finite coordinate {_fmt(arr)}")
    return arr


# --------------------------------------------------------------------------------------
# cleaning (host side)
# --------------------------------------------------------------------------------------


def _droppable(a, b, c, tol: float) -> np.ndarray:
    """Vertices `b (K, 2)` (with neighbours `a`, `c`) that lie within `tol` of the
    segment ac (clamped projection), or duplicate `a`: a ring cleans them away."""
    ac = c - a
    ab = b - a
    lac = np.hypot(ac[:, 0], ac[:, 1])
    cross = np.abs(ac[:, 0] * ab[:, 1] - ac[:, 1] * ab[:, 0])
    t = np.where(lac > 0, (ab * ac).sum(axis=1) / np.where(lac > 0, lac**2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    d = np.hypot(*(b - (a + t[:, None] * ac)).T)
    d = np.where((t > 0) & (t < 1), cross / np.where(lac > 0, lac, 1.0), d)
    return (d <= tol) | (np.hypot(ab[:, 0], ab[:, 1]) <= tol)


def _clean_ring(xy: np.ndarray, tol: float) -> np.ndarray:
    """Remove (near-)duplicate and (near-)collinear vertices of a closed ring.

    `xy` is (n+1, 2) with xy[0] == xy[-1]; returns an open (m, 2) array, m may be < 3.
    A vertex b between a and c is dropped when its distance to the chord ac is below
    `tol` (this covers exact and nearly straight angles and zero-length edges); the
    free space then moves by at most `tol`.
    """
    pts = [tuple(p) for p in xy[:-1]]
    changed = True
    while changed and len(pts) >= 3:
        changed = False
        arr = np.asarray(pts)
        a = np.roll(arr, 1, axis=0)
        c = np.roll(arr, -1, axis=0)
        flag = _droppable(a, arr, c, tol)
        if flag.any():
            # drop flagged vertices that are not next to another dropped one, so that
            # each removal is judged against its true neighbours; repeat until stable
            keep = np.ones(len(pts), dtype=bool)
            last = -2
            for j in np.flatnonzero(flag):
                if j - last > 1 and not (j == len(pts) - 1 and not keep[0]):
                    keep[j] = False
                    last = j
            pts = [p for p, k in zip(pts, keep) if k]
            changed = True
    return np.asarray(pts, dtype=np.float64).reshape(-1, 2)


def _clean_rings(rings: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """`_clean_ring` of many rings at once (the same result, ring by ring).

    Every pass of `_clean_ring`'s loop is one vectorised pass over all rings that
    still have >= 3 vertices: the same per-vertex distances, and the same choice of
    which flagged vertices to drop (in each run of consecutive flagged vertices,
    the 1st, 3rd, 5th, ...; the last vertex of a ring is kept when its first one
    is dropped). Rings that do not change in a pass are stable and stay so.
    """
    R = len(rings)
    if R == 0:
        return []
    counts = np.array([len(r) - 1 for r in rings], dtype=np.int64)
    xy = np.concatenate([np.asarray(r, dtype=np.float64)[:-1] for r in rings]).reshape(-1, 2)
    rid = np.repeat(np.arange(R), counts)
    live = np.ones(R, dtype=bool)  # still changing
    while True:
        n = np.bincount(rid, minlength=R)
        live &= n >= 3
        if not live.any():
            break
        start = np.concatenate([[0], np.cumsum(n)[:-1]])
        act = np.flatnonzero(live[rid])  # rows of the rings still changing
        r = rid[act]
        local = act - start[r]
        k = n[r]
        prv = start[r] + (local - 1) % k
        nxt = start[r] + (local + 1) % k
        arr = xy[act]
        a = xy[prv]
        c = xy[nxt]
        flag = _droppable(a, arr, c, tol)
        changed = np.zeros(R, dtype=bool)
        changed[r[flag]] = True
        live &= changed
        if not flag.any():
            break
        # runs of consecutive flagged vertices (not wrapping around the ring's start)
        pos = np.arange(len(act))
        cont = np.zeros(len(act), dtype=bool)
        cont[1:] = flag[1:] & flag[:-1] & (local[1:] > 0)
        run_start = np.maximum.accumulate(np.where(flag & ~cont, pos, -1))
        drop = flag & ((pos - run_start) % 2 == 0)
        first = pos - local  # row (in act) of each ring's vertex 0
        drop &= ~((local == k - 1) & drop[first])
        keep = np.ones(len(xy), dtype=bool)
        keep[act[drop]] = False
        xy, rid = xy[keep], rid[keep]
    n = np.bincount(rid, minlength=R)
    return np.split(xy, np.cumsum(n)[:-1])


def _ring_areas(rings: list[np.ndarray]) -> np.ndarray:
    """Area of the polygon of each open ring with >= 3 points (NaN for shorter ones),
    as `Polygon(ring).area` computes it."""
    out = np.full(len(rings), np.nan)
    ok = [i for i, h in enumerate(rings) if len(h) >= 3]
    if ok:
        xy = np.concatenate([rings[i] for i in ok])
        idx = np.repeat(np.arange(len(ok)), [len(rings[i]) for i in ok])
        out[ok] = shapely.area(shapely.polygons(shapely.linearrings(xy, indices=idx)))
    return out


def _clean_polygons(polys: list[Polygon], tol: float, min_area: float) -> list[Polygon]:
    """`_clean_ring` on every ring of `polys` (in one vectorised call), dropping
    exteriors and holes that collapse below `min_area`; returns the kept polygons."""
    rings, owner = [], []
    for k, poly in enumerate(polys):
        rs = shapely.get_rings(poly)
        rings.extend(shapely.get_coordinates(r) for r in rs)
        owner.extend([k] * len(rs))
    cleaned = _clean_rings(rings, tol)
    areas = _ring_areas(cleaned)
    out = []
    i = 0
    for k, poly in enumerate(polys):
        m = 1 + len(poly.interiors)
        ext, holes = cleaned[i], cleaned[i + 1 : i + m]
        ok_ext = len(ext) >= 3 and not areas[i] < min_area
        # a hole that collapses below the resolution is no obstacle at this tolerance
        kept = [h for h, a in zip(holes, areas[i + 1 : i + m]) if len(h) >= 3 and a >= min_area]
        i += m
        if ok_ext:
            out.append(_polygon(ext, kept))
    return out


def _polygon(ext: np.ndarray, holes: list[np.ndarray]) -> Polygon:
    """`Polygon(ext, holes)` with the hole rings made in one vectorised call."""
    if not holes:
        return Polygon(ext)
    xy = np.concatenate(holes)
    idx = np.repeat(np.arange(len(holes)), [len(h) for h in holes])
    return shapely.polygons(shapely.linearrings(ext), holes=shapely.linearrings(xy, indices=idx))


def _clean_polygon(poly: Polygon, tol: float, min_area: float) -> Polygon | None:
    out = _clean_polygons([poly], tol, min_area)
    return out[0] if out else None


def _polygons(geom: Any) -> list[Polygon]:
    if geom is None or geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    if hasattr(geom, "geoms"):
        out: list[Polygon] = []
        for g in geom.geoms:
            out.extend(_polygons(g))
        return out
    return []  # points / lines of a collection carry no area


def _touch_points(polys: list[Polygon], tol: float) -> list[np.ndarray]:
    """Points where two different rings (of one polygon or of two components) meet."""
    rings = []
    for poly in polys:
        rings.append(poly.exterior)
        rings.extend(poly.interiors)
    if len(rings) < 2:
        return []
    arr = np.array(rings, dtype=object)
    tree = shapely.STRtree(arr)
    left, right = tree.query(arr, predicate="dwithin", distance=tol)
    pts = []
    for i, j in zip(left, right):
        if i < j:
            line = shapely.shortest_line(arr[i], arr[j])
            xy = np.asarray(line.coords)
            pts.append(xy.mean(axis=0))
    return pts


def _clean(geom: Any, diameter: float) -> Polygon | MultiPolygon:
    """Clean a valid areal geometry; see `Environment` for the policy."""
    tol = TOL_REL * diameter
    min_area = AREA_REL * diameter**2
    geom = shapely.remove_repeated_points(geom, tol)
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
    polys = _clean_polygons(_polygons(geom), tol, min_area)
    out: Any = MultiPolygon(polys) if len(polys) != 1 else polys[0]
    if not out.is_valid:
        # removing a vertex within `tol` made two rings cross: let GEOS repair it
        out = shapely.make_valid(out)
        out = shapely.union_all(_polygons(out))
    # Rings that touch at a point (a hole touching the exterior or another hole, two
    # components sharing a vertex) are valid for shapely but make a triangulation
    # degenerate. Cut a tiny diamond around each touch point out of the free space:
    # the rings merge into one simple ring and the free space only shrinks. A diamond,
    # not a square: on grid maps the free quadrants at a touch point then lose their
    # corner to a chamfer (two convex vertices) instead of a reflex notch vertex,
    # which a convex decomposition can only resolve with sliver cells.
    for _ in range(8):
        touches = _touch_points(_polygons(out), tol)
        if not touches:
            break
        h = NOTCH_REL * diameter
        cuts = shapely.union_all(
            [shapely.Polygon([(x + h, y), (x, y + h), (x - h, y), (x, y - h)]) for x, y in touches])
        out = out.difference(cuts)
        out = shapely.remove_repeated_points(out, tol)
    polys = [p for p in _polygons(out) if p.area >= min_area]
    polys = _clean_polygons(polys, tol, min_area)
    if not polys:
        return Polygon()
    out = MultiPolygon(polys) if len(polys) > 1 else polys[0]
    out = shapely.orient_polygons(out, exterior_cw=False)
    _check_features(out, diameter)
    return out


def _check_features(geom, diameter: float) -> None:
    """Refuse an edge shorter than `FEATURE_REL * diameter` (after cleaning): below
    float32's resolution of the map, its face's normal is noise (fuzzing found a
    6e-8 sliver on a 10 x 10 map whose face vector came out exactly perpendicular to
    a bisector: a field that fails its certificate)."""
    rings = shapely.get_rings(geom)
    if not len(rings):
        return
    xy, idx = shapely.get_coordinates(rings, return_index=True)
    same = idx[1:] == idx[:-1]
    length = np.hypot(*(xy[1:] - xy[:-1]).T)
    length = np.where(same, length, np.inf)
    k = int(np.argmin(length))
    limit = FEATURE_REL * diameter
    if length[k] < limit:
        x, y = xy[k]
        grid = 10.0 ** np.ceil(np.log10(limit))
        raise InvalidGeometryError(
            f"an edge of length {length[k]:.3g} at ({x:.9g}, {y:.9g}) is shorter than the "
            f"field resolves on this map ({FEATURE_REL:g} x its diameter {diameter:.6g} = "
            f"{limit:.3g}, about one float32 ulp of its coordinates); snap the geometry "
            f"first, e.g. shapely.set_precision(free, {grid:g})")


# --------------------------------------------------------------------------------------
# the Environment
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Environment:
    """A validated polygonal free space in the plane, with an optional goal and starts.

    Host-side object (numpy + shapely); it is **not** a JAX pytree and is never
    jitted. It is immutable: [`with_goal`][jaxfield.Environment.with_goal],
    [`with_starts`][jaxfield.Environment.with_starts] and
    [`inflate`][jaxfield.Environment.inflate] return new environments, validated again.

    **Arguments**

    - `free`: the free space, a shapely `Polygon` or `MultiPolygon` (holes are obstacles).
    - `goal`: `(x, y)` strictly inside the free space, or `None`.
    - `starts`: `(N, 2)` array-like of start points, or `None`.
    - `grid`: the [`OccupancyGrid`][jaxfield.OccupancyGrid] the free space was made
      from, or `None` (kept for plots and saved with the field; see
      [`from_occupancy`][jaxfield.Environment.from_occupancy]).

    **Validation** (each error names the problem and where it is):

    - NaN/inf coordinates: `NonFiniteCoordinateError`;
    - a ring that crosses or touches itself: `SelfIntersectionError`; other invalid
      polygons (too few points, hole outside shell...): `InvalidGeometryError`;
    - nothing left of the free space: `EmptyFreeSpaceError`;
    - after cleaning, an edge shorter than `1e-7 * diameter` (about one float32 ulp of
      the map's coordinates: its face's normal would be noise): `InvalidGeometryError`,
      with the place and a `shapely.set_precision` grid that snaps it away;
    - goal outside the free space or closer than `tol` to its boundary: `GoalError`;
    - a start outside the free space or in another component than the goal: `StartError`.

    **Cleaning** (with `tol = 1e-9 * diameter`): repeated and near-duplicate vertices
    are removed, and so are vertices closer than `tol` to the chord of their two
    neighbours (straight or nearly straight angles); components and holes of area below
    `1e-12 * diameter**2` are dropped; where two rings touch at a point (a hole touching
    the exterior or another hole, components sharing a vertex), a diamond of half diagonal
    `1e-6 * diameter` around the point is removed from the free space so that every
    ring is simple and disjoint from the others (the free space only shrinks there).
    Exteriors are oriented counter-clockwise, holes clockwise. The result is valid.

    **Attributes**

    - `free`: the cleaned `Polygon` or `MultiPolygon`;
    - `goal`: `np.ndarray` of shape `(2,)` (float64) or `None`;
    - `starts`: `np.ndarray` of shape `(N, 2)` (float64) or `None`;
    - `bounds`: `[[xmin, ymin], [xmax, ymax]]`; `diameter`: length of its diagonal;
    - `dim`: always 2; `tol`: the length tolerance `1e-9 * diameter`;
    - `components`: tuple of the connected components (Polygons) of `free`;
    - `grid`: the occupancy grid or `None`.
    """

    free: Polygon | MultiPolygon
    goal: np.ndarray | None = None
    starts: np.ndarray | None = None
    grid: OccupancyGrid | None = None

    def __post_init__(self) -> None:
        if self.grid is not None and not isinstance(self.grid, OccupancyGrid):
            raise EnvironmentError(
                f"grid must be an OccupancyGrid or None, got {type(self.grid).__name__}"
            )
        free = self.free
        if not isinstance(free, (Polygon, MultiPolygon)):
            raise InvalidGeometryError(
                "free space: expected a shapely Polygon or MultiPolygon, got "
                f"{type(free).__name__}"
            )
        if free.is_empty:
            raise EmptyFreeSpaceError("the free space is empty")
        _check_areal(free, "free space")
        if not free.is_valid:
            # each polygon is valid on its own, so the parts of the MultiPolygon overlap
            raise InvalidGeometryError(
                f"free space: invalid MultiPolygon: {shapely.is_valid_reason(free)}"
            )
        xmin, ymin, xmax, ymax = free.bounds
        diameter = math.hypot(xmax - xmin, ymax - ymin)
        free = _clean(free, diameter)
        if free.is_empty or free.area <= AREA_REL * diameter**2:
            raise EmptyFreeSpaceError(
                "the free space is empty after removing slivers below "
                f"{AREA_REL:g} * diameter**2"
            )
        if not free.is_valid:  # pragma: no cover - cleaning keeps validity
            raise InvalidGeometryError(
                f"free space: invalid after cleaning: {shapely.is_valid_reason(free)}"
            )
        xmin, ymin, xmax, ymax = free.bounds
        diameter = math.hypot(xmax - xmin, ymax - ymin)
        comps = tuple(free.geoms) if isinstance(free, MultiPolygon) else (free,)
        for c in comps:
            shapely.prepare(c)
        shapely.prepare(free)
        set_ = object.__setattr__
        set_(self, "free", free)
        set_(self, "bounds", np.array([[xmin, ymin], [xmax, ymax]], dtype=np.float64))
        set_(self, "diameter", float(diameter))
        set_(self, "tol", TOL_REL * float(diameter))
        set_(self, "components", comps)
        set_(self, "dim", 2)

        goal, goal_comp = self._check_goal(self.goal)
        set_(self, "goal", goal)

        starts, comp = self._check_starts(self.starts, goal_comp)
        set_(self, "starts", starts)
        set_(self, "_start_components", comp)

    def _check_goal(self, goal: Any) -> tuple[np.ndarray | None, int | None]:
        """The validated goal (read-only float64 `(2,)`) and its component (host side)."""
        if goal is None:
            return None, None
        free = self.free
        goal = _as_point(goal, "goal", GoalError)
        d = float(shapely.distance(self._boundary, Point(goal)))
        if not shapely.contains_xy(free, goal[0], goal[1]) and d >= self.tol:
            raise GoalError(f"goal {_fmt(goal)} is outside the free space")
        if d < self.tol:
            raise GoalError(
                f"goal {_fmt(goal)} is on the free-space boundary (distance {d:.3g} "
                f"< tol {self.tol:.3g})"
            )
        goal_comp = int(self.component_index(goal[None])[0])
        goal.setflags(write=False)
        return goal, goal_comp

    def _check_starts(self, starts: Any, goal_comp: int | None, comp: np.ndarray | None = None):
        """The validated starts (read-only `(N, 2)`) and their components (host side).
        `comp`: the components, when already known (a re-goaled environment)."""
        if starts is None:
            return None, None
        if comp is None:
            starts = np.array(starts, dtype=np.float64)
            if starts.ndim == 1 and starts.shape == (2,):
                starts = starts[None]
            if starts.ndim != 2 or starts.shape[1] != 2:
                raise StartError(f"starts must have shape (N, 2), got {starts.shape}")
            bad = ~np.isfinite(starts).all(axis=1)
            if bad.any():
                i = int(np.argmax(bad))
                raise NonFiniteCoordinateError(
                    f"start {i} has a non-finite coordinate {_fmt(starts[i])}"
                )
            comp = self.component_index(starts)
            if (comp < 0).any():
                i = int(np.argmax(comp < 0))
                raise StartError(f"start {i} {_fmt(starts[i])} is outside the free space")
        if goal_comp is not None and (comp != goal_comp).any():
            i = int(np.argmax(comp != goal_comp))
            raise StartError(
                f"start {i} {_fmt(starts[i])} is in free-space component {comp[i]}, "
                f"but the goal is in component {goal_comp}: no path joins them"
            )
        starts.setflags(write=False)
        comp.setflags(write=False)
        return starts, comp

    @functools.cached_property
    def _boundary(self):
        """The boundary of the free space, made once (goal checks measure distances to it)."""
        b = self.free.boundary
        shapely.prepare(b)
        return b

    # dataclass fields set in __post_init__ (declared for type checkers and docs)
    bounds: np.ndarray = dataclasses.field(init=False, repr=False)
    diameter: float = dataclasses.field(init=False, repr=False)
    tol: float = dataclasses.field(init=False, repr=False)
    components: tuple[Polygon, ...] = dataclasses.field(init=False, repr=False)
    dim: int = dataclasses.field(init=False, repr=False)

    def __repr__(self) -> str:
        n = len(self.components)
        nv = int(shapely.get_num_coordinates(self.free))
        goal = None if self.goal is None else _fmt(self.goal)
        ns = 0 if self.starts is None else len(self.starts)
        grid = "" if self.grid is None else f", grid {self.grid.shape[0]} x {self.grid.shape[1]}"
        return (
            f"Environment({n} component(s), {nv} vertices, area={self.free.area:.6g}, "
            f"goal={goal}, {ns} start(s){grid})"
        )

    # ----------------------------------------------------------------------------------
    # queries
    # ----------------------------------------------------------------------------------

    def component_index(self, points: Any) -> np.ndarray:
        """Index into `components` of the component strictly containing each point.

        `points` has shape `(..., 2)`; returns an int array of shape `(...)`, `-1` for a
        point outside the free space or on its boundary. Host side (shapely), not jitted.
        """
        pts = np.asarray(points, dtype=np.float64)
        flat = pts.reshape(-1, 2)
        out = np.full(len(flat), -1, dtype=np.int64)
        for k, comp in enumerate(self.components):
            inside = shapely.contains_xy(comp, flat[:, 0], flat[:, 1])
            out[inside & (out < 0)] = k
        return out.reshape(pts.shape[:-1])

    def contains(self, points: Any) -> np.ndarray:
        """Whether each point of `points` (shape `(..., 2)`) is strictly inside the free space.

        Returns a bool array of shape `(...)`. Host side (shapely), not jitted.
        """
        pts = np.asarray(points, dtype=np.float64)
        flat = pts.reshape(-1, 2)
        return shapely.contains_xy(self.free, flat[:, 0], flat[:, 1]).reshape(pts.shape[:-1])

    def distance_to_boundary(self, points: Any) -> np.ndarray:
        """Euclidean distance of each point (shape `(..., 2)`) to the free-space boundary.

        Host side (shapely), not jitted.
        """
        pts = np.asarray(points, dtype=np.float64)
        flat = pts.reshape(-1, 2)
        d = shapely.distance(self.free.boundary, shapely.points(flat))
        return np.asarray(d, dtype=np.float64).reshape(pts.shape[:-1])

    # ----------------------------------------------------------------------------------
    # new environments
    # ----------------------------------------------------------------------------------

    def with_goal(self, goal: Any) -> Environment:
        """A new environment with this free space and starts and `goal`.

        Only the goal is validated (inside the free space, not on its boundary, in
        the starts' component): the free space was validated and cleaned when this
        environment was made, so re-goaling costs microseconds, not the seconds a
        big grid map's cleaning takes. Host side, not jitted.

        **Raises** `GoalError` (outside the free space or on its boundary),
        `NonFiniteCoordinateError`, `StartError` (a start in another component).
        """
        new = object.__new__(Environment)
        set_ = object.__setattr__
        for name in ("free", "grid", "bounds", "diameter", "tol", "components", "dim"):
            set_(new, name, getattr(self, name))
        if "_boundary" in self.__dict__:
            set_(new, "_boundary", self.__dict__["_boundary"])
        goal, goal_comp = new._check_goal(goal)
        set_(new, "goal", goal)
        starts, comp = new._check_starts(self.starts, goal_comp, self.__dict__.get("_start_components"))
        set_(new, "starts", starts)
        set_(new, "_start_components", comp)
        return new

    def with_starts(self, starts: Any) -> Environment:
        """A new environment with this free space and goal and `starts` (validated again)."""
        return Environment(self.free, self.goal, starts, self.grid)

    def inflate(self, radius: float, *, quad_segs: int = 8) -> Environment:
        """The configuration space of a disc robot of `radius`: the free space eroded by it.

        The result is **conservative**: it lies inside the exact erosion
        `{x : dist(x, complement) >= radius}`, and this is *checked*, not assumed.
        shapely's buffer places the vertices of each rounded join *on* the arc, so its
        chords would cut into the true inflated obstacle. We first erode by the radius of
        the circumscribed polygon, `r1 = radius / cos(pi / (4 * quad_segs))` (plus `4 * tol`
        for the cleaning, which moves edges by at most `tol`). GEOS, however, splits a
        join of angle `A` into `round(A / q)` chords (`q = pi / (2 * quad_segs)`), so a
        chord may span up to `1.5 q` and dip below `radius`. We therefore measure the exact
        clearance `d = distance(boundary(result), boundary(free))` (segment to segment,
        exact up to rounding; since the result lies inside the free space this is its
        smallest distance to the complement) and, if `d < radius`, erode again by
        `r1 * radius / d` (chord distances scale linearly with the buffer distance). At
        most `radius / cos(3 * pi / (8 * quad_segs))` is ever used: 1.1 % above `radius`
        for `quad_segs=8`.

        If the erosion splits the free space, every component is kept (a start must
        still be in the goal's component). Host side (shapely), not jitted.

        **Raises**: `EnvironmentError` (a `ValueError`) for a negative or non-finite
        radius; `EmptyFreeSpaceError` if nothing is left; `GoalError` / `StartError`
        if the goal / a start is within `radius` of an obstacle.
        """
        radius = float(radius)
        if not math.isfinite(radius) or radius < 0.0:
            raise EnvironmentError(f"inflation radius must be finite and >= 0, got {radius}")
        if quad_segs < 1:
            raise EnvironmentError(f"quad_segs must be >= 1, got {quad_segs}")
        if radius == 0.0:
            return self
        r_eff = radius / math.cos(math.pi / (4 * quad_segs)) + 4.0 * self.tol
        r_max = radius / math.cos(3.0 * math.pi / (8 * quad_segs)) + 8.0 * self.tol
        for _ in range(4):
            base = self._erode(radius, r_eff, quad_segs)
            clearance = float(shapely.distance(base.free.boundary, self.free.boundary))
            inside = bool(self.free.contains(base.free))
            if inside and clearance >= radius:
                break
            # scale up so the worst chord clears `radius`, never beyond the analytic bound
            r_eff = min(r_max, r_eff * radius / max(clearance, 1e-300) * (1 + 1e-12) + self.tol)
        else:  # pragma: no cover - the analytic bound r_max always suffices
            raise EnvironmentError(
                f"inflate: could not build a conservative erosion by {radius:g} "
                f"(clearance {clearance:.17g})"
            )
        goal = self.goal
        if goal is not None:
            if base.component_index(goal[None])[0] < 0 or (
                base.distance_to_boundary(goal[None])[0] < base.tol
            ):
                d = float(self.distance_to_boundary(goal[None])[0])
                raise GoalError(
                    f"goal {_fmt(goal)} is within radius {radius:g} of an obstacle "
                    f"(clearance {d:.6g})"
                )
        starts = self.starts
        if starts is not None:
            comp = base.component_index(starts)
            bad = comp < 0
            if bad.any():
                i = int(np.argmax(bad))
                d = float(self.distance_to_boundary(starts[i][None])[0])
                raise StartError(
                    f"start {i} {_fmt(starts[i])} is within radius {radius:g} of an "
                    f"obstacle (clearance {d:.6g})"
                )
            if goal is not None:
                gc = int(base.component_index(goal[None])[0])
                if (comp != gc).any():
                    i = int(np.argmax(comp != gc))
                    raise StartError(
                        f"start {i} {_fmt(starts[i])}: inflating by radius {radius:g} "
                        "separates it from the goal's component"
                    )
        return Environment(base.free, goal, starts, self.grid)

    def _erode(self, radius: float, r_eff: float, quad_segs: int) -> Environment:
        """The cleaned free space eroded by `r_eff` (no goal or starts). Host side."""
        eroded = shapely.buffer(self.free, -r_eff, quad_segs=quad_segs, join_style="round")
        polys = [p for p in _polygons(eroded) if p.area > AREA_REL * self.diameter**2]
        if not polys:
            raise EmptyFreeSpaceError(
                f"inflating by radius {radius:g} leaves no free space (the widest free "
                "disc is narrower)"
            )
        geom = MultiPolygon(polys) if len(polys) > 1 else polys[0]
        if not geom.is_valid:  # pragma: no cover - GEOS buffers are valid
            geom = shapely.union_all(_polygons(shapely.make_valid(geom)))
        try:
            return Environment(geom)
        except EmptyFreeSpaceError as e:
            raise EmptyFreeSpaceError(
                f"inflating by radius {radius:g} leaves no free space ({e})"
            ) from None

    # ----------------------------------------------------------------------------------
    # GeoJSON
    # ----------------------------------------------------------------------------------

    def to_geojson(self) -> dict:
        """A GeoJSON FeatureCollection that
        [`load_environment`][jaxfield.load_environment] reads back.

        The free space is one `boundary` feature (a Polygon/MultiPolygon whose holes are
        the obstacles), followed by a `goal` Point and a `starts` MultiPoint when present.
        Host side, not jitted.
        """

        def plain(obj: Any) -> Any:
            if isinstance(obj, (tuple, list)):
                return [plain(o) for o in obj]
            if isinstance(obj, dict):
                return {k: plain(v) for k, v in obj.items()}
            return obj

        feats = [
            {
                "type": "Feature",
                "properties": {"role": "boundary"},
                "geometry": plain(mapping(self.free)),
            }
        ]
        if self.goal is not None:
            feats.append(
                {
                    "type": "Feature",
                    "properties": {"role": "goal"},
                    "geometry": {"type": "Point", "coordinates": self.goal.tolist()},
                }
            )
        if self.starts is not None:
            feats.append(
                {
                    "type": "Feature",
                    "properties": {"role": "starts"},
                    "geometry": {"type": "MultiPoint", "coordinates": self.starts.tolist()},
                }
            )
        out = {"type": "FeatureCollection", "features": feats}
        if self.grid is not None:  # a foreign member: GeoJSON readers ignore it
            out["occupancy_grid"] = self.grid.to_json()
        return out

    @classmethod
    def from_geojson(cls, obj: dict, *, source: str = "GeoJSON") -> Environment:
        """Build an environment from a parsed GeoJSON object (see `load_environment`).

        Host side, not jitted.
        """
        return _from_geojson(obj, source)

    @classmethod
    def from_occupancy(
        cls,
        grid: Any,
        resolution: float = 1.0,
        origin: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        goal: Any = None,
        starts: Any = None,
        simplify: float = 0.0,
        components: str = "auto",
        free_thresh: float = 0.25,
    ) -> Environment:
        """An environment whose free space is the free cells of an occupancy grid.

        `grid`: an [`OccupancyGrid`][jaxfield.OccupancyGrid] (then `resolution`,
        `origin` and `free_thresh` must be left at their defaults), a bool array
        (`True` = occupied) or an integer array of ROS OccupancyGrid values (-1
        unknown, 0..100; free below `100 * free_thresh`), in image order: row 0 is
        the **top** row. `resolution` is metres per cell, `origin` `(x, y, yaw)`
        the world pose of the lower-left corner of the lower-left cell (as in ROS).

        The free space is exactly the interior of the union of the free cells
        (conservative: no point of a blocked or unknown cell is inside), straight
        runs of cell edges are single edges, and `components="auto"` keeps the
        goal's 4-connected component when `goal` is given, else the largest
        (`"largest"`, `"all"`). `simplify` (metres) simplifies the boundary while
        only shrinking the free space (see
        [`OccupancyGrid.free_space`][jaxfield.OccupancyGrid.free_space]).
        Host side, not jitted.

        **Raises** `EmptyFreeSpaceError` (no free cell), `GoalError` (goal outside
        the grid or in an obstacle), `EnvironmentError` (bad array or placement).
        """
        if isinstance(grid, OccupancyGrid):
            if (tuple(origin) != (0.0, 0.0, 0.0) and tuple(origin) != (0.0, 0.0)) or (
                resolution != 1.0 or free_thresh != 0.25
            ):
                raise EnvironmentError(
                    "from_occupancy: an OccupancyGrid carries its own resolution and origin; "
                    "leave resolution, origin and free_thresh at their defaults"
                )
            og = grid
        else:
            og = OccupancyGrid.from_array(grid, resolution, origin, free_thresh=free_thresh)
        where = og.source or "occupancy grid"
        free = og.free_space(goal=goal, components=components, simplify=simplify, where=where)
        return cls(free, goal, starts, og)


# --------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------


def _raw_coords_finite(coords: Any, where: str) -> None:
    try:
        arr = np.asarray(_flatten(coords), dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError):
        raise EnvironmentFormatError(f"{where}: malformed coordinates") from None
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        j = int(np.argmax(bad))
        raise NonFiniteCoordinateError(f"{where}: non-finite coordinate {_fmt(arr[j])}")


def _flatten(coords: Any) -> list:
    if isinstance(coords, (list, tuple)) and coords and isinstance(coords[0], (int, float)):
        return [list(coords)[:2]]
    out: list = []
    for c in coords or []:
        out.extend(_flatten(c))
    return out


def _parse_areal(geom: Any, where: str) -> Polygon | MultiPolygon:
    if not isinstance(geom, dict) or geom.get("type") not in ("Polygon", "MultiPolygon"):
        got = geom.get("type") if isinstance(geom, dict) else type(geom).__name__
        raise EnvironmentFormatError(f"{where}: expected a Polygon or MultiPolygon, got {got}")
    coords = geom.get("coordinates")
    _raw_coords_finite(coords, where)
    polys = [coords] if geom["type"] == "Polygon" else list(coords or [])
    for k, poly in enumerate(polys):
        for i, ring in enumerate(poly or []):
            loc = f"{where}, polygon {k}" if geom["type"] == "MultiPolygon" else where
            if len(ring) < 4:
                raise InvalidGeometryError(
                    f"{loc}: ring {i} has {len(ring)} positions; a closed ring needs >= 4"
                )
            if list(ring[0])[:2] != list(ring[-1])[:2]:
                raise InvalidGeometryError(
                    f"{loc}: ring {i} is not closed (first {_fmt(ring[0])} != last "
                    f"{_fmt(ring[-1])})"
                )
    try:
        g = shape(geom)
    except Exception as e:  # shapely raises several kinds on malformed input
        raise InvalidGeometryError(f"{where}: cannot build the geometry: {e}") from None
    _check_areal(g, where)
    return g


def _parse_points(geom: Any, where: str, kinds: tuple[str, ...]) -> np.ndarray:
    if not isinstance(geom, dict) or geom.get("type") not in kinds:
        got = geom.get("type") if isinstance(geom, dict) else type(geom).__name__
        raise EnvironmentFormatError(f"{where}: expected {' or '.join(kinds)}, got {got}")
    try:
        arr = np.asarray(geom["coordinates"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise EnvironmentFormatError(f"{where}: malformed coordinates") from None
    arr = arr.reshape(-1, arr.shape[-1]) if arr.ndim else arr
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise EnvironmentFormatError(f"{where}: malformed point coordinates")
    arr = arr[:, :2]
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise NonFiniteCoordinateError(
            f"{where}: non-finite coordinate {_fmt(arr[int(np.argmax(bad))])}"
        )
    return arr


def _from_geojson(obj: Any, source: str) -> Environment:
    if not isinstance(obj, dict) or "type" not in obj:
        raise EnvironmentFormatError(f"{source}: not a GeoJSON object")
    kind = obj["type"]
    if kind in ("Polygon", "MultiPolygon"):
        return Environment(_parse_areal(obj, f"{source}: geometry"))
    if kind == "Feature":
        role = (obj.get("properties") or {}).get("role")
        if role is None:
            return Environment(_parse_areal(obj.get("geometry"), f"{source}: feature"))
        obj = {"type": "FeatureCollection", "features": [obj]}
        kind = "FeatureCollection"
    if kind != "FeatureCollection":
        raise EnvironmentFormatError(
            f"{source}: expected a FeatureCollection, Feature, Polygon or MultiPolygon, "
            f"got {kind!r}"
        )
    feats = obj.get("features")
    if not isinstance(feats, list):
        raise EnvironmentFormatError(f"{source}: 'features' must be a list")
    boundaries, obstacles, goals, starts = [], [], [], []
    for i, feat in enumerate(feats):
        where = f"{source}: feature {i}"
        if not isinstance(feat, dict) or feat.get("type") != "Feature":
            raise EnvironmentFormatError(f"{where} is not a GeoJSON Feature")
        role = (feat.get("properties") or {}).get("role")
        if role is None:
            raise EnvironmentFormatError(
                f"{where} has no properties.role (expected one of {', '.join(_ROLES)})"
            )
        where = f"{where} ({role})"
        geom = feat.get("geometry")
        if role == "boundary":
            boundaries.append(_parse_areal(geom, where))
        elif role == "obstacle":
            obstacles.append(_parse_areal(geom, where))
        elif role == "goal":
            goals.append((i, _parse_points(geom, where, ("Point",))[0]))
        elif role == "starts":
            starts.append(_parse_points(geom, where, ("MultiPoint", "Point")))
        else:
            raise EnvironmentFormatError(
                f"{source}: feature {i} has unknown role {role!r} (expected one of "
                f"{', '.join(_ROLES)})"
            )
    if not boundaries:
        raise EnvironmentFormatError(f"{source}: no feature with role 'boundary'")
    if len(goals) > 1:
        raise EnvironmentFormatError(
            f"{source}: {len(goals)} goal features (features {[i for i, _ in goals]}); "
            "expected at most one"
        )
    free = shapely.union_all(boundaries) if len(boundaries) > 1 else boundaries[0]
    if obstacles:
        free = free.difference(shapely.union_all(obstacles))
    polys = _polygons(free)
    if not polys:
        raise EmptyFreeSpaceError(f"{source}: the obstacles cover the whole boundary")
    free = MultiPolygon(polys) if len(polys) > 1 else polys[0]
    goal = goals[0][1] if goals else None
    st = np.concatenate(starts, axis=0) if starts else None
    grid = None
    if isinstance(obj.get("occupancy_grid"), dict):  # written by to_geojson
        grid = OccupancyGrid.from_json(obj["occupancy_grid"])
    return Environment(free, goal, st, grid)


def load_environment(
    path: str | os.PathLike,
    *,
    goal: Any = None,
    starts: Any = None,
    **grid_options: Any,
) -> Environment:
    """Read an environment from a map file, chosen by its suffix.

    **GeoJSON** (`.geojson`, `.json`): a FeatureCollection whose features carry
    `properties.role`: `boundary` (Polygon/MultiPolygon; several are united),
    `obstacle` (Polygon/MultiPolygon, may cross the boundary), `goal` (one Point) and
    `starts` (MultiPoint or Point; several features are concatenated). The free space
    is the union of the boundaries minus the union of the obstacles. A bare Polygon /
    MultiPolygon geometry, or a Feature of one without a role, is the free space itself.

    **WKT** (`.wkt`): one Polygon or MultiPolygon, the free space.

    **Occupancy grids**: a ROS map_server / nav2 map (`.yaml` naming a PGM/PNG image;
    see [`read_ros_map`][jaxfield.read_ros_map]) or a MovingAI benchmark map (`.map`;
    see [`read_movingai_map`][jaxfield.read_movingai_map]), turned into a free space
    by [`Environment.from_occupancy`][jaxfield.Environment.from_occupancy].
    `grid_options` go there: `simplify=` (metres), `components=` (`"auto"`: the
    goal's component when a goal is given, else the largest), and for `.map` files
    `resolution=` and `origin=` (default: one unit per cell, origin 0).

    `goal` and `starts`, when given, replace the file's (a grid map has none).

    Each input polygon is validated on its own, so errors name the feature (index and
    role) and the ring. Host side, not jitted.

    **Raises**: `EnvironmentFormatError` for a missing file, an unknown suffix,
    unreadable JSON/WKT/YAML/image, a missing or unknown role or map_server key; the
    validation errors of [`Environment`][jaxfield.Environment] otherwise.
    """
    p = os.fspath(path)
    suffix = os.path.splitext(p)[1].lower()
    if suffix in GRID_SUFFIXES:
        env_keys = {"simplify", "components"}
        grid_keys = {k: v for k, v in grid_options.items() if k not in env_keys}
        env_opts = {k: v for k, v in grid_options.items() if k in env_keys}
        grid = load_occupancy_grid(p, **grid_keys)
        return Environment.from_occupancy(grid, goal=goal, starts=starts, **env_opts)
    if grid_options:
        raise EnvironmentError(
            f"{p}: {', '.join(sorted(grid_options))} only apply to occupancy-grid maps "
            "(.yaml, .map)"
        )
    if suffix not in (".geojson", ".json", ".wkt"):
        raise EnvironmentFormatError(
            f"{p}: unknown map file suffix {suffix!r} (expected .geojson, .json, .wkt, "
            ".yaml or .map)"
        )
    env = _load_vector(p, suffix)
    if goal is not None or starts is not None:
        env = Environment(
            env.free,
            env.goal if goal is None else goal,
            env.starts if starts is None else starts,
            env.grid,
        )
    return env


def _load_vector(p: str, suffix: str) -> Environment:
    try:
        with open(p, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise EnvironmentFormatError(f"{p}: cannot read the file: {e.strerror or e}") from None
    if suffix == ".wkt":
        try:
            geom = shapely.from_wkt(text.strip())
        except Exception as e:  # GEOSException and friends
            raise EnvironmentFormatError(f"{p}: unreadable WKT: {e}") from None
        if geom is None or not isinstance(geom, (Polygon, MultiPolygon)):
            got = "nothing" if geom is None else geom.geom_type
            raise EnvironmentFormatError(f"{p}: expected a WKT Polygon or MultiPolygon, got {got}")
        _check_areal(geom, f"{p}: geometry")
        return Environment(geom)
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise EnvironmentFormatError(f"{p}: unreadable JSON: {e}") from None
    return _from_geojson(obj, p)


def example_environment(name: str = "office") -> Environment:
    """One of the example maps packaged in `jaxfield/data/` (`"office"`: a 20 x 12 m floor).

    Host side, not jitted.
    """
    data = importlib.resources.files("jaxfield").joinpath("data")
    res = data.joinpath(f"{name}.geojson")
    if not res.is_file():
        names = sorted(
            e.name.removesuffix(".geojson") for e in data.iterdir() if e.name.endswith(".geojson")
        )
        raise EnvironmentFormatError(
            f"no example environment named {name!r} (available: {', '.join(names)})"
        )
    try:
        obj = json.loads(res.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:  # pragma: no cover - the packaged data is checked
        raise EnvironmentFormatError(
            f"jaxfield/data/{name}.geojson: unreadable JSON: {e}"
        ) from None
    return _from_geojson(obj, f"jaxfield/data/{name}.geojson")
