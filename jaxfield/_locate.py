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
    h = float(np.prod(ext) / target) ** (1.0 / d)
    shape = np.maximum(1, np.ceil(ext / h)).astype(np.int64)
    h_axis = ext / shape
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
        a = np.clip(np.floor((vlo - lo) / h_axis).astype(np.int64), 0, shape - 1)
        b = np.clip(np.floor((vhi - lo) / h_axis).astype(np.int64), 0, shape - 1)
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
    blo = lo + bcoord * h_axis
    share = np.prod(
        np.clip(np.minimum(blo + h_axis, vmax[cidx]) - np.maximum(blo, vmin[cidx]), 0, None), axis=1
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
                cells=cells[:, :k0], overflow=cells[:, k0:])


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


def _bucket_row(geom: FieldGeometry, x):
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
    k1 = geom.grid_overflow.shape[1]
    if k1 == 0:
        return found
    miss = (found < 0) & (geom.grid_overflow[rows, 0] >= 0)

    def overflow(p, r):
        return (row_map(lambda x, rr: best_of(geom, x, geom.grid_overflow[rr]), p, r),)

    n = points.shape[0]
    (found,) = on_subset(miss, overflow, (points, rows), (found,), size=max(64, n // 16))
    return found


def walk_point(geom: FieldGeometry, x, c):
    """One step of the adjacency walk: the best of cell c and its neighbours, or -1."""
    c = jnp.asarray(c, jnp.int32)
    safe = jnp.where(c >= 0, c, 0)
    cand = jnp.concatenate([safe[None], geom.neighbor[safe]])
    cand = jnp.where(c >= 0, cand, -1)
    return best_of(geom, x, cand)
