"""CellComplex + Plan -> the padded geometry arrays of a `Field` (host side).

The only place array shapes are chosen: the face slots per cell (`round_faces`),
the point-location bucket grid (`build_grid`) and every padded array of
`FieldGeometry` (`pack_geometry`). The parameters (face vectors, attractors, and
which face rows share a parameter row) come from `params.py`; `assemble.pack`
puts the two together.
"""

from __future__ import annotations

import json
import os
import tempfile
import weakref
from pathlib import Path

import numpy as np
import jax

from .._geometry.complex import CellComplex
from .._plan import Plan
from .types import (CELL_GOAL, CELL_INTERMEDIATE, CELL_UNREACHABLE, Field, FieldGeometry,
                    float_dtype)

__all__ = ["round_faces", "build_grid", "grid_of", "regrid", "plan_arrays", "pack_geometry",
           "goal_distances", "goal_weights", "to_device", "choose_origin", "shift", "bucket",
           "pad_rows", "SHAPE_KEYS", "field_shapes", "fits", "pad_field", "headroom",
           "shared_shapes", "in_process", "SHARE_WORK"]


def round_faces(f: int) -> int:
    """Face slots per cell: the largest face count rounded up to a multiple of 4,
    so maps of similar cells share compiled code."""
    return max(4, -(-int(f) // 4) * 4)


def bucket(n: int, minimum: int = 8) -> int:
    """The padded size of `n` rows: the next power of two (at least `minimum`), so
    that maps of similar size share compiled code (the cost: up to twice the rows
    of the cell tables, which only take memory: padded cells are never visited)."""
    return max(int(minimum), 1 << max(0, int(n) - 1).bit_length())


def pad_rows(a, rows: int, fill=0):
    """`a` with rows of `fill` appended up to `rows` (host side)."""
    a = np.asarray(a)
    if a.shape[0] >= rows:
        return a
    pad = np.full((rows - a.shape[0],) + a.shape[1:], fill, dtype=a.dtype)
    return np.concatenate([a, pad])


def to_device(arrays, dtype):
    """Cast on the host, then one batched transfer: `jnp.asarray(a, dtype)` compiles a
    convert_element_type for every new shape (~10 ms each, most of a first build).
    Float arrays get `dtype`, integer arrays int32, bool arrays stay bool."""
    host = []
    for a in arrays:
        a = np.asarray(a)
        if a.dtype == bool:
            host.append(a)
        elif np.issubdtype(a.dtype, np.integer):
            host.append(a.astype(np.int32))
        else:
            host.append(a.astype(dtype))
    return jax.device_put(host)


#: a map farther than this many times its own extent from the coordinate origin gets a
#: field frame of its own (float32 then still resolves ~1e-6 of the map, not 1e-5)
FAR = 8.0


def choose_origin(bounds) -> np.ndarray | None:
    """The origin of a field's frame: None (the user's frame) for a map near the
    coordinate origin, else the centre of its bounding box (float64)."""
    lo, hi = np.asarray(bounds, np.float64)
    extent = float(np.max(hi - lo)) or 1.0
    if float(np.max(np.abs(np.concatenate([lo, hi])))) <= FAR * extent:
        return None
    return 0.5 * (lo + hi)


def shift(points, origin) -> np.ndarray:
    """Points of the user's frame (float64) in the field's frame."""
    p = np.asarray(points, np.float64)
    return p if origin is None else p - origin


def goal_distances(cx: CellComplex, plan: Plan) -> np.ndarray:
    """Distances of the goal to its cell's face hyperplanes; raises if it is not
    strictly inside."""
    g, goal = plan.goal_cell, plan.goal
    gd = cx.offsets[g] - cx.normals[g] @ goal
    if np.any(gd <= 0):
        raise ValueError(f"goal {goal.tolist()} is not strictly inside its cell {g}")
    return gd


def build_grid(
    cx: CellComplex, buckets_per_cell: float = 2.0, max_buckets: int = 1 << 22, miss: float = 0.1
):
    """Bucket grid over the complex's bounding box (host side, not jitted).

    About `buckets_per_cell * C` buckets, square-ish; each bucket lists every
    cell that meets it (exact polygon/box test in 2-D via shapely's STRtree,
    bounding boxes in higher dimensions), the cell sharing most area first.
    A few buckets (around a vertex where many cells meet) hold far more cells
    than the rest, so the lists are split: `cells (B, K0)` holds the first K0,
    chosen so that they cover all but a fraction `miss` of the area, and
    `overflow (B, K - K0)` the rest, searched only for the points the first
    columns missed. Returns a dict of numpy arrays: lo (d,), inv_h (d,),
    shape (d,), strides (d,), cells (B, K0), overflow (B, K - K0).
    """
    d = cx.dim
    lo, hi = cx.bounds
    ext = np.maximum(hi - lo, 1e-12 * max(1.0, float(np.max(hi - lo))))
    lo = lo - 1e-9 * ext
    ext = ext * (1 + 2e-9)
    target = min(max(1.0, buckets_per_cell * cx.n_cells), max_buckets)
    edges = _breakpoints(cx, max_buckets) if d > 2 else None
    if edges is None:
        h = float(np.prod(ext) / target) ** (1.0 / d)
        shape = np.maximum(1, np.ceil(ext / h)).astype(np.int64)
        h_axis = ext / shape
        # bucket boundaries per axis: (shape_k + 1,) each
        axis_bounds = [lo[k] + h_axis[k] * np.arange(shape[k] + 1) for k in range(d)]
        edges_out = np.zeros((d, 0))
    else:
        shape = np.array([len(e) + 1 for e in edges], dtype=np.int64)
        h_axis = ext / shape  # unused by the device side (grid_inv_h) for breakpoint grids
        axis_bounds = [np.concatenate([[lo[k]], e, [lo[k] + ext[k]]]) for k, e in enumerate(edges)]
        m = max(len(e) for e in edges)
        edges_out = np.full((d, max(m, 1)), np.inf)
        for k, e in enumerate(edges):
            edges_out[k, :len(e)] = e
    strides = np.append(np.cumprod(shape[::-1])[::-1][1:], 1).astype(np.int64)
    n_buckets = int(np.prod(shape))
    if d == 2:
        import shapely

        tree = shapely.STRtree(cx.polygons())
        ij = np.stack(np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij"), -1)
        ij = ij.reshape(-1, 2)
        blo = lo + ij * h_axis
        bhi = blo + h_axis
        boxes = shapely.box(blo[:, 0], blo[:, 1], bhi[:, 0], bhi[:, 1])
        bidx, cidx = tree.query(boxes, predicate="intersects")
        bucket = ij[bidx] @ strides
    else:
        # every bucket meeting each cell's bounding box, vectorised over cells:
        # pair r of cell c is the mixed-radix digit vector of r in the box's counts
        vlo = np.minimum.reduceat(cx.vertex, cx.vertex_start[:-1], axis=0)
        vhi = np.maximum.reduceat(cx.vertex, cx.vertex_start[:-1], axis=0)
        # buckets meeting the box's interior (a box ending on a boundary does not
        # reach into the next bucket); np.searchsorted on each axis's boundaries
        pad = 1e-9 * ext
        a = np.stack([np.searchsorted(axis_bounds[k], vlo[:, k] + pad[k], side="right") - 1
                      for k in range(d)], 1)
        b = np.stack([np.searchsorted(axis_bounds[k], vhi[:, k] - pad[k], side="right") - 1
                      for k in range(d)], 1)
        a = np.clip(a, 0, shape - 1)
        b = np.clip(np.maximum(b, a), 0, shape - 1)
        cnt = b - a + 1
        tot = np.prod(cnt, axis=1)
        cidx = np.repeat(np.arange(cx.n_cells), tot)
        r = np.arange(int(tot.sum())) - np.repeat(np.cumsum(tot) - tot, tot)
        bucket = np.zeros(len(r), dtype=np.int64)
        for k in reversed(range(d)):
            bucket += (a[cidx, k] + r % cnt[cidx, k]) * strides[k]
            r = r // cnt[cidx, k]
    # weight each (bucket, cell) pair by the volume where the bucket meets the
    # cell's bounding box (exact polygon intersections cost more than the whole
    # build), and list each bucket's cells largest share first
    vmin = np.minimum.reduceat(cx.vertex, cx.vertex_start[:-1], axis=0)
    vmax = np.maximum.reduceat(cx.vertex, cx.vertex_start[:-1], axis=0)
    bcoord = np.stack(np.unravel_index(bucket, tuple(shape)), axis=1)
    blo = np.stack([axis_bounds[k][bcoord[:, k]] for k in range(d)], 1)
    bhi = np.stack([axis_bounds[k][bcoord[:, k] + 1] for k in range(d)], 1)
    share = np.prod(
        np.clip(np.minimum(bhi, vmax[cidx]) - np.maximum(blo, vmin[cidx]), 0, None), axis=1
    )
    order = np.lexsort((cidx, -share, bucket))
    bucket, cidx, share = bucket[order], cidx[order], share[order]
    counts = np.bincount(bucket, minlength=n_buckets)
    k = max(1, int(counts.max()) if len(counts) else 1)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pos = np.arange(len(bucket)) - start[bucket]
    cells = np.full((n_buckets, k), -1, dtype=np.int64)
    cells[bucket, pos] = cidx
    # primary width: the fewest columns whose cells hold all but `miss` of the area
    k0 = k
    total = share.sum()
    if total > 0 and k > 1:
        tail = np.array([share[pos >= j].sum() for j in range(1, k + 1)]) / total
        k0 = int(np.argmax(tail <= miss)) + 1
    return dict(lo=lo, inv_h=1.0 / h_axis, shape=shape, strides=strides,
                cells=cells[:, :k0], overflow=cells[:, k0:], edges=edges_out)


def grid_of(geom: FieldGeometry, origin: np.ndarray | None = None) -> dict:
    """The location grid of a packed field as the host dict `build_grid` returns
    (to reuse it for a field of the same cells), back in the user's frame (the
    field's `origin` added; its tables keep their padded, bucketed shapes)."""
    names = ("lo", "inv_h", "shape", "strides", "cells", "overflow", "edges")
    g = {k: np.asarray(getattr(geom, "grid_" + k)) for k in names}
    # undo the bucketed padding (`_bucket_grid`): rows past the grid's buckets and
    # trailing candidate columns that no bucket uses, so that a grid rebuilt from
    # this one (`regrid`) lays its candidates out as one built from the cells would
    B = int(np.prod(g["shape"]))
    for k in ("cells", "overflow"):
        t = g[k][:B]
        used = np.flatnonzero(np.any(t >= 0, axis=0))
        g[k] = t[:, : (int(used[-1]) + 1 if len(used) else (1 if k == "cells" else 0))]
    if origin is not None:
        g["lo"] = g["lo"].astype(np.float64) + origin
        g["edges"] = g["edges"].astype(np.float64) + origin[:, None]
    return g


def regrid(grid: dict, cx: CellComplex, old_to_new: np.ndarray, first_new: int) -> dict:
    """The location grid of `cx`, made from `grid` (a 2-D uniform grid of a complex
    that differs from `cx` only in a few cells) instead of from scratch (host side).

    `old_to_new`: the new index of every old cell (-1 for the cells replaced);
    cells `first_new:` of `cx` are the new ones (they cover exactly what the
    replaced cells covered). The bucket geometry is kept; the buckets meeting the
    new cells' bounding box list again every cell that meets them, largest share
    first, as `build_grid` orders them; elsewhere only the cell ids are renumbered.
    The primary width `K0` is kept and the overflow columns grow if a bucket needs
    more.
    """
    import shapely

    if cx.dim != 2 or grid["edges"].shape[1]:
        raise ValueError("regrid works on 2-D uniform grids")
    old_to_new = np.asarray(old_to_new)
    k0 = grid["cells"].shape[1]
    rows = np.concatenate([grid["cells"], grid["overflow"]], axis=1)
    rows = np.where(rows >= 0, old_to_new[np.maximum(rows, 0)], -1)
    shape, strides = grid["shape"].astype(np.int64), grid["strides"].astype(np.int64)
    h = 1.0 / grid["inv_h"]
    lo = grid["lo"]
    new = np.arange(first_new, cx.n_cells)
    rs = cx.vertex_start
    vrows = np.concatenate([np.arange(rs[c], rs[c + 1]) for c in new])
    v = cx.vertex[vrows]
    a = np.clip(np.floor((np.array([v[:, 0].min(), v[:, 1].min()]) - lo) / h).astype(np.int64), 0, shape - 1)
    b = np.clip(np.floor((np.array([v[:, 0].max(), v[:, 1].max()]) - lo) / h).astype(np.int64), 0, shape - 1)
    ij = np.stack(np.meshgrid(np.arange(a[0], b[0] + 1), np.arange(a[1], b[1] + 1), indexing="ij"), -1)
    ij = ij.reshape(-1, 2)
    bucket = ij @ strides
    # the old cells still listed there, and the new cells meeting each bucket
    old = rows[bucket]
    bi, kk = np.nonzero(old >= 0)
    b_old, c_old = bucket[bi], old[bi, kk]
    owner = np.repeat(np.arange(new.size), np.diff(rs)[new])
    tree = shapely.STRtree(shapely.polygons(shapely.linearrings(v, indices=owner)))
    pad = 1e-6 * h  # the device finds buckets in float32: list a cell grazing a bucket too
    blo = lo + ij * h - pad
    bhi = lo + ij * h + h + pad
    qi, ci = tree.query(shapely.box(blo[:, 0], blo[:, 1], bhi[:, 0], bhi[:, 1]), predicate="intersects")
    bk = np.concatenate([b_old, bucket[qi]])
    ck = np.concatenate([c_old, new[ci]])
    starts = cx.vertex_start[:-1]
    x, y = cx.vertex[:, 0], cx.vertex[:, 1]
    vmin = np.stack([np.minimum.reduceat(x, starts)[ck], np.minimum.reduceat(y, starts)[ck]], 1)
    vmax = np.stack([np.maximum.reduceat(x, starts)[ck], np.maximum.reduceat(y, starts)[ck]], 1)
    bc = np.stack(np.unravel_index(bk, tuple(shape)), axis=1)
    b0 = lo + bc * h
    share = np.prod(np.clip(np.minimum(b0 + h, vmax) - np.maximum(b0, vmin), 0, None), axis=1)
    order = np.lexsort((ck, -share, bk))
    bk, ck = bk[order], ck[order]
    counts = np.bincount(bk, minlength=int(np.prod(shape)))
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pos = np.arange(len(bk)) - first[bk]
    width = max(rows.shape[1], int(pos.max()) + 1 if len(pos) else 1)
    out = np.full((rows.shape[0], width), -1, dtype=np.int64)
    out[:, : rows.shape[1]] = rows
    out[bucket] = -1
    out[bk, pos] = ck
    return dict(grid, cells=out[:, :k0], overflow=out[:, k0:])


def _breakpoints(cx: CellComplex, max_buckets: int, per_axis: int = 64, per_cell: float = 8.0):
    """Per-axis bucket boundaries from the cells' own coordinates, or None.

    For a rectilinear complex (box worlds) the distinct vertex coordinates on each
    axis are few, and a grid with exactly those boundaries puts about one cell in
    each bucket, where a uniform grid (say 5 buckets per axis in 6-D) lists dozens.
    Used when every axis has at most `per_axis` distinct coordinates and the grid
    has at most `per_cell` buckets per cell (and `max_buckets`); coordinates closer
    than 1e-9 of the extent are merged."""
    lo, hi = cx.bounds
    ext = float(np.max(hi - lo)) or 1.0
    out = []
    for k in range(cx.dim):
        v = np.unique(np.round(cx.vertex[:, k] / (1e-9 * ext)) * (1e-9 * ext))
        v = v[(v > lo[k] + 1e-9 * ext) & (v < hi[k] - 1e-9 * ext)]
        if len(v) + 1 > per_axis:
            return None
        out.append(v)
    n = int(np.prod([len(v) + 1 for v in out]))
    if n > min(max_buckets, per_cell * cx.n_cells):
        return None
    return out


def plan_arrays(cx: CellComplex, plan: Plan, face_slot: np.ndarray, max_faces: int,
                rows: int | None = None):
    """The padded arrays of `FieldGeometry` that change with the plan (host side):
    `neighbor (C, F)`, `face_corner (C, F)`, `face_slot (C, F)`, `exit_face (C,)` and
    `cell_kind (C,)` (intermediate, goal or unreachable; constant cell fields are set
    by `params.apply_families`), with `rows` >= C cell rows (padded cells
    unreachable). `face_corner` follows the neighbours: a closed door's ends are
    corners of the free space too."""
    C, F = cx.n_cells, int(max_faces)
    R = C if rows is None else int(rows)
    fc, fl = cx.face_cell, cx.face_local
    neighbor = np.full((R, F), -1, dtype=np.int64)
    slot = np.zeros((R, F), dtype=np.int64)
    corner = np.zeros((R, F), dtype=bool)
    neighbor[fc, fl] = cx.face_neighbor
    slot[fc, fl] = face_slot
    corner[fc, fl] = cx.boundary_corners()
    kind = np.full(R, CELL_UNREACHABLE, dtype=np.int64)
    kind[:C] = np.where(plan.reachable, CELL_INTERMEDIATE, CELL_UNREACHABLE)
    kind[plan.goal_cell] = CELL_GOAL
    return neighbor, corner, slot, pad_rows(plan.exit_face, R, -1), kind


def _cols(a, cols: int, fill):
    """`a (rows, k, ...)` with columns of `fill` appended up to `cols` (host side)."""
    a = np.asarray(a)
    if a.shape[1] >= cols:
        return a
    pad = np.full((a.shape[0], cols - a.shape[1]) + a.shape[2:], fill, a.dtype)
    return np.concatenate([a, pad], axis=1)


def _bucket_grid(grid: dict, cell_rows: int):
    """The grid's tables padded to bucketed shapes (rows of candidates to a power of
    two, at least 4 per cell row - the default grid has about 2 buckets per cell -,
    candidate columns to even counts, overflow columns (searched only for the points
    the first columns miss) to a power of two, at least 8, so maps with and without
    crowded buckets run the same program, breakpoints to a power of two);
    -1 candidates and +inf breakpoints are never selected."""
    cells, over, edges = grid["cells"], grid["overflow"], grid["edges"]
    rows = bucket(max(cells.shape[0], 4 * cell_rows))
    cells = _cols(pad_rows(cells, rows, -1), -(-cells.shape[1] // 2) * 2, -1)
    over = _cols(pad_rows(over, rows, -1), bucket(over.shape[1], 8), -1)
    if edges.shape[1]:
        edges = _cols(edges, bucket(edges.shape[1], 2), np.inf)
    return cells, over, edges


def goal_weights(cx: CellComplex, plan: Plan, rows: int, max_faces: int,
                 goal_radius: float | None = None):
    """`face_weight (rows, max_faces)` (1 on every face, 1 / distance to the goal on
    the goal cell's faces) and the goal radius (default: half the goal's distance to
    its cell's faces, at most 5% of the map diameter; checked to be in range)."""
    weight = np.zeros((int(rows), int(max_faces)))
    weight[cx.face_cell, cx.face_local] = 1.0
    gd = goal_distances(cx, plan)
    weight[plan.goal_cell, : len(gd)] = 1.0 / gd
    if goal_radius is None:
        lo, hi = cx.bounds
        goal_radius = min(0.5 * float(gd.min()), 0.05 * float(np.linalg.norm(hi - lo)))
    if not (0 < goal_radius <= gd.min()):
        raise ValueError(
            f"goal_radius must be in (0, {gd.min():.6g}] (the goal's distance to its cell's "
            f"faces), got {goal_radius}"
        )
    return weight, goal_radius


def pack_geometry(
    cx: CellComplex,
    plan: Plan,
    face_slot: np.ndarray,
    *,
    goal_radius: float | None = None,
    buckets_per_cell: float = 2.0,
    grid: dict | None = None,
    dtype=None,
    origin: np.ndarray | None = None,
) -> tuple[FieldGeometry, float]:
    """The padded `FieldGeometry` of a complex and plan (host side, not jitted).

    `face_slot (E,)`: the parameter row of every face row of the complex (from
    `params.face_slots`). `goal_radius` (default: half the goal's distance to its
    cell's faces, at most 5% of the map diameter) is the radius of the ball in
    which the field decays smoothly to zero at the goal. `grid`: a location grid
    from `build_grid` to reuse (the same cells), else one is built. `origin`
    (`choose_origin`): the arrays are in the frame `x - origin` (float64 shifts on
    the host, then one cast). Returns the geometry and the goal radius used.
    """
    dtype = float_dtype() if dtype is None else dtype
    n_cells, d = bucket(cx.n_cells), cx.dim   # padded cells: no faces, unreachable
    F = round_faces(cx.face_counts.max())
    fc, fl = cx.face_cell, cx.face_local
    normals = np.zeros((n_cells, F, d))
    offsets = np.ones((n_cells, F))
    mask = np.zeros((n_cells, F), dtype=bool)
    normals[fc, fl] = cx.face_normal
    offsets[fc, fl] = cx.face_offset if origin is None else cx.face_offset - cx.face_normal @ origin
    mask[fc, fl] = True
    neighbor, corner, slot, exit_face, kind = plan_arrays(cx, plan, face_slot, F, n_cells)
    goal = plan.goal
    weight, goal_radius = goal_weights(cx, plan, n_cells, F, goal_radius)
    bounds = cx.bounds
    if grid is None:
        grid = build_grid(cx, buckets_per_cell=buckets_per_cell)
    scale = float(np.max(np.abs(shift(bounds, origin)))) or 1.0
    tol = 64 * float(np.finfo(dtype).eps) * scale
    names = ("normals", "offsets", "face_mask", "face_weight", "neighbor", "face_corner", "face_slot",
             "exit_face", "cell_kind", "goal", "goal_radius", "locate_tol", "grid_lo",
             "grid_inv_h", "grid_shape", "grid_strides", "grid_cells", "grid_overflow",
             "grid_edges")
    cells, over, edges = _bucket_grid(grid, n_cells)
    edges = edges if origin is None else edges - origin[:, None]
    host = (normals, offsets, mask, weight, neighbor, corner, slot, exit_face, kind, shift(goal, origin),
            np.float64(goal_radius), np.float64(tol), shift(grid["lo"], origin), grid["inv_h"],
            grid["shape"], grid["strides"], cells, over, edges)
    geom = FieldGeometry(**dict(zip(names, to_device(host, dtype))))
    return geom, float(goal_radius)


#: the array sizes of a packed field that its compiled programs depend on (besides
#: the dimension and dtype): cell rows, face slots per cell, face-vector rows, grid
#: rows, primary and overflow candidate columns, grid breakpoints per axis
SHAPE_KEYS = ("cells", "faces", "slots", "grid_rows", "grid_cols", "overflow_cols", "edge_cols")


def field_shapes(field) -> dict:
    """The padded sizes of `field`'s arrays (`SHAPE_KEYS`), plus `dim` and `dtype`."""
    g = field.geometry
    return dict(cells=int(g.n_cells), faces=int(g.max_faces),
                slots=int(field.params.face_vectors.shape[0]),
                grid_rows=int(g.grid_cells.shape[0]), grid_cols=int(g.grid_cells.shape[1]),
                overflow_cols=int(g.grid_overflow.shape[1]), edge_cols=int(g.grid_edges.shape[1]),
                dim=int(g.dim), dtype=str(np.dtype(g.normals.dtype)))


def fits(shapes: dict, into: dict) -> bool:
    """Whether a field of `shapes` can be padded to `into` (`pad_field`): same
    dimension and dtype, no size smaller, and a uniform grid stays uniform (no
    breakpoints) while a rectilinear one keeps some."""
    if shapes["dim"] != into["dim"] or shapes["dtype"] != into["dtype"]:
        return False
    if (shapes["edge_cols"] == 0) != (into["edge_cols"] == 0):
        return False
    return all(into[k] >= shapes[k] for k in SHAPE_KEYS)


def pad_field(field, shapes: dict):
    """`field` with its arrays padded to the larger sizes `shapes` (`field_shapes`
    keys; `fits(field_shapes(field), shapes)` must hold): more padded cells (no
    faces, unreachable), face slots (masked, no neighbour), face-vector rows,
    grid rows and candidate columns (-1) and breakpoints (+inf), all as
    `pack_geometry` pads. Evaluations and rollouts are unchanged (to rounding:
    a longer product of exact 1s may associate differently); the point is that
    fields of different maps padded to the same sizes run the same compiled
    programs (`shared_shapes`)."""
    import dataclasses

    have = field_shapes(field)
    if not fits(have, shapes):
        raise ValueError(f"a field of sizes {have} cannot be padded to {shapes}")
    if all(have[k] == shapes[k] for k in SHAPE_KEYS):
        return field
    g, p = field.geometry, field.params
    C, F, B = shapes["cells"], shapes["faces"], shapes["grid_rows"]
    # (array, fill, rows, columns): cell rows and face columns as `pack_geometry` pads
    padded = dict(
        normals=(g.normals, 0, C, F), offsets=(g.offsets, 1, C, F),
        face_mask=(g.face_mask, False, C, F), face_weight=(g.face_weight, 0, C, F),
        neighbor=(g.neighbor, -1, C, F), face_corner=(g.face_corner, False, C, F),
        face_slot=(g.face_slot, 0, C, F), exit_face=(g.exit_face, -1, C, None),
        cell_kind=(g.cell_kind, CELL_UNREACHABLE, C, None),
        grid_cells=(g.grid_cells, -1, B, shapes["grid_cols"]),
        grid_overflow=(g.grid_overflow, -1, B, shapes["overflow_cols"]),
        grid_edges=(g.grid_edges, np.inf, 0, shapes["edge_cols"]),
        attractor=(p.attractor, 0, C, None), face_vectors=(p.face_vectors, 0, shapes["slots"], None))
    host = []
    for a, fill, rows, cols in padded.values():
        a = pad_rows(np.asarray(a), rows, fill)
        host.append(a if cols is None else _cols(a, cols, fill))
    new = dict(zip(padded, jax.device_put(host)))  # one transfer; dtypes kept
    geom = dataclasses.replace(g, **{k: v for k, v in new.items() if hasattr(g, k)})
    params = dataclasses.replace(p, attractor=new["attractor"], face_vectors=new["face_vectors"])
    return dataclasses.replace(field, geometry=geom, params=params)


#: the file in the cache directory listing the padded sizes programs were compiled for
SHAPES_FILE = "shapes.json"
#: a recorded size is used only if it pads the field's cells at most this much
MAX_CELL_PADDING = 4


def headroom(shapes: dict) -> dict:
    """Sizes a little larger than `shapes` (`jaxfield._field.pack.field_shapes`), so
    that maps of up to twice the cells and four more faces per cell fit: cell, slot
    and grid rows and breakpoints doubled, faces + 4, candidate columns + 2,
    overflow columns doubled."""
    out = dict(shapes)
    out.update(cells=2 * shapes["cells"], faces=shapes["faces"] + 4,
               grid_rows=2 * shapes["grid_rows"], grid_cols=shapes["grid_cols"] + 2,
               overflow_cols=2 * shapes["overflow_cols"], edge_cols=2 * shapes["edge_cols"])
    out["slots"] = max(2 * shapes["slots"], out["cells"] * out["faces"])
    return out


def _recorded(directory: Path) -> list:
    try:
        with open(directory / SHAPES_FILE) as f:
            rec = json.load(f)
        return [r for r in rec if isinstance(r, dict)] if isinstance(rec, list) else []
    except (OSError, ValueError):
        return []


def _record(directory: Path, shapes: dict) -> None:
    """Append `shapes` to the directory's list (atomically: write, then rename)."""
    rec = _recorded(directory)
    if shapes in rec:
        return
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".shapes", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(rec + [shapes], f)
        os.replace(tmp, directory / SHAPES_FILE)
    except OSError:
        pass  # a read-only cache still serves what it holds


def shared_shapes(field, directory: str | os.PathLike | None):
    """`field` padded to sizes whose programs the cache in `directory` may hold.

    The smallest recorded sizes (`shapes.json`) that hold the field and pad its
    cell rows at most `MAX_CELL_PADDING`-fold; otherwise `headroom` of the field's
    own sizes, recorded for the next map. `directory=None` (cache off) and fields
    that are not packed polygonal fields (CAD) are returned as they are.
    Evaluations and rollouts of the padded field equal the field's (to rounding).
    """
    if directory is None or not isinstance(field, Field):
        return field
    directory = Path(directory)
    have = field_shapes(field)
    recorded = [r for r in _recorded(directory)
                if set(SHAPE_KEYS) <= set(r) and "dim" in r and "dtype" in r]
    target = _smallest_fit(have, recorded)
    if target is None:
        target = headroom(have)
        _record(directory, target)
    if target not in _SIZES:  # `in_process` then keeps this field as it is
        _SIZES.append(target)
    return pad_field(field, target)


def _smallest_fit(have: dict, sizes: list, max_padding: float | None = MAX_CELL_PADDING):
    """The smallest of `sizes` that holds a field of sizes `have` and pads its cell
    rows at most `max_padding`-fold (None: any); None if there is none."""
    ok = [r for r in sizes if fits(have, r)
          and (max_padding is None or r["cells"] <= max_padding * have["cells"])]
    return min(ok, key=lambda r: tuple(r[k] for k in SHAPE_KEYS)) if ok else None


#: work (points to evaluate or locate, or starts x steps of a rollout) up to which
#: the public functions run a field padded to sizes shared in this process
#: (`in_process`); bigger work pays its own compilation, not the padding
SHARE_WORK = 1_000_000
_SIZES: list = []  # the padded sizes used in this process
_RECENT: list = []  # (weak references to a field's arrays, its info, its padded copy), newest last
_RECENT_KEEP = 8


def in_process(field, work: int):
    """`field` padded to sizes shared with the fields used before it in this process,
    for small `work` (at most `SHARE_WORK`): the first evaluation or rollout of a new
    map of similar size runs the programs compiled for an earlier one instead of
    compiling its own (~2-8 s each on a 2-core CPU), as the command line does across
    processes (`shared_shapes`). The padded sizes are the smallest used before that
    hold the field and pad its cell rows at most `MAX_CELL_PADDING`-fold, else
    `headroom` of its own, remembered for the next map. The padded copy of the
    last few fields is kept, so a loop of small calls pads once. Results equal the
    field's (padded cells are never visited, padded faces multiply the bump by
    exactly 1; `tests/test_cache.py` checks it).

    The field is returned as it is for bigger work, for a field that is not a packed
    polygonal `Field`, for traced arrays (inside `jax.jit` or `jax.grad`, where the
    caller's own program is compiled anyway) and with `JAXFIELD_SHARED_SHAPES=0`."""
    if work > SHARE_WORK or not isinstance(field, Field) \
            or os.environ.get("JAXFIELD_SHARED_SHAPES", "1") == "0":
        return field
    leaves = tuple(jax.tree_util.tree_leaves(field))  # a field is its arrays (and its info)
    if any(isinstance(a, jax.core.Tracer) for a in leaves):
        return field
    for refs, info, padded in reversed(_RECENT):
        if info is field.info and len(refs) == len(leaves) \
                and all(r() is a for r, a in zip(refs, leaves)):
            return padded
    have = field_shapes(field)
    target = _smallest_fit(have, _SIZES)
    if target is None:
        target = headroom(have)
        _SIZES.append(target)
    padded = pad_field(field, target)
    try:
        refs = tuple(weakref.ref(a) for a in leaves)
    except TypeError:  # pragma: no cover - arrays that take no weak reference: no reuse
        return padded
    _RECENT.append((refs, field.info, padded))
    del _RECENT[:-_RECENT_KEEP]
    return padded
