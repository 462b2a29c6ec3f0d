"""CellComplex + Plan -> Field: the only place array shapes are chosen (host side)."""

from __future__ import annotations

import time

import numpy as np
import jax

from ._complex import CellComplex
from ._locate import build_grid
from ._plan import Plan
from ._types import (
    CELL_GOAL,
    CELL_INTERMEDIATE,
    CELL_UNREACHABLE,
    Field,
    FieldGeometry,
    FieldInfo,
    FieldParams,
    float_dtype,
)

__all__ = ["pack", "round_faces", "face_slots", "default_attractors"]


def round_faces(f: int) -> int:
    """Face slots per cell: the largest face count rounded up to a multiple of 4,
    so maps of similar cells share compiled code."""
    return max(4, -(-int(f) // 4) * 4)


def face_slots(cx: CellComplex, plan: Plan):
    """Assign one parameter row per face vector field (vectorised over face rows).

    A face the plan crosses (the exit face of one of its two cells) gets ONE row
    shared by both cells, pointing out of the cell that exits through it: the
    field is then continuous across it. Every other face - free-space boundary,
    or a face between two cells neither of which exits through it - gets a row
    per side pointing into that side's cell (Definition 3 asks both cells for an
    inward face field there, which one shared vector cannot be; no integral
    curve reaches such a face, both sides flow away from it).
    Returns (slot per face row (E,), initial vectors (S, d), shared (S,) bool).
    """
    c, j = cx.face_cell, cx.face_local
    m, mj = cx.face_neighbor, cx.face_neighbor_face
    exits_here = plan.exit_face[c] == j
    enters_here = (m >= 0) & (plan.exit_face[np.maximum(m, 0)] == mj)
    crossing = exits_here | enters_here
    partner = np.where(m >= 0, cx.face_start[np.maximum(m, 0)] + mj, -1)
    rows = np.arange(len(c))
    rep = np.where(crossing & (m < c), partner, rows)  # both sides name the lower cell's row
    reps, slot = np.unique(rep, return_inverse=True)
    sign = np.where(exits_here[reps], 1.0, -1.0)  # out of the exiting cell, else inward
    vectors = sign[:, None] * cx.face_normal[reps]
    return slot, vectors, crossing[reps]


def default_attractors(cx: CellComplex, plan: Plan) -> np.ndarray:
    """Attractor p of each cell: the centroid of its exit face (goal for the goal
    cell, the cell centroid where unreachable)."""
    att = cx.centroids.copy()
    c = np.flatnonzero(plan.exit_face >= 0)
    att[c] = cx.face_centroids[cx.face_start[c] + plan.exit_face[c]]
    att[plan.goal_cell] = plan.goal
    return att


def pack(
    cx: CellComplex,
    plan: Plan,
    *,
    environment=None,
    goal_radius: float | None = None,
    buckets_per_cell: float = 2.0,
    dtype=None,
    build_seconds: dict | None = None,
) -> Field:
    """Pad the complex and plan into a `Field` (host side, not jitted).

    `goal_radius` (default: half the goal's distance to its cell's faces, at
    most 5% of the map diameter) is the radius of the ball in which the field
    decays smoothly to zero at the goal.
    """
    t0 = time.perf_counter()
    dtype = float_dtype() if dtype is None else dtype
    n_cells, d = cx.n_cells, cx.dim
    F = round_faces(cx.face_counts.max())
    fc, fl = cx.face_cell, cx.face_local
    normals = np.zeros((n_cells, F, d))
    offsets = np.ones((n_cells, F))
    mask = np.zeros((n_cells, F), dtype=bool)
    weight = np.zeros((n_cells, F))
    neighbor = np.full((n_cells, F), -1, dtype=np.int64)
    slot = np.zeros((n_cells, F), dtype=np.int64)
    face_slot, vectors, _ = face_slots(cx, plan)
    normals[fc, fl] = cx.face_normal
    offsets[fc, fl] = cx.face_offset
    mask[fc, fl] = True
    weight[fc, fl] = 1.0
    neighbor[fc, fl] = cx.face_neighbor
    slot[fc, fl] = face_slot
    g, goal = plan.goal_cell, plan.goal
    gd = cx.offsets[g] - cx.normals[g] @ goal
    if np.any(gd <= 0):
        raise ValueError(f"goal {goal.tolist()} is not strictly inside its cell {g}")
    weight[g, : len(gd)] = 1.0 / gd
    bounds = cx.bounds
    diameter = float(np.linalg.norm(bounds[1] - bounds[0]))
    if goal_radius is None:
        goal_radius = min(0.5 * float(gd.min()), 0.05 * diameter)
    if not (0 < goal_radius <= gd.min()):
        raise ValueError(
            f"goal_radius must be in (0, {gd.min():.6g}] (the goal's distance to its cell's "
            f"faces), got {goal_radius}"
        )
    kind = np.where(plan.reachable, CELL_INTERMEDIATE, CELL_UNREACHABLE)
    kind[g] = CELL_GOAL
    grid = build_grid(cx, buckets_per_cell=buckets_per_cell)
    scale = float(np.max(np.abs(bounds))) or 1.0
    tol = 64 * float(np.finfo(dtype).eps) * scale

    # cast on the host, then transfer: `jnp.asarray(a, dtype)` compiles a
    # convert_element_type for every new shape (~10 ms each, most of a first build)
    f = lambda a: jax.device_put(np.asarray(a, dtype=dtype))  # noqa: E731
    i = lambda a: jax.device_put(np.asarray(a, dtype=np.int32))  # noqa: E731
    geom = FieldGeometry(
        normals=f(normals),
        offsets=f(offsets),
        face_mask=jax.device_put(np.asarray(mask, dtype=bool)),
        face_weight=f(weight),
        neighbor=i(neighbor),
        face_slot=i(slot),
        exit_face=i(plan.exit_face),
        cell_kind=i(kind),
        goal=f(goal),
        goal_radius=f(goal_radius),
        locate_tol=f(tol),
        grid_lo=f(grid["lo"]),
        grid_inv_h=f(grid["inv_h"]),
        grid_shape=i(grid["shape"]),
        grid_strides=i(grid["strides"]),
        grid_cells=i(grid["cells"]),
        grid_overflow=i(grid["overflow"]),
        grid_edges=f(grid["edges"]),
    )
    params = FieldParams(attractor=f(default_attractors(cx, plan)), face_vectors=f(vectors))
    seconds = dict(build_seconds or {})
    seconds["pack"] = time.perf_counter() - t0
    info = FieldInfo(
        complex=cx,
        plan=plan,
        environment=environment,
        bounds=bounds,
        build_seconds=seconds,
        options=dict(goal_radius=goal_radius, buckets_per_cell=buckets_per_cell),
    )
    return Field(geometry=geom, params=params, info=info)
