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

from ._complex import CellComplex
from ._kernel import slack_at
from ._types import FieldGeometry

__all__ = ["build_grid", "locate_point", "walk_point", "best_of"]


def build_grid(cx: CellComplex, buckets_per_cell: float = 2.0, max_buckets: int = 1 << 22):
    """Bucket grid over the complex's bounding box (host side, not jitted).

    About `buckets_per_cell * C` buckets, square-ish; each bucket lists every
    cell that meets it (exact polygon/box test in 2-D via shapely's STRtree,
    bounding boxes in higher dimensions). Returns a dict of numpy arrays:
    lo (d,), inv_h (d,), shape (d,), strides (d,), cells (B, K).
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
        pairs_b, pairs_c = [], []
        for c, v in enumerate(cx.vertices):
            a = np.clip(np.floor((v.min(0) - lo) / h_axis).astype(np.int64), 0, shape - 1)
            b = np.clip(np.floor((v.max(0) - lo) / h_axis).astype(np.int64), 0, shape - 1)
            rng = np.stack(np.meshgrid(*[np.arange(a[k], b[k] + 1) for k in range(d)], indexing="ij"), -1)
            idx = rng.reshape(-1, d) @ strides
            pairs_b.append(idx)
            pairs_c.append(np.full(len(idx), c))
        bucket, cidx = np.concatenate(pairs_b), np.concatenate(pairs_c)
    order = np.lexsort((cidx, bucket))
    bucket, cidx = bucket[order], cidx[order]
    counts = np.bincount(bucket, minlength=n_buckets)
    k = max(1, int(counts.max()) if len(counts) else 1)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pos = np.arange(len(bucket)) - start[bucket]
    cells = np.full((n_buckets, k), -1, dtype=np.int64)
    cells[bucket, pos] = cidx
    return dict(lo=lo, inv_h=1.0 / h_axis, shape=shape, strides=strides, cells=cells)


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


def locate_point(geom: FieldGeometry, x):
    """Cell id of one point via the bucket grid; -1 outside the free space."""
    b = jnp.floor((x - geom.grid_lo) * geom.grid_inv_h).astype(jnp.int32)
    b = jnp.clip(b, 0, geom.grid_shape - 1)
    row = jnp.sum(b * geom.grid_strides)
    return best_of(geom, x, geom.grid_cells[row])


def walk_point(geom: FieldGeometry, x, c):
    """One step of the adjacency walk: the best of cell c and its neighbours, or -1."""
    c = jnp.asarray(c, jnp.int32)
    safe = jnp.where(c >= 0, c, 0)
    cand = jnp.concatenate([safe[None], geom.neighbor[safe]])
    cand = jnp.where(c >= 0, cand, -1)
    return best_of(geom, x, cand)
