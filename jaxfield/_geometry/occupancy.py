"""Occupancy-grid maps: ROS `map_server` YAML + image, MovingAI `.map` / `.scen`.

Everything in this module runs on the **host** (numpy, scipy, shapely, Pillow);
nothing is jitted. It reads a grid, classifies each cell as free or blocked and
turns the free cells into a polygonal free space that
[`Environment`][jaxfield.Environment] validates like any other map
(`env.py` calls into this module, never the reverse).

**Coordinates.** A grid of `H` rows and `W` columns is stored in *image order*:
row 0 is the top row of the image. Grid coordinates `(u, v)` have `u` to the
right and `v` up, one unit per cell: cell `(row r, column c)` is the square
`[c, c + 1] x [H - 1 - r, H - r]` and its centre is `(c + 0.5, H - r - 0.5)`. The
world point of `(u, v)` is `origin_xy + resolution * R(yaw) @ (u, v)`: as in ROS,
the origin is the pose of the **lower-left corner** of the lower-left pixel, `y`
points up, `yaw` turns the map counter-clockwise about that corner.

**Polygonisation** is exact and conservative: the free space is the interior of
the union of the free cells' closed squares (integer vertices in grid
coordinates), so no point of a blocked or unknown cell is strictly inside it.
With yaw 0 the world vertices are `origin + resolution * (u, v)` and the test is
exact in floating point; with a non-zero yaw every edge is pulled in by
`4e-9 * diameter` so that rounding in the rotation cannot break it.
Boundary edges are merged into maximal straight runs (no vertex in the middle of
a straight edge) and GEOS polygonizes the runs. Cells that touch only at a corner
are not connected (4-connectivity); the environment's cleaning cuts a tiny diamond
out at each such point (a chamfer of each free corner there, no reflex vertex).
"""

from __future__ import annotations

import base64
import dataclasses
import math
import os
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from .._errors import EmptyFreeSpaceError, EnvironmentError, EnvironmentFormatError, GoalError

__all__ = [
    "GRID_SUFFIXES",
    "OccupancyGrid",
    "Scenarios",
    "load_occupancy_grid",
    "load_scenarios",
    "read_movingai_map",
    "read_ros_map",
]

#: File suffixes `load_environment` hands to this module.
GRID_SUFFIXES = (".yaml", ".yml", ".map")

#: ROS OccupancyGrid values kept in `OccupancyGrid.values`.
FREE, OCCUPIED, UNKNOWN = 0, 100, -1

#: MovingAI terrain: passable (`.` ground, `G` ground, `S` swamp) and blocked
#: (`@` and `O` out of bounds, `T` trees, `W` water).
MOVINGAI_FREE = frozenset(".GS")
MOVINGAI_BLOCKED = frozenset("@OTW")

#: With a non-zero yaw the free space is pulled in by this times the grid's diagonal,
#: so rounding in the rotation cannot put a blocked cell's corner inside it.
YAW_SHRINK_REL = 4e-9

_ROS_REQUIRED = ("image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate")
_ROS_MODES = ("trinary", "scale", "raw")
_COMPONENTS = ("auto", "largest", "all")


def _fmt(xy: Sequence[float]) -> str:
    return f"({float(xy[0]):.12g}, {float(xy[1]):.12g})"


