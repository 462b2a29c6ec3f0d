"""Point location: a uniform bucket grid built at packing time, a walk along
the adjacency for tracking.

Host side (`build_grid`, numpy/shapely) chooses every shape; device side
(`locate_point`, `walk_point`) is written for one point and vmapped.

Tie-breaking: among the candidate cells that contain a point (within
`locate_tol`), the one whose binding face is farthest (the most interior) wins;
on an exact tie, the lowest candidate position, i.e. the lowest cell id, wins.
Points on shared faces and vertices therefore get a deterministic cell.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from ._compact import on_subset, row_map
from ._complex import CellComplex
from ._types import FieldGeometry

__all__ = ["build_grid", "locate_point", "locate_points", "walk_point", "best_of"]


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


def best_of(geom: FieldGeometry, x, candidates):
    """The candidate (a `(K,)` int array, -1 = none) that contains x most deeply, or -1."""
    ok = candidates >= 0
    safe = jnp.where(ok, candidates, 0)
    n = geom.normals[safe]  # (K, F, d)
    viol = jnp.einsum("kfd,d->kf", n, x) - geom.offsets[safe]
    slack = jnp.max(jnp.where(geom.face_mask[safe], viol, -jnp.inf), axis=1)
    slack = jnp.where(ok, slack, jnp.inf)
    k = jnp.argmin(slack)  # first minimum: the lowest cell id among exact ties
    inside = slack[k] <= geom.locate_tol  # False for NaN coordinates
    return jnp.where(inside, candidates[k], -1).astype(jnp.int32)


def _bucket_row(geom: FieldGeometry, x, below: bool = False):
    """Row of x's bucket. On a breakpoint grid a coordinate exactly on an edge
    belongs to the bucket above it, or with `below` to the one below it."""
    if geom.grid_edges.shape[1]:  # breakpoint grid (static shape): count the edges below x
        cmp = (x[:, None] > geom.grid_edges) if below else (x[:, None] >= geom.grid_edges)
        b = jnp.sum(cmp, axis=1).astype(jnp.int32)
    else:
        b = jnp.floor((x - geom.grid_lo) * geom.grid_inv_h).astype(jnp.int32)
    b = jnp.clip(b, 0, geom.grid_shape - 1)
    return jnp.sum(b * geom.grid_strides)


def locate_point(geom: FieldGeometry, x):
    """Cell id of one point via the bucket grid (all columns); -1 outside the free space."""
    row = _bucket_row(geom, x)
    cand = jnp.concatenate([geom.grid_cells[row], geom.grid_overflow[row]])
    return best_of(geom, x, cand)


def locate_points(geom: FieldGeometry, points):
    """Cell ids of `points (N, d)`: the primary columns for every point, then the
    overflow columns only for the points they missed, gathered into fixed-size
    chunks (a `while_loop` over chunks; typically one). Same answers as
    `vmap(locate_point)` except that on a face shared by a primary and an
    overflow candidate the primary one wins."""
    def primary(x):
        r = _bucket_row(geom, x)
        return r, best_of(geom, x, geom.grid_cells[r])

    rows, found = row_map(primary, points)
    n = points.shape[0]
    if geom.grid_overflow.shape[1]:
        miss = (found < 0) & (geom.grid_overflow[rows, 0] >= 0)

        def overflow(p, r):
            return (row_map(lambda x, rr: best_of(geom, x, geom.grid_overflow[rr]), p, r),)

        (found,) = on_subset(miss, overflow, (points, rows), (found,), size=max(64, n // 16))
    if geom.grid_edges.shape[1]:
        # breakpoint grids list a cell only in the buckets its interior meets: a
        # point exactly on an edge may lie in a cell of the bucket below
        def below(p):
            return (row_map(lambda x: best_of(geom, x, geom.grid_cells[_bucket_row(geom, x, True)]), p),)

        tie = (found < 0) & jnp.any(points[:, :, None] == geom.grid_edges[None], axis=(1, 2))
        (found,) = on_subset(tie, below, (points,), (found,), size=max(64, n // 16))
    return found


def walk_point(geom: FieldGeometry, x, c):
    """One step of the adjacency walk: the best of cell c and its neighbours, or -1."""
    c = jnp.asarray(c, jnp.int32)
    safe = jnp.where(c >= 0, c, 0)
    cand = jnp.concatenate([safe[None], geom.neighbor[safe]])
    cand = jnp.where(c >= 0, cand, -1)
    return best_of(geom, x, cand)
