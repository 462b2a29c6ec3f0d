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

from ._compact import row_map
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
    face_field="normal",
    cell_field="exit-centroid",
    strict: bool = False,
    field_options: dict | None = None,
) -> Field:
    """Build the smooth feedback field of section IV of the main paper.

    Host side, not jitted. `env_or_complex`: an `Environment` (decomposed with
    `method`) or a ready `CellComplex`. `goal` defaults to the environment's goal.
    `plan`: "dijkstra" (face-midpoint distances) or "bfs". Cells not connected
    to the goal are unreachable (NaN field); `field.info.plan.n_unreachable`
    counts them. Face fields are perpendicular (inward, outward on exit faces),
    cell fields aim at the exit face's centroid, the goal cell's at the goal.

    Field families (section IV-D; see `jaxfield._fields`): `face_field` is one of
    "normal" (default), "toward-exit", "away-from-exit", "centroid", or an
    `(S, d)` array of face vectors (one per `face_slot` row); `cell_field` is one
    of "exit-centroid" (default), "exit-point", "beyond-exit", "constant", or a
    `(C, d)` array of attractors. `field_options` tunes them: `margin` (0.2, the
    cosine margin the projected face fields keep), `exit_point` (0.25, position
    along the exit face), `depth` (0.25 cell diameters beyond the exit face),
    `constant_distance` (100 cell diameters). With `strict=True` the field is
    certified (`jaxfield.certify`) and a field that breaks a condition raises
    `CertificationError` listing the violations.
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
    field = pack(
        cx,
        pl,
        environment=env,
        goal_radius=goal_radius,
        buckets_per_cell=buckets_per_cell,
        build_seconds=seconds,
    )
    from ._fields import apply_families

    return apply_families(field, face_field, cell_field, field_options, strict)


def _points(field: Field, points):
    """Points as an `(N, d)` array of the field's dtype, plus the leading shape."""
    p = points if isinstance(points, jax.Array) else jnp.asarray(points)
    d = field.dim
    if p.ndim == 0 or p.shape[-1] != d:
        raise ValueError(f"points must have shape (..., {d}), got {tuple(p.shape)}")
    if not jnp.issubdtype(p.dtype, jnp.floating) and not jnp.issubdtype(p.dtype, jnp.integer):
        raise ValueError(f"points must be numeric, got dtype {p.dtype}")
    lead = p.shape[:-1]
    if p.ndim != 2:
        p = p.reshape(-1, d)
    if p.dtype != field.dtype:
        p = p.astype(field.dtype)
    return p, lead


def _locate_body(field: Field, points):
    return locate_points(field.geometry, points)


def _evaluate_cells_body(field: Field, points, cells):
    g, prm = field.geometry, field.params
    return row_map(lambda x, c: vector_at(g, prm, x, c), points, cells)


def _evaluate_body(field: Field, points):
    cells = locate_points(field.geometry, points)
    return _evaluate_cells_body(field, points, cells)


_locate = jax.jit(_locate_body)
_evaluate_cells = jax.jit(_evaluate_cells_body)
_evaluate = jax.jit(_evaluate_body)


def _foreign(field) -> bool:
    """True for a field type other than the packed polygonal `Field` (e.g. a CAD
    field) that implements the public functions itself: it provides
    `_jf_evaluate(points, cells=, mesh=)`, `_jf_locate(points, mesh=)` and
    `_jf_rollout(starts, dt, steps, **options)`, and the public `evaluate`,
    `locate` and `rollout` hand the call over."""
    return not isinstance(field, Field) and hasattr(field, "_jf_evaluate")


def _mesh_for(mesh, *arrays):
    """The mesh to split over: the one given, or that of an input already split
    over several devices (NamedSharding); None for the single-device path."""
    if mesh is not None:
        return mesh
    from ._shard import mesh_of

    for a in arrays:
        m = mesh_of(a)
        if m is not None:
            return m
    return None


def locate(field: Field, points, *, mesh=None) -> jax.Array:
    """Cell id of each point, `(...,)` int32; -1 outside the free space.

    Uses the bucket grid built at packing time (not a scan over cells).
    Jitted; pure function of `(field, points)`.

    `mesh` (a `jax.sharding.Mesh`, e.g. `jaxfield.make_mesh()`) splits the points
    over its devices with the field replicated; points already split over several
    devices (a `NamedSharding`) use their own mesh. Results are identical to the
    single-device call (see `docs/scale.md`).
    """
    if _foreign(field):
        return field._jf_locate(points, mesh=mesh)
    p, lead = _points(field, points)
    m = _mesh_for(mesh, p)
    if m is None:
        c = _locate(field, p)
    else:
        from ._shard import sharded_call

        c = sharded_call(_locate_body, m, field, (p,))
    return c.reshape(lead) if len(lead) != 1 else c


def evaluate(field: Field, points, cells=None, *, mesh=None) -> jax.Array:
    """The field at `points (..., d)`: unit vectors (decaying to 0 at the goal).

    Rows for points outside the free space or in cells not connected to the
    goal are NaN. `cells` (same leading shape, int) skips point location when the
    caller knows each point's cell. Jitted; pure function of `(field, points)`.

    `mesh` splits the points over several devices as in `locate`.
    """
    if _foreign(field):
        return field._jf_evaluate(points, cells=cells, mesh=mesh)
    p, lead = _points(field, points)
    c = None
    if cells is not None:
        c = jnp.asarray(cells, dtype=jnp.int32).reshape(-1)
        if c.shape[0] != p.shape[0]:
            raise ValueError(f"cells must have shape {lead}, got {tuple(jnp.shape(cells))}")
    m = _mesh_for(mesh, p, c)
    if m is None:
        v = _evaluate(field, p) if c is None else _evaluate_cells(field, p, c)
    else:
        from ._shard import sharded_call

        if c is None:
            v = sharded_call(_evaluate_body, m, field, (p,))
        else:
            v = sharded_call(_evaluate_cells_body, m, field, (p, c))
    return v.reshape(*lead, field.dim) if len(lead) != 1 else v