# --------------------------------------------------------------------------------------
# the grid
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A 2-D occupancy grid with its placement in the world. Host side, not jitted.

    **Arguments**

    - `free`: `(H, W)` bool, `True` where the robot may be; image order (row 0 is
      the top row).
    - `values`: `(H, W)` int8 ROS OccupancyGrid values for display and reference:
      0 free, 100 occupied, -1 unknown, 1..99 in between (`scale`/`raw` modes).
      Defaults to 0 where free and 100 elsewhere.
    - `resolution`: metres per cell (> 0).
    - `origin`: `(x, y, yaw)` of the lower-left corner of the lower-left cell
      (`(x, y)` is accepted and means yaw 0).
    - `source`: the file it was read from, or `None`; `kind`: `"ros"`,
      `"movingai"` or `"array"`.

    Build one with [`load_occupancy_grid`][jaxfield.load_occupancy_grid] or
    [`OccupancyGrid.from_array`][jaxfield.OccupancyGrid.from_array]; turn it into an
    environment with [`Environment.from_occupancy`][jaxfield.Environment.from_occupancy].
    """

    free: np.ndarray
    values: np.ndarray | None = None
    resolution: float = 1.0
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str | None = None
    kind: str = "array"

    def __post_init__(self) -> None:
        free = np.asarray(self.free)
        if free.ndim != 2 or free.shape[0] < 1 or free.shape[1] < 1:
            raise EnvironmentError(f"occupancy grid must be a non-empty 2-D array, got shape {free.shape}")
        if free.dtype != np.bool_:
            raise EnvironmentError(f"OccupancyGrid.free must be a bool array, got dtype {free.dtype}")
        free = np.array(free, dtype=bool)
        values = self.values
        if values is None:
            values = np.where(free, FREE, OCCUPIED).astype(np.int8)
        else:
            values = np.array(values, dtype=np.int8)
            if values.shape != free.shape:
                raise EnvironmentError(
                    f"OccupancyGrid.values has shape {values.shape}, free has {free.shape}"
                )
        res = float(self.resolution)
        if not (math.isfinite(res) and res > 0):
            raise EnvironmentError(f"grid resolution must be finite and > 0, got {self.resolution!r}")
        origin = _origin(self.origin, "grid origin")
        free.setflags(write=False)
        values.setflags(write=False)
        set_ = object.__setattr__
        set_(self, "free", free)
        set_(self, "values", values)
        set_(self, "resolution", res)
        set_(self, "origin", origin)

    # ----------------------------------------------------------------------------------
    # construction
    # ----------------------------------------------------------------------------------

    @classmethod
    def from_array(
        cls,
        grid: Any,
        resolution: float = 1.0,
        origin: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        free_thresh: float = 0.25,
        source: str | None = None,
    ) -> OccupancyGrid:
        """A grid from an array in image order (row 0 at the top). Host side.

        - a **bool** array is an occupancy array: `True` = occupied, `False` = free;
        - an **integer** array holds ROS OccupancyGrid values: negative = unknown
          (blocked), `0..100` = occupancy in percent, free where `value < 100 *
          free_thresh` (default 0.25, `map_saver`'s). For a ROS `OccupancyGrid`
          message (row 0 at the bottom) pass `np.flipud(data.reshape(h, w))`.

        Float arrays are refused (say which values are free: pass `p > 0.5` as bool).
        """
        arr = np.asarray(grid)
        if arr.ndim != 2:
            raise EnvironmentError(f"occupancy grid must be a 2-D array, got shape {arr.shape}")
        if arr.dtype == np.bool_:
            free = ~arr
            values = np.where(free, FREE, OCCUPIED).astype(np.int8)
        elif np.issubdtype(arr.dtype, np.integer):
            ft = _thresh(free_thresh, "free_thresh")
            if arr.size and (arr.max() > 100 or arr.min() < -128):
                raise EnvironmentError(
                    "integer occupancy grid values must be ROS OccupancyGrid values "
                    f"(-1 unknown, 0..100), got values up to {int(arr.max())}"
                )
            free = (arr >= 0) & (arr < 100.0 * ft)
            values = np.where(arr < 0, UNKNOWN, arr).astype(np.int8)
        else:
            raise EnvironmentError(
                f"occupancy grid must be a bool (True = occupied) or integer (ROS values) "
                f"array, got dtype {arr.dtype}"
            )
        return cls(free, values, resolution, tuple(origin), source, "array")

    # ----------------------------------------------------------------------------------
    # geometry
    # ----------------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """`(H, W)`: rows and columns."""
        return self.free.shape  # type: ignore[return-value]

    def _affine(self) -> tuple[float, float, float, float, float, float]:
        return _affine(self.resolution, self.origin)

    def grid_to_world(self, uv: Any) -> np.ndarray:
        """World points of grid coordinates `uv` (shape `(..., 2)`, cells, `v` up)."""
        return _apply(self._affine(), uv)

    def world_to_grid(self, xy: Any) -> np.ndarray:
        """Grid coordinates `(u, v)` of world points `xy` (shape `(..., 2)`)."""
        xy = np.asarray(xy, dtype=np.float64)
        x0, y0, yaw = self.origin
        dx, dy = xy[..., 0] - x0, xy[..., 1] - y0
        cs, sn = (1.0, 0.0) if yaw == 0.0 else (math.cos(yaw), math.sin(yaw))
        return np.stack([cs * dx + sn * dy, -sn * dx + cs * dy], axis=-1) / self.resolution

    def cell_centers(self, rows: Any, cols: Any) -> np.ndarray:
        """World coordinates of the centres of cells `(rows, cols)` (image order)."""
        rows = np.asarray(rows, dtype=np.float64)
        cols = np.asarray(cols, dtype=np.float64)
        h = self.shape[0]
        return self.grid_to_world(np.stack([cols + 0.5, h - rows - 0.5], axis=-1))

    def cell_of(self, points: Any) -> tuple[np.ndarray, np.ndarray]:
        """`(rows, cols)` of the cell containing each world point, `-1` outside the grid.

        A point on an edge between cells gets the cell above / to the right of it.
        """
        uv = self.world_to_grid(points)
        h, w = self.shape
        col = np.floor(uv[..., 0]).astype(np.int64)
        row = h - 1 - np.floor(uv[..., 1]).astype(np.int64)
        out = (col < 0) | (col >= w) | (row < 0) | (row >= h)
        return np.where(out, -1, row), np.where(out, -1, col)

    @property
    def extent(self) -> np.ndarray:
        """`[[xmin, ymin], [xmax, ymax]]`: the world bounding box of the whole grid."""
        h, w = self.shape
        c = self.grid_to_world(np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64))
        return np.array([c.min(axis=0), c.max(axis=0)])

    def free_space(
        self,
        *,
        goal: Any = None,
        components: str = "auto",
        simplify: float = 0.0,
        where: str = "occupancy grid",
    ) -> Polygon | MultiPolygon:
        """The free cells as a shapely (Multi)Polygon in world coordinates. Host side.

        - `components`: `"auto"` (the goal's 4-connected component when `goal` is
          given, else the largest), `"largest"` or `"all"`.
        - `simplify`: a tolerance in metres (0 = exact cell boundaries). The free
          space is eroded by `simplify` (mitred joins) and then simplified by
          Douglas-Peucker with the same tolerance (topology preserving); since the
          simplified boundary stays within `simplify` of the eroded one the result
          lies inside the exact free space, which is checked (if rounding broke it,
          the result is intersected with the exact one). The free space shrinks by
          at most about `2 * simplify`; passages narrower than that close.

        **Raises** `EmptyFreeSpaceError` when no cell is free, `GoalError` when the
        goal is outside the grid or in a blocked / unknown cell (or is cut off by
        `simplify`).
        """
        if components not in _COMPONENTS:
            raise EnvironmentError(
                f"components must be one of {_COMPONENTS}, got {components!r}"
            )
        simplify = float(simplify)
        if not (math.isfinite(simplify) and simplify >= 0.0):
            raise EnvironmentError(f"simplify must be a finite tolerance >= 0, got {simplify}")
        free = self.free
        n_free = int(free.sum())
        if n_free == 0:
            raise EmptyFreeSpaceError(
                f"{where}: no free cell (all {free.size} cells are occupied or unknown)"
            )
        g = None
        if goal is not None:
            g = np.asarray(goal, dtype=np.float64).reshape(-1)
            if g.shape != (2,) or not np.all(np.isfinite(g)):
                raise GoalError(f"goal must be a finite pair (x, y), got {np.asarray(goal).tolist()}")
            r, c = (int(a) for a in self.cell_of(g))
            if r < 0:
                raise GoalError(
                    f"{where}: goal {_fmt(g)} is outside the grid (extent "
                    f"{_fmt(self.extent[0])} to {_fmt(self.extent[1])})"
                )
            if not free[r, c]:
                state = "unknown" if self.values[r, c] < 0 else "occupied"
                raise GoalError(
                    f"{where}: goal {_fmt(g)} is in an obstacle: cell (row {r}, column {c}) "
                    f"is {state} (value {int(self.values[r, c])})"
                )
        mask = _select_components(free, components, None if g is None else self.cell_of(g))
        geom = _polygonise(mask)
        geom = _transform(geom, self._affine())
        if self.origin[2] != 0.0:
            # rotated, the lattice points on a long straight edge are collinear only to
            # rounding, and a blocked corner could land 1 ulp inside: pull every edge
            # in by YAW_SHRINK_REL * diameter (mitred, so no vertex is added)
            lo, hi = self.extent
            eps = YAW_SHRINK_REL * float(np.hypot(*(hi - lo)))
            geom = shapely.buffer(geom, -eps, join_style="mitre", mitre_limit=5.0)
            geom = _pick(_as_polygonal(geom), "all", None, where, 0.0)
        if simplify > 0.0:
            geom = _simplify_inside(geom, simplify)
            geom = _pick(geom, components, g, where, simplify)
        return geom

    # ----------------------------------------------------------------------------------
    # serialisation (for `Environment.to_geojson` and saved fields)
    # ----------------------------------------------------------------------------------

    def to_json(self) -> dict:
        """A JSON-safe dict (`from_json` reads it back): the arrays are zlib-compressed
        and base64-encoded, so a 2000 x 2000 map of rooms takes tens of KB."""
        packed = np.packbits(self.free, axis=None)
        return {
            "shape": list(self.shape),
            "resolution": self.resolution,
            "origin": list(self.origin),
            "source": self.source,
            "kind": self.kind,
            "free": base64.b64encode(zlib.compress(packed.tobytes(), 6)).decode("ascii"),
            "values": base64.b64encode(zlib.compress(self.values.tobytes(), 6)).decode("ascii"),
        }

    @classmethod
    def from_json(cls, obj: dict) -> OccupancyGrid:
        """Inverse of `to_json`; a malformed dict raises `EnvironmentFormatError`."""
        try:
            h, w = (int(a) for a in obj["shape"])
            bits = np.frombuffer(zlib.decompress(base64.b64decode(obj["free"])), np.uint8)
            free = np.unpackbits(bits, count=h * w).astype(bool).reshape(h, w)
            vals = np.frombuffer(zlib.decompress(base64.b64decode(obj["values"])), np.int8)
            return cls(free, vals.reshape(h, w), float(obj["resolution"]), tuple(obj["origin"]),
                       obj.get("source"), obj.get("kind", "array"))
        except (KeyError, TypeError, ValueError, zlib.error) as e:
            raise EnvironmentFormatError(f"malformed occupancy grid record: {e}") from None

    def __repr__(self) -> str:
        h, w = self.shape
        return (
            f"OccupancyGrid({h} x {w} cells, {int(self.free.sum())} free, resolution "
            f"{self.resolution:g}, origin {tuple(round(o, 12) for o in self.origin)}, "
            f"kind {self.kind!r}, source {self.source!r})"
        )


def _affine(res: float, origin: tuple[float, float, float]) -> tuple[float, ...]:
    """`(a, b, c, d, e, f)` with world `x = a u + b v + c`, `y = d u + e v + f`."""
    x0, y0, yaw = origin
    if yaw == 0.0:  # exact: cos(0) = 1, sin(0) = 0, so x = x0 + res * u bit for bit
        return res, 0.0, x0, 0.0, res, y0
    cs, sn = math.cos(yaw), math.sin(yaw)
    return res * cs, -res * sn, x0, res * sn, res * cs, y0


def _apply(affine: tuple[float, ...], uv: Any) -> np.ndarray:
    uv = np.asarray(uv, dtype=np.float64)
    a, b, c, d, e, f = affine
    u, v = uv[..., 0], uv[..., 1]
    return np.stack([c + a * u + b * v, f + d * u + e * v], axis=-1)


def _origin(origin: Any, what: str) -> tuple[float, float, float]:
    try:
        o = [float(a) for a in origin]
    except (TypeError, ValueError):
        raise EnvironmentError(f"{what} must be [x, y] or [x, y, yaw], got {origin!r}") from None
    if len(o) == 2:
        o.append(0.0)
    if len(o) != 3 or not all(math.isfinite(a) for a in o):
        raise EnvironmentError(f"{what} must be finite [x, y] or [x, y, yaw], got {origin!r}")
    return (o[0] + 0.0, o[1] + 0.0, o[2] + 0.0)


def _thresh(value: Any, what: str) -> float:
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise EnvironmentError(f"{what} must be a number in [0, 1], got {value!r}") from None
    if not (0.0 <= t <= 1.0):
        raise EnvironmentError(f"{what} must be in [0, 1], got {t}")
    return t


# --------------------------------------------------------------------------------------
# polygonisation (grid coordinates: cells are unit squares, v up)
# --------------------------------------------------------------------------------------


def _select_components(free: np.ndarray, components: str, goal_cell) -> np.ndarray:
    """The free cells to keep: all, the largest 4-connected component or the goal's."""
    if components == "all":
        return free
    from scipy import ndimage

    labels, n = ndimage.label(free)  # default structure: 4-connectivity
    if n <= 1:
        return free
    if goal_cell is not None and components == "auto":
        k = labels[int(goal_cell[0]), int(goal_cell[1])]
    else:
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        k = int(np.argmax(sizes))
    return labels == k


def _runs(edge: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximal runs of True along `axis` of a 2-D bool array: (line, start, stop)."""
    e = edge if axis == 1 else edge.T
    p = np.zeros((e.shape[0], e.shape[1] + 2), dtype=np.int8)
    p[:, 1:-1] = e
    d = np.diff(p, axis=1)
    line, start = np.nonzero(d == 1)
    _, stop = np.nonzero(d == -1)
    return line, start, stop


def _boundary_segments(mask: np.ndarray) -> np.ndarray:
    """The boundary of the union of the True cells as maximal straight segments.

    Returns `(S, 2, 2)` float64 `[[u0, v0], [u1, v1]]` in grid coordinates. Edges
    are grouped by which side the free cell lies on, so a run never passes
    through a point where two cells touch diagonally: every corner of the
    boundary is an endpoint of its runs and the linework is noded.
    """
    h, w = mask.shape
    f = np.zeros((h + 2, w + 2), dtype=np.int8)
    f[1:-1, 1:-1] = mask
    dv = f[1:, 1:-1] - f[:-1, 1:-1]  # (h+1, w): horizontal edge above row i of mask
    dh = f[1:-1, 1:] - f[1:-1, :-1]  # (h, w+1): vertical edge left of column j
    segs = []
    for s in (1, -1):
        i, a, b = _runs(dv == s, axis=1)  # row i of dv is the line v = h - i
        v = (h - i).astype(np.float64)
        segs.append(np.stack([a, v, b, v], axis=1).astype(np.float64))
        j, a, b = _runs(dh == s, axis=0)  # column j of dh is the line u = j; rows a..b
        u = j.astype(np.float64)
        segs.append(np.stack([u, h - a, u, h - b], axis=1).astype(np.float64))
    return np.concatenate(segs).reshape(-1, 2, 2)


def _polygonise(mask: np.ndarray) -> Polygon | MultiPolygon:
    """The interior of the union of the True cells of `mask` (grid coordinates)."""
    segs = _boundary_segments(mask)
    faces = shapely.get_parts(shapely.polygonize(shapely.linestrings(segs)))
    if len(faces) == 0:  # pragma: no cover - a non-empty mask has a closed boundary
        raise EmptyFreeSpaceError("occupancy grid: polygonisation found no face")
    # every face of the arrangement is all free or all blocked: test one inner point
    pts = shapely.get_coordinates(shapely.point_on_surface(faces))
    h, w = mask.shape
    col = np.clip(np.floor(pts[:, 0]).astype(np.int64), 0, w - 1)
    row = np.clip(h - 1 - np.floor(pts[:, 1]).astype(np.int64), 0, h - 1)
    keep = faces[mask[row, col]]
    geom = keep[0] if len(keep) == 1 else shapely.coverage_union_all(keep)
    if not geom.is_valid:  # pragma: no cover - faces of one noded arrangement
        geom = shapely.make_valid(geom)
    polys = [p for p in shapely.get_parts(geom) if isinstance(p, Polygon) and p.area > 0]
    return polys[0] if len(polys) == 1 else MultiPolygon(polys)


def _transform(geom, affine):
    if tuple(affine) == (1.0, 0.0, 0.0, 0.0, 1.0, 0.0):
        return geom
    return shapely.transform(geom, lambda uv: _apply(affine, uv))


def _simplify_inside(free, tol: float):
    """Erode by `tol` (mitre), simplify by `tol`; guaranteed inside `free`."""
    eroded = shapely.buffer(free, -tol, join_style="mitre", mitre_limit=5.0)
    if eroded.is_empty:
        return eroded
    simp = shapely.simplify(eroded, tol, preserve_topology=True)
    if not simp.is_valid:  # pragma: no cover - the topology-preserving simplifier
        simp = shapely.make_valid(simp)
    if not free.covers(simp):  # rounding: never let the free space grow
        simp = shapely.intersection(simp, free)
    return _as_polygonal(simp)


def _as_polygonal(geom):
    """The areal parts of `geom` as a Polygon / MultiPolygon (empty Polygon if none)."""
    polys = [p for p in shapely.get_parts(geom) if isinstance(p, Polygon) and p.area > 0]
    if not polys:
        return Polygon()
    return polys[0] if len(polys) == 1 else MultiPolygon(polys)


def _pick(geom, components: str, goal, where: str, tol: float):
    """After simplification: keep the goal's / the largest piece again."""
    if geom.is_empty:
        raise EmptyFreeSpaceError(f"{where}: simplify={tol:g} leaves no free space")
    parts = list(shapely.get_parts(geom))
    if components == "all" or len(parts) == 1:
        return geom
    if goal is not None and components == "auto":
        inside = [p for p in parts if p.contains(shapely.Point(goal))]
        if not inside:
            raise GoalError(
                f"{where}: goal {_fmt(goal)} is not in the free space left by "
                f"simplify={tol:g} (it is within about {2 * tol:g} of an obstacle)"
            )
        return inside[0]
    return max(parts, key=lambda p: p.area)


# --------------------------------------------------------------------------------------
# ROS map_server: YAML + PGM/PNG
# --------------------------------------------------------------------------------------


def _shade(path: str) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(shade of RGB in [0, 1], shade including alpha or None, alpha in [0, 1]).

    As nav2's map_io: a grey image counts as R = G = B; the colour channels are
    averaged; in trinary mode an alpha channel is averaged in with them.
    """
    try:
        from PIL import Image, UnidentifiedImageError
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        raise EnvironmentFormatError("reading map images needs Pillow (pip install pillow)") from None
    try:
        with Image.open(path) as img:
            img.load()
            mode = img.mode
            if mode == "P":
                img = img.convert("RGBA" if "transparency" in img.info else "RGB")
            elif mode == "1":
                img = img.convert("L")
            elif mode == "PA":
                img = img.convert("RGBA")
            mode = img.mode
            arr = np.asarray(img)
    except FileNotFoundError:
        raise EnvironmentFormatError(f"{path}: the map image does not exist") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:
        raise EnvironmentFormatError(f"{path}: not a readable image ({e})") from None
    if mode in ("L", "LA", "RGB", "RGBA"):
        x = arr.astype(np.float64) / 255.0
    elif mode.startswith("I;16") or mode == "I":
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise EnvironmentFormatError(f"{path}: image values outside 16 bits (mode {mode})")
        x = arr.astype(np.float64) / 65535.0
    else:
        raise EnvironmentFormatError(
            f"{path}: unsupported image mode {mode!r} (expected grey, grey+alpha, RGB or RGBA)"
        )
    if x.ndim == 2:
        x = x[..., None]
    if x.ndim != 3 or x.shape[0] < 1 or x.shape[1] < 1:
        raise EnvironmentFormatError(f"{path}: empty image")
    n = x.shape[2]
    has_alpha = n in (2, 4)
    colour = x[..., : n - 1] if has_alpha else x
    # grey: R = G = B, so the mean over three channels is the grey value itself
    rgb_sum = colour.sum(axis=2) * (3.0 / colour.shape[2])
    alpha = x[..., -1] if has_alpha else np.ones(x.shape[:2])
    shade = rgb_sum / 3.0
    shade_a = (rgb_sum + alpha) / 4.0 if has_alpha else None
    return shade, shade_a, alpha


def read_ros_map(path: str | os.PathLike) -> OccupancyGrid:
    """Read a ROS `map_server` / `nav2_map_server` map: a YAML file and its image.

    YAML keys (all required except `mode`, as in nav2's `loadMapYaml`): `image`
    (path, relative to the YAML file's folder unless absolute), `resolution`
    (m/pixel), `origin` `[x, y, yaw]`, `occupied_thresh`, `free_thresh`, `negate`
    (0/1 or a boolean) and `mode` (`trinary`, the default, `scale` or `raw`).

    Each pixel is interpreted exactly as nav2's `loadMapFromFile`: `shade` is the
    mean of the R, G, B channels in [0, 1] (a grey image counts as R = G = B; in
    trinary mode an alpha channel is averaged in), `occ = shade` if `negate` else
    `1 - shade`; then

    - `trinary`: occupied (100) if `occ > occupied_thresh`, free (0) if
      `occ < free_thresh`, unknown (-1) otherwise;
    - `scale`: unknown if the pixel is not fully opaque, else occupied / free as
      above, and `rint(100 (occ - free_thresh) / (occupied_thresh - free_thresh))`
      in between;
    - `raw`: `value = round(255 * shade)` (nav2 ignores `negate` here), unknown
      if above 100.

    A cell is **free** when `occ < free_thresh` (trinary; scale also needs full
    opacity) or, in raw mode, when `0 <= value < 100 * free_thresh`; everything else,
    unknown included, is an obstacle. Host side, not jitted.

    **Raises** `EnvironmentFormatError` for an unreadable file, a missing or
    malformed key, an unknown mode or an unreadable image.
    """
    p = os.fspath(path)
    try:
        import yaml
    except ImportError:  # pragma: no cover - a declared dependency
        raise EnvironmentFormatError("reading ROS map YAML needs PyYAML (pip install pyyaml)") from None
    try:
        with open(p, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except OSError as e:
        raise EnvironmentFormatError(f"{p}: cannot read the file: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise EnvironmentFormatError(f"{p}: unreadable YAML: {e}") from None
    if not isinstance(doc, dict):
        raise EnvironmentFormatError(f"{p}: expected a YAML mapping of map_server keys")
    missing = [k for k in _ROS_REQUIRED if k not in doc]
    if missing:
        raise EnvironmentFormatError(
            f"{p}: missing map_server key(s) {', '.join(missing)} (required: "
            f"{', '.join(_ROS_REQUIRED)})"
        )
    image = doc["image"]
    if not isinstance(image, str) or not image:
        raise EnvironmentFormatError(f"{p}: 'image' must be a non-empty path, got {image!r}")
    if not os.path.isabs(image):
        image = os.path.join(os.path.dirname(os.path.abspath(p)), image)
    try:
        res = float(doc["resolution"])
    except (TypeError, ValueError):
        raise EnvironmentFormatError(f"{p}: 'resolution' must be a number, got {doc['resolution']!r}") from None
    if not (math.isfinite(res) and res > 0):
        raise EnvironmentFormatError(f"{p}: 'resolution' must be finite and > 0, got {res}")
    origin = doc["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise EnvironmentFormatError(f"{p}: 'origin' must be [x, y, yaw], got {origin!r}")
    try:
        origin = _origin(origin, f"{p}: 'origin'")
    except EnvironmentError as e:
        raise EnvironmentFormatError(str(e)) from None
    try:
        occ_th = _thresh(doc["occupied_thresh"], f"{p}: 'occupied_thresh'")
        free_th = _thresh(doc["free_thresh"], f"{p}: 'free_thresh'")
    except EnvironmentError as e:
        raise EnvironmentFormatError(str(e)) from None
    if not free_th < occ_th:
        raise EnvironmentFormatError(
            f"{p}: free_thresh ({free_th:g}) must be below occupied_thresh ({occ_th:g})"
        )
    negate = doc["negate"]
    if isinstance(negate, bool) or negate in (0, 1):
        negate = bool(negate)
    else:
        raise EnvironmentFormatError(f"{p}: 'negate' must be 0, 1, true or false, got {negate!r}")
    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode.lower() not in _ROS_MODES:
        raise EnvironmentFormatError(f"{p}: 'mode' must be one of {', '.join(_ROS_MODES)}, got {mode!r}")
    mode = mode.lower()

    shade, shade_a, alpha = _shade(image)
    if mode == "raw":
        v = np.floor(shade * 255.0 + 0.5)  # std::round of a non-negative value
        values = np.where(v <= 100, v, UNKNOWN).astype(np.int8)
        free = (v >= 0) & (v < 100.0 * free_th)
    else:
        s = shade_a if (mode == "trinary" and shade_a is not None) else shade
        occ = s if negate else 1.0 - s
        occupied = occ > occ_th
        free = occ < free_th
        if mode == "trinary":
            values = np.where(occupied, OCCUPIED, np.where(free, FREE, UNKNOWN))
        else:
            opaque = alpha >= 1.0
            mid = np.rint((occ - free_th) / (occ_th - free_th) * 100.0)
            values = np.where(occupied, OCCUPIED, np.where(free, FREE, mid))
            values = np.where(opaque, values, UNKNOWN)
            free = free & opaque
        values = values.astype(np.int8)
    return OccupancyGrid(free, values, res, origin, p, "ros")


# --------------------------------------------------------------------------------------
# MovingAI benchmark maps and scenarios
# --------------------------------------------------------------------------------------


def read_movingai_map(
    path: str | os.PathLike, resolution: float = 1.0, origin: Sequence[float] = (0.0, 0.0, 0.0)
) -> OccupancyGrid:
    """Read a MovingAI benchmark map (`.map`: `type octile`, `height H`, `width W`,
    `map`, then H rows of W characters).

    `.` `G` `S` are free, `@` `O` `T` `W` blocked (the benchmarks' passable and
    impassable terrain). MovingAI's cell `(x, y)` is column `x`, row `y` from the
    top, so its centre is the world point `origin + resolution * (x + 0.5, H - y -
    0.5)` (yaw 0): the map as it looks on screen, `y` up, one unit per cell by
    default. Host side, not jitted.

    **Raises** `EnvironmentFormatError` for a missing header line, a wrong row
    count or length, or an unknown terrain character (the message names the row
    and column).
    """
    p = os.fspath(path)
    try:
        with open(p, encoding="ascii", errors="replace", newline=None) as fh:
            lines = fh.read().splitlines()
    except OSError as e:
        raise EnvironmentFormatError(f"{p}: cannot read the file: {e.strerror or e}") from None
    header: dict[str, str] = {}
    k = 0
    while k < len(lines):
        line = lines[k].strip()
        k += 1
        if not line:
            continue
        if line.lower() == "map":
            break
        parts = line.split()
        if len(parts) != 2:
            raise EnvironmentFormatError(f"{p}: line {k}: expected 'key value' or 'map', got {line!r}")
        header[parts[0].lower()] = parts[1]
    else:
        raise EnvironmentFormatError(f"{p}: no 'map' line (a MovingAI map starts with type, height, width, map)")
    for key in ("type", "height", "width"):
        if key not in header:
            raise EnvironmentFormatError(f"{p}: missing header line '{key}'")
    if header["type"].lower() != "octile":
        raise EnvironmentFormatError(
            f"{p}: map type {header['type']!r}; only 'octile' maps are read"
        )
    try:
        h, w = int(header["height"]), int(header["width"])
    except ValueError:
        raise EnvironmentFormatError(f"{p}: height and width must be integers") from None
    if h < 1 or w < 1:
        raise EnvironmentFormatError(f"{p}: height and width must be >= 1, got {h} x {w}")
    rows = [ln.rstrip("\r\n") for ln in lines[k : k + h]]
    if len(rows) < h:
        raise EnvironmentFormatError(
            f"{p}: header says height {h}, but the map has {len(rows)} row(s)"
        )
    extra = [ln for ln in lines[k + h :] if ln.strip()]
    if extra:
        raise EnvironmentFormatError(f"{p}: {len(extra)} non-empty line(s) after the {h} map rows")
    for r, row in enumerate(rows):
        if len(row) != w:
            raise EnvironmentFormatError(
                f"{p}: map row {r} has {len(row)} characters, width is {w}"
            )
    text = "".join(rows).encode("latin-1", errors="replace")
    chars = np.frombuffer(text, dtype="S1").reshape(h, w)
    known = np.frombuffer("".join(sorted(MOVINGAI_FREE | MOVINGAI_BLOCKED)).encode(), dtype="S1")
    bad = ~np.isin(chars, known)
    if bad.any():
        r, c = (int(a) for a in np.argwhere(bad)[0])
        raise EnvironmentFormatError(
            f"{p}: unknown terrain {chars[r, c].decode(errors='replace')!r} at row {r}, column {c} "
            "(expected one of . G S @ O T W)"
        )
    free = np.isin(chars, np.frombuffer("".join(sorted(MOVINGAI_FREE)).encode(), dtype="S1"))
    return OccupancyGrid(free, None, resolution, tuple(origin), p, "movingai")


def load_occupancy_grid(path: str | os.PathLike, **options: Any) -> OccupancyGrid:
    """Read a grid map: a ROS map_server `.yaml` (see `read_ros_map`) or a MovingAI
    `.map` (see `read_movingai_map`; `resolution=` and `origin=` place it).

    Host side, not jitted.
    """
    p = os.fspath(path)
    suffix = os.path.splitext(p)[1].lower()
    if suffix in (".yaml", ".yml"):
        if options:
            raise EnvironmentError(
                f"{p}: {', '.join(sorted(options))}: a ROS map takes its resolution and origin "
                "from the YAML file"
            )
        return read_ros_map(p)
    if suffix == ".map":
        unknown = set(options) - {"resolution", "origin"}
        if unknown:
            raise EnvironmentError(f"{p}: unknown option(s) {', '.join(sorted(unknown))}")
        return read_movingai_map(p, **options)
    raise EnvironmentFormatError(
        f"{p}: unknown grid map suffix {suffix!r} (expected .yaml, .yml or .map)"
    )


@dataclasses.dataclass(frozen=True, eq=False)
class Scenarios:
    """Start/goal problems of a MovingAI `.scen` file, in world coordinates.

    Attributes (N problems):

    - `buckets`: `(N,)` int, the difficulty bucket of each problem;
    - `maps`: tuple of N map names as written in the file;
    - `map_sizes`: `(N, 2)` int `(width, height)` of the map;
    - `start_cells`, `goal_cells`: `(N, 2)` int MovingAI cells `(x, y)` (column,
      row from the top);
    - `starts`, `goals`: `(N, 2)` float64 world points: the **centres** of those
      cells, `origin + resolution * (x + 0.5, height - y - 0.5)` (rotated by yaw),
      the same convention as `read_movingai_map`;
    - `optimal`: `(N,)` the optimal octile path length times `resolution`
      (8-connected moves, diagonal sqrt(2), no corner cutting);
    - `version`: the file's version number (0 if it has no version line).
    """

    buckets: np.ndarray
    maps: tuple[str, ...]
    map_sizes: np.ndarray
    start_cells: np.ndarray
    goal_cells: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    optimal: np.ndarray
    version: float = 1.0

    def __len__(self) -> int:
        return int(self.buckets.shape[0])

    def subset(self, index: Any) -> Scenarios:
        """The problems selected by `index` (a bool mask or integer indices)."""
        idx = np.arange(len(self))[np.asarray(index)]
        return Scenarios(
            self.buckets[idx], tuple(self.maps[i] for i in idx.tolist()), self.map_sizes[idx],
            self.start_cells[idx], self.goal_cells[idx], self.starts[idx], self.goals[idx],
            self.optimal[idx], self.version,
        )

    def __repr__(self) -> str:
        nb = len(np.unique(self.buckets)) if len(self) else 0
        return f"Scenarios({len(self)} problems, {nb} buckets, version {self.version:g})"


def load_scenarios(
    path: str | os.PathLike,
    grid: Any = None,
    *,
    resolution: float = 1.0,
    origin: Sequence[float] = (0.0, 0.0, 0.0),
) -> Scenarios:
    """Read a MovingAI scenario file (`.scen`): a `version` line, then one problem
    per line: bucket, map, map width, map height, start x, start y, goal x, goal y,
    optimal length (tab-separated).

    `grid`: an `OccupancyGrid` or an `Environment` loaded from the matching `.map`
    (its resolution and origin place the points, and each line's width and height
    must match it); otherwise `resolution` and `origin` do. Points are cell centres
    in the convention of `read_movingai_map`. Host side, not jitted.

    **Raises** `EnvironmentFormatError` for an unreadable file or line, a cell
    outside its map, or a size that differs from `grid`'s.
    """
    p = os.fspath(path)
    g = getattr(grid, "grid", grid)  # an Environment carries its grid
    if grid is not None and not isinstance(g, OccupancyGrid):
        raise EnvironmentError(
            "grid must be an OccupancyGrid or an Environment built from one, got "
            f"{type(grid).__name__}"
        )
    try:
        with open(p, encoding="utf-8", errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError as e:
        raise EnvironmentFormatError(f"{p}: cannot read the file: {e.strerror or e}") from None
    version = 0.0
    start = 0
    while start < len(lines) and not lines[start].strip():
        start += 1
    if start < len(lines) and lines[start].strip().lower().startswith("version"):
        parts = lines[start].split()
        try:
            version = float(parts[1])
        except (IndexError, ValueError):
            raise EnvironmentFormatError(f"{p}: line {start + 1}: malformed version line") from None
        start += 1
    buckets, maps, nums = [], [], []
    for k in range(start, len(lines)):
        line = lines[k]
        if not line.strip():
            continue
        parts = line.split("\t") if "\t" in line else line.split()
        parts = [s.strip() for s in parts if s.strip() != ""]
        if len(parts) != 9:
            raise EnvironmentFormatError(
                f"{p}: line {k + 1}: expected 9 fields (bucket, map, width, height, start x, "
                f"start y, goal x, goal y, optimal length), got {len(parts)}"
            )
        try:
            b = int(parts[0])
            ints = [int(s) for s in parts[2:8]]
            opt = float(parts[8])
        except ValueError:
            raise EnvironmentFormatError(
                f"{p}: line {k + 1}: malformed number in {line!r}"
            ) from None
        w, h, sx, sy, gx, gy = ints
        for name, x, y in (("start", sx, sy), ("goal", gx, gy)):
            if not (0 <= x < w and 0 <= y < h):
                raise EnvironmentFormatError(
                    f"{p}: line {k + 1}: {name} cell ({x}, {y}) is outside the {w} x {h} map"
                )
        if g is not None and (h, w) != g.shape:
            raise EnvironmentFormatError(
                f"{p}: line {k + 1}: map size {w} x {h} differs from the grid's "
                f"{g.shape[1]} x {g.shape[0]}"
            )
        buckets.append(b)
        maps.append(parts[1])
        nums.append([w, h, sx, sy, gx, gy, opt])
    arr = np.asarray(nums, dtype=np.float64).reshape(-1, 7)
    if g is None:
        res, org = float(resolution), _origin(origin, "origin")
    else:
        res, org = g.resolution, g.origin
    sizes = arr[:, :2].astype(np.int64)
    s_cells = arr[:, 2:4].astype(np.int64)
    g_cells = arr[:, 4:6].astype(np.int64)

    def centres(cells: np.ndarray) -> np.ndarray:
        uv = np.stack([cells[:, 0] + 0.5, sizes[:, 1] - cells[:, 1] - 0.5], axis=1)
        return _apply(_affine(res, org), uv)

    return Scenarios(
        buckets=np.asarray(buckets, dtype=np.int64),
        maps=tuple(maps),
        map_sizes=sizes,
        start_cells=s_cells,
        goal_cells=g_cells,
        starts=centres(s_cells),
        goals=centres(g_cells),
        optimal=arr[:, 6] * res,
        version=version,
    )
