"""Point location on the device: the bucket grid built at packing time
(`pack.build_grid`), a walk along the adjacency for tracking.

Written for one point (`locate_point`, `walk_point`) and vmapped; the grid's
shapes were chosen on the host by `pack.build_grid`.

Tie-breaking: among the candidate cells that contain a point (within
`locate_tol`), the one whose binding face is farthest (the most interior) wins;
on an exact tie, the lowest candidate position, i.e. the lowest cell id, wins.
Points on shared faces and vertices therefore get a deterministic cell.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._compact import on_subset, row_map
from .types import FieldGeometry

__all__ = ["locate_point", "locate_points", "walk_point", "best_of", "best_of_slack"]


def best_of(geom: FieldGeometry, x, candidates):
    """The candidate (a `(K,)` int array, -1 = none) that contains x most deeply, or -1."""
    return best_of_slack(geom, x, candidates)[0]


def best_of_slack(geom: FieldGeometry, x, candidates):
    """`(cell, slack)`: the candidate that contains x most deeply (-1 if none holds it
    within `locate_tol`) and its slack `max_j (normal_j . x - offset_j)` (< 0 strictly
    inside)."""
    ok = candidates >= 0
    safe = jnp.where(ok, candidates, 0)
    n = geom.normals[safe]  # (K, F, d)
    viol = jnp.einsum("kfd,d->kf", n, x) - geom.offsets[safe]
    slack = jnp.max(jnp.where(geom.face_mask[safe], viol, -jnp.inf), axis=1)
    slack = jnp.where(ok, slack, jnp.inf)
    k = jnp.argmin(slack)  # first minimum: the lowest cell id among exact ties
    inside = slack[k] <= geom.locate_tol  # False for NaN coordinates
    return jnp.where(inside, candidates[k], -1).astype(jnp.int32), slack[k]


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
        return (r, *best_of_slack(geom, x, geom.grid_cells[r]))

    rows, found, slack = row_map(primary, points)
    n = points.shape[0]
    # a point held only within the tolerance (outside the cell by up to `locate_tol`,
    # which is ~1e-5 of the map in float32) most likely lies strictly inside a
    # neighbour across the face it is beyond: give it the most interior of the cell
    # and its neighbours, so that the field there is the neighbour's, continuous
    # across the face, not the outside cell's extrapolated across a vertex
    fuzzy = (found >= 0) & (slack > 0)
    (found,) = on_subset(fuzzy, lambda p, c: (jax.vmap(walk_point, in_axes=(None, 0, 0))(geom, p, c),),
                         (points, found), (found,), size=max(64, n // 16))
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
