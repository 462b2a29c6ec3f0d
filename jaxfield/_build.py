"""The public pipeline: decompose -> plan -> pack -> parameters (-> certify).

Host side, not jitted. `build_field` sits above everything it orchestrates: the
geometry (`_geometry`), the plan (`_plan`), the packed arrays and parameters
(`_field.assemble`, `_field.params`) and, with `strict=True`, the exact checks
(`_checks.certify`).
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from ._checks.certify import CertificationError, certify
from ._errors import GoalError, PlanError, UnreachableCellsWarning
from ._field.assemble import pack
from ._field.pack import build_grid, regrid
from ._field.params import apply_families
from ._field.types import Field, float_dtype
from ._geometry.complex import CellComplex
from ._geometry.decompose import METHODS, decompose_polygons
from ._geometry.decompose.routes import split_routes
from ._geometry.env import Environment
from ._geometry.goal_cell import place_goal
from ._plan import make_plan

__all__ = ["decompose", "build_field"]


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
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if goal is None:
        goal = getattr(env, "goal", None)
    cells = decompose_polygons(_free_of(env), method, goal=goal)
    return CellComplex.from_polygons(cells, method=method)


def _goal_on_complex(cx: CellComplex, goal, face_field, cell_field):
    """A given complex and a goal: the goal cell as `decompose` would make it, cutting
    only the cells around the goal (2-D); n-D complexes are used as they are."""
    if cx.dim != 2:
        return cx, None
    placed = place_goal(cx, goal)
    if placed.split and not all(f is None or isinstance(f, str) for f in (face_field, cell_field)):
        raise GoalError(
            f"the goal {np.asarray(goal).tolist()} lies on or near a face of the given complex, so "
            "a goal cell is cut and the cells change; per-cell arrays for face_field / cell_field "
            "cannot follow: pass family names, or a complex with the goal well inside a cell")
    return placed.complex, placed


def build_field(
    env_or_complex,
    goal=None,
    *,
    method: str = "convex",
    plan: str = "auto",
    goal_radius: float | None = None,
    buckets_per_cell: float = 2.0,
    face_field=None,
    cell_field=None,
    strict: bool = False,
    field_options: dict | None = None,
    routes: bool | None = None,
) -> Field:
    """Build the smooth feedback field of section IV of the main paper.

    Host side, not jitted. `env_or_complex`: an `Environment` (decomposed with
    `method`) or a ready `CellComplex`. `goal` defaults to the environment's goal.
    Given a complex, nothing is decomposed: where the goal lies well inside a cell
    (2-D: by the rule `decompose` applies) that cell is the goal cell; where it lies
    on or near a face, only the cells around it are re-decomposed to cut a goal
    cell out (see `with_goal`), and the given complex is kept in
    `field.info.options["goal_base_complex"]`.
    `plan`: "auto" (default: "geodesic" in 2-D, "dijkstra" otherwise), "geodesic"
    (2-D: each cell exits where its shortest paths to the goal leave it, from the
    exact geodesic distance; in n-D from its face-points approximation),
    "dijkstra" (face-midpoint distances, the paper's construction, faster to build
    on big maps) or "bfs". Cells not connected to the
    goal are unreachable (NaN field); `field.info.plan.n_unreachable` counts them.

    Field families (section IV-D; see `jaxfield._field.params`). By default (None)
    they follow the plan: with a geodesic plan `"geodesic"` (cell fields aim at
    each cell's anchor, the next bend of its shortest paths, as far as Proposition
    2 allows, face fields follow the shortest paths: trajectories within a few per
    cent of the shortest path, `experiments/path_quality.py`), otherwise the paper's
    `"normal"` / `"exit-centroid"`. `face_field` is one of "geodesic", "normal"
    (perpendicular), "toward-exit", "away-from-exit", "centroid", or an
    `(S, d)` array of face vectors (one per `face_slot` row); `cell_field` is one
    of "geodesic", "exit-centroid" (the exit face's centroid), "exit-point",
    "beyond-exit", "constant", or a `(C, d)` array of attractors; "auto" is
    "geodesic" in 2-D. `field_options` tunes them: `margin` (0.2, the cosine
    margin the projected "toward-exit"/"away-from-exit"/"centroid" face fields
    keep), `geodesic_margin` (0.15, the same for "geodesic": a face vector nearer
    its face than that sends trajectories into the corners where a crossed face
    meets a wall), `clearance` (0.05: the geodesic crossing points stay this
    fraction of the exit face's length from its ends), `offset` (0.002 map
    diameters: how far off a corner the geodesic attractors aim), `exit_point`
    (0.25, position along the exit face), `depth` (0.25 cell diameters beyond the
    exit face), `constant_distance` (100 cell diameters). The default in 2-D is
    the near-shortest geodesic field; `plan="dijkstra"` gives the paper's
    construction.

    `routes`: split the cells whose shortest paths leave by different faces
    along the shortest-path map (`jaxfield._geometry.decompose.routes`) before
    planning. Default (None): when the map is decomposed here (an
    `Environment`, not a ready `CellComplex`) and the plan is "geodesic". With
    `strict=True` the field is certified (`jaxfield.certify`) and a field that
    breaks a condition raises `CertificationError` listing the violations.
    """
    env = None if isinstance(env_or_complex, CellComplex) else env_or_complex
    if env is not None and not hasattr(env, "free"):  # a bare shapely (Multi)Polygon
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
    placed = grid = None
    if env is None:
        cx, placed = _goal_on_complex(env_or_complex, goal, face_field, cell_field)
        if placed is not None and placed.split:
            # the grid of the given cells, updated where the goal cell was cut, and
            # kept so that `with_goal` starts again from the given complex
            base_grid = build_grid(placed_base := env_or_complex, buckets_per_cell=buckets_per_cell)
            # as the device stores it (`with_goal` reads it back from there)
            dt = float_dtype()
            base_grid = {k: v.astype(dt) if np.issubdtype(v.dtype, np.floating) else v
                         for k, v in base_grid.items()}
            grid = regrid(base_grid, cx, placed.old_to_new, cx.n_cells - placed.added)
        seconds["goal_cell"] = time.perf_counter() - t0
    else:
        cx = decompose(env, method, goal=goal)
        seconds["decompose"] = time.perf_counter() - t0
    if plan == "auto":
        plan = "geodesic" if cx.dim == 2 else "dijkstra"
    if routes is None:
        routes = env is not None and plan == "geodesic" and cx.dim == 2
    geo = None
    n_before = cx.n_cells
    if routes:
        t0 = time.perf_counter()
        cx, geo = split_routes(cx, goal, return_geodesic=True)
        seconds["routes"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        pl = make_plan(cx, goal, method=plan, geodesic=geo if plan == "geodesic" else None)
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
        grid=grid,
    )
    t0 = time.perf_counter()
    geodesic = pl.method == "geodesic"
    if face_field is None:
        face_field = "geodesic" if geodesic else "normal"
    if cell_field is None:
        cell_field = "geodesic" if geodesic else "exit-centroid"
    if isinstance(face_field, str) and face_field == "auto":
        face_field = "geodesic" if cx.dim == 2 else "normal"
    if isinstance(cell_field, str) and cell_field == "auto":
        cell_field = "geodesic" if cx.dim == 2 else "exit-centroid"
    field = apply_families(field, face_field, cell_field, field_options)
    field.info.build_seconds["families"] = time.perf_counter() - t0
    field.info.options["routes"] = dict(split=bool(routes), cells_added=int(cx.n_cells - n_before))
    if placed is not None and placed.split:
        field.info.options.update(
            goal_base_complex=placed_base, goal_base_grid=base_grid,
            goal_split=dict(split=True, cells_replaced=int(placed.replaced.size),
                            cells_added=int(placed.added), half_size=placed.half_size))
    if strict:
        cert = certify(field)
        if not cert.ok:
            raise CertificationError(
                "the field does not carry the guarantee (strict=True):\n" + cert.summary()
            )
    return field
