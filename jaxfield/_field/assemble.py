"""Complex + plan -> a `Field`: the packed geometry (`pack.py`) with the default
parameters (`params.py`). Host side, not jitted."""

from __future__ import annotations

import time

from .._geometry.complex import CellComplex
from .._plan import Plan
from .pack import choose_origin, pack_geometry, shift, to_device
from .params import default_attractors, face_slots, pad_params
from .types import Field, FieldInfo, FieldParams, float_dtype

__all__ = ["pack"]


def pack(
    cx: CellComplex,
    plan: Plan,
    *,
    environment=None,
    goal_radius: float | None = None,
    buckets_per_cell: float = 2.0,
    dtype=None,
    build_seconds: dict | None = None,
    grid: dict | None = None,
) -> Field:
    """Pad the complex and plan into a `Field` with the default parameters (face
    fields perpendicular to the faces, attractors at the exit faces' centroids).

    Host side, not jitted. `goal_radius` (default: half the goal's distance to its
    cell's faces, at most 5% of the map diameter) is the radius of the ball in
    which the field decays smoothly to zero at the goal. `grid`: a location grid
    of the same cells to reuse (see `pack.build_grid`).
    """
    t0 = time.perf_counter()
    dtype = float_dtype() if dtype is None else dtype
    slot, vectors, _ = face_slots(cx, plan)
    origin = choose_origin(cx.bounds)
    geom, goal_radius = pack_geometry(cx, plan, slot, goal_radius=goal_radius,
                                      buckets_per_cell=buckets_per_cell, grid=grid, dtype=dtype,
                                      origin=origin)
    att, fv = to_device(pad_params(geom, shift(default_attractors(cx, plan), origin), vectors),
                        dtype)
    seconds = dict(build_seconds or {})
    seconds["pack"] = time.perf_counter() - t0
    info = FieldInfo(
        complex=cx,
        plan=plan,
        environment=environment,
        bounds=cx.bounds,
        build_seconds=seconds,
        options=dict(goal_radius=goal_radius, buckets_per_cell=buckets_per_cell),
        origin=origin,
    )
    return Field(geometry=geom, params=FieldParams(attractor=att, face_vectors=fv), info=info)
