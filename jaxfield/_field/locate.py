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

__all__ = ["locate_point", "locate_points", "walk_point", "best_of", "best_of_slack",
           "segment_free", "SEGMENT_CELLS"]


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
    # a NaN coordinate lies in no cell (the overflow pass could otherwise pick one)
    return jnp.where(jnp.all(jnp.isfinite(points), axis=1), found, -1)


def walk_point(geom: FieldGeometry, x, c):
    """One step of the adjacency walk: the best of cell c and its neighbours, or -1."""
    c = jnp.asarray(c, jnp.int32)
    safe = jnp.where(c >= 0, c, 0)
    cand = jnp.concatenate([safe[None], geom.neighbor[safe]])
    cand = jnp.where(c >= 0, cand, -1)
    return best_of(geom, x, cand)


#: cells a chord may cross before `segment_free` gives up (and calls it not free)
SEGMENT_CELLS = 8


def segment_free(geom: FieldGeometry, a, ca, b, cb, max_cells: int = SEGMENT_CELLS):
    """Whether the straight segment from `a` (in cell `ca`) to `b` (in cell `cb`)
    lies in the free space, by walking it through the complex (one point).

    From `ca`, the segment leaves each convex cell through the face of smallest
    exit parameter `t = (offset - normal . a) / (normal . (b - a))`; a face with no
    cell across it (free-space boundary, or a closed door) before `t = 1` means the
    segment leaves the free space. Exact in any dimension (a segment between two
    points of one convex cell stays in it); a segment through more than
    `max_cells` cells, or with an endpoint outside the free space, counts as not
    free. The free space's boundary faces (no cell across) count as `locate_tol / 8`
    (8 ulps of the map's coordinates) inside, so that what is called free stays in
    the exact free space after rounding, and the point where the segment enters a
    cell must lie that margin inside the cell's walls (the walls it moves away
    from are nearest there), and a door is not passed within the margin of an end
    that is a corner of the free space (`face_corner`: which face at such a corner
    the segment crosses is decided within rounding). Where the segment passes
    exactly through
    a vertex the face of the lowest index among the tied ones is taken
    (conservative at the free space's corners)."""
    # a cell id carries no gradient; nor does this yes/no answer
    a, b = jax.lax.stop_gradient(a), jax.lax.stop_gradient(b)
    ok_ends = (ca >= 0) & (cb >= 0) & jnp.all(jnp.isfinite(a)) & jnp.all(jnp.isfinite(b))
    u = jnp.where(ok_ends, b - a, 0.0)
    big = jnp.asarray(jnp.inf, a.dtype)
    # the free space's boundary faces count as `margin` inside: a point the device
    # holds (rounded to its dtype) then lies in the exact free space too
    margin = geom.locate_tol / 8

    def cond(state):
        cur, k, done, _, _ = state
        return ~done & (k < max_cells)

    def body(state):
        cur, k, _, _, t_in = state
        safe = jnp.maximum(cur, 0)
        n, o, m = geom.normals[safe], geom.offsets[safe], geom.face_mask[safe]
        wall = geom.neighbor[safe] < 0
        du = n @ u
        room = o - n @ a
        out = m & (du > 0)
        t = jnp.where(out, jnp.where(wall, room - margin, room) / jnp.where(out, du, 1.0), big)
        t_wall = jnp.min(jnp.where(wall, t, big))
        t_door = jnp.where(wall, big, t)
        j = jnp.argmin(t_door)
        last = (cur == cb) | (t_door[j] >= 1)   # the segment ends in this cell
        blocked = t_wall < jnp.where(last, 1.0, t_door[j])
        # a wall the segment moves away from (or along) is nearest where the segment
        # entered the cell: that point must be `margin` inside it too. Through a door
        # that ends at an obstacle corner, which of two doors the segment crosses is
        # decided within rounding: a chord that grazes the corner on the obstacle's
        # side (by less than an ulp) can pass into the cell beyond the corner, and
        # only this entry test sees it (the first cell's entry is the start `a`, a
        # state already checked as the end of an earlier segment, or a given start)
        away = m & wall & (du <= 0)
        blocked = blocked | ((k > 0) & jnp.any(away & (room - t_in * du < margin)))
        # and a door is not passed within the margin of an end that is a corner of
        # the free space (2-D: face j runs from the cell's vertex j to j + 1; the
        # faces before and after it meet it there): which of the faces at such a
        # corner the segment crosses is decided within rounding, and the cells
        # around it that hold the corner's walls could be skipped
        if n.shape[-1] == 2:   # face_corner is all False in other dimensions
            corner = geom.face_corner[safe]
            cnt = jnp.sum(m)
            before, after = (j + cnt - 1) % cnt, (j + 1) % cnt
            room_out = room - t_door[j] * du   # each face's room where the segment leaves

            def near(f):  # the exit point within the margin of the corner face j shares with f
                sin = jnp.abs(n[j, 0] * n[f, 1] - n[j, 1] * n[f, 0])
                return jnp.abs(room_out[f]) < margin * sin

            blocked = blocked | (~last & ((corner[j] & near(before)) | (corner[after] & near(after))))
        nxt = geom.neighbor[safe, j]
        return (jnp.where(last | blocked, cur, nxt), k + 1, last | blocked, last & ~blocked,
                t_door[j])

    init = (jnp.where(ok_ends, ca, -1).astype(jnp.int32), jnp.int32(0), ~ok_ends, jnp.bool_(False),
            jnp.zeros((), a.dtype))
    _, _, _, free, _ = jax.lax.while_loop(cond, body, init)
    return free & ok_ends
