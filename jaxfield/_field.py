"""The public pipeline: decompose -> plan -> pack, and the jitted evaluators.

`decompose` and `build_field` run on the host (not jitted). `evaluate` and
`locate` are the documented jit boundary: pure functions of `(field, points)`,
compiled once per shape and dtype.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import jax
import jax.numpy as jnp

from ._complex import CellComplex
from ._errors import GoalError, PlanError, UnreachableCellsWarning
from ._kernel import vector_at
from ._locate import locate_points
from ._pack import pack
from ._plan import make_plan
from ._types import Field

__all__ = ["decompose", "build_field", "evaluate", "locate"]


def _free_of(env):
    return getattr(env, "free", env)


def decompose(env, method: str = "convex", *, goal=None) -> CellComplex:
    """Split the free space into a face-to-face complex of strictly convex cells.

    Host side, not jitted. `env` is an `Environment` (its goal is kept strictly
    inside one cell) or a shapely (Multi)Polygon. `method`: "convex" (constrained
    Delaunay triangulation + Hertel-Mehlhorn merging, the default), "triangles"
    (the triangulation) or "trapezoids" (vertical decomposition, cut to be
    face-to-face).
    """
    from ._decompose import METHODS, decompose_polygons

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if goal is None:
        goal = getattr(env, "goal", None)
    cells = decompose_polygons(_free_of(env), method, goal=goal)
    return CellComplex.from_polygons(cells, method=method)


def build_field(
    env_or_complex,
    goal=None,
    *,
    method: str = "convex",
    plan: str = "dijkstra",
    goal_radius: float | None = None,
    buckets_per_cell: float = 2.0,
) -> Field:
    """Build the smooth feedback field of section IV of the main paper.

    Host side, not jitted. `env_or_complex`: an `Environment` (decomposed with
    `method`) or a ready `CellComplex`. `goal` defaults to the environment's goal.
    `plan`: "dijkstra" (face-midpoint distances) or "bfs". Cells not connected
    to the goal are unreachable (NaN field); `field.info.plan.n_unreachable`
    counts them. Face fields are perpendicular (inward, outward on exit faces),
    cell fields aim at the exit face's centroid, the goal cell's at the goal.
    """
    env = None if isinstance(env_or_complex, CellComplex) else env_or_complex
    if env is not None and not hasattr(env, "free"):  # a bare shapely (Multi)Polygon
        from ._env import Environment

        if goal is None:
            raise GoalError("no goal: pass goal=(x, y) with a bare polygon")
        env = Environment(free=env)
    if goal is None and env is not None:
        goal = env.goal
    if goal is None:
        raise GoalError("no goal: pass goal=(x, y) or give the environment a goal")
    goal = np.asarray(goal, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(goal)):
        raise GoalError(f"goal has non-finite coordinates: {goal.tolist()}")
    if env is not None and (env.goal is None or not np.array_equal(env.goal, goal)):
        env = env.with_goal(goal)  # validates the goal against the free space
    seconds = {}
    t0 = time.perf_counter()
    if env is None:
        cx = env_or_complex
    else:
        cx = decompose(env, method, goal=goal)
    seconds["decompose"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        pl = make_plan(cx, goal, method=plan)
    except PlanError as e:
        raise GoalError(str(e)) from None
    seconds["plan"] = time.perf_counter() - t0
    if pl.n_unreachable:
        warnings.warn(
            f"{pl.n_unreachable} of {cx.n_cells} cells are not connected to the goal's cell; "
            "the field is NaN there",
            UnreachableCellsWarning,
            stacklevel=2,
        )
    return pack(
        cx,
        pl,
        environment=env,
        goal_radius=goal_radius,
        buckets_per_cell=buckets_per_cell,
        build_seconds=seconds,
    )


def _points(field: Field, points):
    """Points as an `(N, d)` array of the field's dtype, plus the leading shape."""
    p = jnp.asarray(points)
    d = field.dim
    if p.ndim == 0 or p.shape[-1] != d:
        raise ValueError(f"points must have shape (..., {d}), got {tuple(p.shape)}")
    if not jnp.issubdtype(p.dtype, jnp.floating) and not jnp.issubdtype(p.dtype, jnp.integer):
        raise ValueError(f"points must be numeric, got dtype {p.dtype}")
    lead = p.shape[:-1]
    return p.reshape(-1, d).astype(field.dtype), lead


@jax.jit
def _locate(field: Field, points):
    return locate_points(field.geometry, points)


@jax.jit
def _evaluate_cells(field: Field, points, cells):
    return jax.vmap(vector_at, in_axes=(None, None, 0, 0))(
        field.geometry, field.params, points, cells
    )


@jax.jit
def _evaluate(field: Field, points):
    cells = locate_points(field.geometry, points)
    return jax.vmap(vector_at, in_axes=(None, None, 0, 0))(
        field.geometry, field.params, points, cells
    )


def locate(field: Field, points) -> jax.Array:
    """Cell id of each point, `(...,)` int32; -1 outside the free space.

    Uses the bucket grid built at packing time (not a scan over cells).
    Jitted; pure function of `(field, points)`.
    """
    p, lead = _points(field, points)
    return _locate(field, p).reshape(lead)


def evaluate(field: Field, points, cells=None) -> jax.Array:
    """The field at `points (..., d)`: unit vectors (decaying to 0 at the goal).

    Rows for points outside the free space or in cells not connected to the
    goal are NaN. `cells` (same leading shape, int) skips point location when the
    caller knows each point's cell. Jitted; pure function of `(field, points)`.
    """
    p, lead = _points(field, points)
    if cells is None:
        v = _evaluate(field, p)
    else:
        c = jnp.asarray(cells, dtype=jnp.int32).reshape(-1)
        if c.shape[0] != p.shape[0]:
            raise ValueError(f"cells must have shape {lead}, got {tuple(jnp.shape(cells))}")
        v = _evaluate_cells(field, p, c)
    return v.reshape(*lead, field.dim)
