"""Changing environments (section IV-D, "Dynamic Environments"); host side.

* Discrete changes, `with_faces(field, closed=..., opened=...)`: a face between two
  cells is closed (a door shuts: it becomes free-space boundary for both cells) or
  re-opened. The decomposition and the point-location grid are kept; only the plan,
  the face slots, the exit faces, the cell kinds and the parameters are redone.
* General changes, `add_obstacle` / `remove_obstacle`: the cells the change touches
  are re-decomposed (their union, minus or plus the obstacle, with the same method)
  and spliced into the complex; when that is not possible (the goal cell is touched,
  the pieces do not fit face-to-face, ...) the whole field is rebuilt. Either way the
  result is a freshly planned and packed field (`field.info.options["update"]` says
  which path was taken).

Faces are named `(cell, local face)`, from either side.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np

from ._build import build_field
from ._checks.certify import certify
from ._checks.sampled import free_space
from ._errors import GoalError, JaxfieldError, PlanError, UnreachableCellsWarning
from ._field.assemble import pack
from ._field.pack import goal_weights, grid_of, plan_arrays, regrid, shift, to_device
from ._field.params import apply_families, default_attractors, face_slots, pad_params
from ._field.types import Field, FieldInfo, FieldParams, register_method
from ._geometry.complex import CellComplex, row_keys
from ._geometry.decompose import decompose_polygons
from ._geometry.env import Environment
from ._plan import make_plan

__all__ = ["with_faces", "with_goal", "faces_crossing", "add_obstacle", "remove_obstacle"]


def _canonical(cx: CellComplex, face) -> tuple[int, int]:
    c, j = (int(x) for x in face)
    if not (0 <= c < cx.n_cells and 0 <= j < cx.face_counts[c]):
        raise ValueError(f"face {(c, j)} does not exist (cell {c} has "
                         f"{cx.face_counts[c] if 0 <= c < cx.n_cells else 0} faces)")
    r = cx.face_start[c] + j
    m = int(cx.face_neighbor[r])
    if m < 0:
        raise ValueError(f"face {j} of cell {c} is free-space boundary in the decomposition; "
                         "only faces between two cells can be closed or opened")
    return (c, j) if c < m else (m, int(cx.face_neighbor_face[r]))


def faces_crossing(field: Field, geometry) -> list[tuple[int, int]]:
    """Interior faces `(cell, face)` (lower cell first, each once) of the field's
    decomposition, ignoring closures, that intersect a shapely `geometry` (2-D)."""
    import shapely

    cx = field.info.options.get("base_complex", field.info.complex)
    a, fa, _, _ = cx.interior_faces()
    segs = [np.asarray(cx.face_vertices[c][j]) for c, j in zip(a, fa)]
    hit = shapely.intersects(shapely.linestrings(segs), geometry) if segs else np.zeros(0, bool)
    return [(int(c), int(j)) for c, j, h in zip(a, fa, hit) if h]


def _families(options: dict):
    """The face/cell families recorded at build time (user arrays do not survive a
    replan: they fall back to the defaults)."""
    ff, cf = options.get("face_field", "normal"), options.get("cell_field", "exit-centroid")
    return ("normal" if ff == "custom" else ff), ("exit-centroid" if cf == "custom" else cf)


def _replan(field: Field, cx: CellComplex, extra_options: dict, seconds: dict) -> Field:
    """New plan on `cx` (same cells as `field`), re-using its geometry and location grid."""
    info = field.info
    t0 = time.perf_counter()
    plan = make_plan(cx, info.plan.goal, method=info.plan.method)
    seconds["plan"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if plan.n_unreachable:
        warnings.warn(f"{plan.n_unreachable} of {cx.n_cells} cells are not connected to the goal's "
                      "cell after the change; the field is NaN there", UnreachableCellsWarning,
                      stacklevel=3)
    geom = field.geometry
    face_slot, vectors, _ = face_slots(cx, plan)
    host = list(plan_arrays(cx, plan, face_slot, geom.max_faces, geom.n_cells))
    att, vectors = pad_params(geom, shift(default_attractors(cx, plan), info.origin), vectors)
    host += [vectors, att]
    nb_, co_, slot_, ex_, kind_, fv_, att_ = to_device(host, field.dtype)
    geom = dataclasses.replace(geom, neighbor=nb_, face_corner=co_, face_slot=slot_, exit_face=ex_,
                               cell_kind=kind_)
    params = dataclasses.replace(field.params, face_vectors=fv_, attractor=att_)
    options = dict(info.options)
    options.update(extra_options)
    new = Field(geometry=geom, params=params,
                info=dataclasses.replace(info, complex=cx, plan=plan, options=options,
                                         build_seconds=seconds))
    out = apply_families(new, *_families(options), options.get("field_options"))
    seconds["assign"] = time.perf_counter() - t0
    return out


def _close(base: CellComplex, shut) -> CellComplex:
    """`base` with the faces `shut` (canonical `(cell, face)` pairs) made boundary."""
    if not shut:
        return base
    nb = base.face_neighbor.copy()
    nbf = base.face_neighbor_face.copy()
    for c, j in shut:
        r = base.face_start[c] + j
        m, mj = nb[r], nbf[r]
        r2 = base.face_start[m] + mj
        nb[[r, r2]] = -1
        nbf[[r, r2]] = -1
    return dataclasses.replace(base, face_neighbor=nb, face_neighbor_face=nbf)


def with_faces(field: Field, closed=(), opened=()) -> Field:
    """Close and/or open faces between cells (doors) and replan (host side).

    `closed`, `opened`: iterables of `(cell, face)` pairs (either side of the face).
    A closed face becomes free-space boundary for both cells (face fields inward on
    both sides, never crossed); opening restores it. No new decomposition, no new
    location grid: only the plan, the face slots and the parameters change (the
    families chosen at build time are re-applied; user-supplied arrays fall back to
    the defaults). Returns a new `Field`; the input is unchanged.
    """
    t0 = time.perf_counter()
    info = field.info
    base = info.options.get("base_complex", info.complex)
    shut = set(info.options.get("closed_faces", ()))
    closed = [_canonical(base, f) for f in closed]
    opened = [_canonical(base, f) for f in opened]
    both = set(closed) & set(opened)
    if both:
        raise ValueError(f"faces {sorted(both)} are both closed and opened")
    shut = (shut | set(closed)) - set(opened)
    cx = _close(base, shut)
    seconds = {"faces": time.perf_counter() - t0}
    out = _replan(field, cx, dict(base_complex=base, closed_faces=tuple(sorted(shut)),
                                  update="with_faces"), seconds)
    out.info.build_seconds["total"] = time.perf_counter() - t0
    return out


# ---------------------------------------------------------------- many goals


def _faces_in(src: CellComplex, faces, dst: CellComplex) -> list[tuple[int, int]]:
    """Faces `(cell, face)` of `src` as faces of `dst` (the same edge, bitwise),
    canonical; raises `GoalError` for a face `dst` does not have."""
    if not faces:
        return []
    if src is dst:
        return sorted(_canonical(dst, f) for f in faces)
    keys = row_keys(np.concatenate([dst.vertex, dst.vertex[dst._next_vertex]], axis=1))
    order = np.argsort(keys)
    skeys = keys[order]
    out = []
    for c, j in faces:
        r = src.face_start[c] + j
        a, b = src.vertex[r], src.vertex[src._next_vertex[r]]
        k = row_keys(np.concatenate([a, b])[None])
        i = int(np.searchsorted(skeys, k[0]))
        if i >= len(skeys) or skeys[i] != k[0]:
            raise GoalError(
                f"closed face {(int(c), int(j))} belongs to the cells cut for the previous goal; "
                "open it (field.with_faces(opened=...)) before moving the goal")
        r2 = int(order[i])
        out.append(_canonical(dst, (int(dst.face_cell[r2]), int(dst.face_local[r2]))))
    return sorted(set(out))


def _regoal(field: Field, cx: CellComplex, plan, env, goal_radius, seconds) -> Field:
    """`pack(cx, plan, grid=<field's grid>)` for a complex with the cells of `field`:
    the arrays that only depend on the cells (normals, offsets, masks, the location
    grid) are kept on the device and only those that depend on the goal and the
    plan are made and sent (one transfer of 10 small arrays instead of 21: most of
    a re-goal of a small map). The values are the ones `pack_geometry` computes;
    `tests/test_goals.py` checks every array against a full build."""
    t0 = time.perf_counter()
    geom = field.geometry
    origin = field.info.origin
    C, F = geom.normals.shape[:2]  # padded cell rows, as packed
    slot, vectors, _ = face_slots(cx, plan)
    neighbor, corner, slot_, exit_face, kind = plan_arrays(cx, plan, slot, F, C)
    weight, goal_radius = goal_weights(cx, plan, C, F, goal_radius)
    bounds = cx.bounds
    att, fv = pad_params(geom, shift(default_attractors(cx, plan), origin), vectors)
    host = [weight, neighbor, corner, slot_, exit_face, kind, shift(plan.goal, origin),
            np.float64(goal_radius), att, fv]
    w_, nb_, co_, sl_, ex_, kd_, g_, gr_, att_, fv_ = to_device(host, field.dtype)
    geom = dataclasses.replace(geom, face_weight=w_, neighbor=nb_, face_corner=co_, face_slot=sl_,
                               exit_face=ex_, cell_kind=kd_, goal=g_, goal_radius=gr_)
    seconds["pack"] = time.perf_counter() - t0
    info = FieldInfo(complex=cx, plan=plan, environment=env, bounds=bounds, build_seconds=seconds,
                     options=dict(goal_radius=float(goal_radius),
                                  buckets_per_cell=field.info.options.get("buckets_per_cell", 2.0)),
                     origin=origin)
    return Field(geometry=geom, params=FieldParams(attractor=att_, face_vectors=fv_), info=info)


def with_goal(field: Field, goal, *, goal_radius: float | None = None) -> Field:
    """The field of the same map for another `goal`, without decomposing it again.

    Host side, not jitted. The goal is validated against the free space only
    (`GoalError` outside it or on its boundary). Where the goal lies well inside
    a cell of the decomposition, the cells, the location grid and every geometry
    array stay as they are and only the plan and the parameters are redone: the
    result equals `build_field` with that goal (same plan, same vectors). Where it
    lies on a face or near one, only the cells around it are re-decomposed to cut
    the goal cell out, as the decomposition does (see
    `jaxfield._geometry.goal_cell`), and the location grid is updated in those
    buckets. The decomposition before any goal cell was cut is kept
    (`field.info.options["goal_base_complex"]`) and every later `with_goal`
    starts from it, so the cells do not drift over many goals.

    Kept from the field: the decomposition method, the plan method, the face and
    cell families with their `field_options` (user-supplied arrays fall back to
    the defaults, as in `with_faces`), `buckets_per_cell`, and the closed faces
    (a goal cell is never cut across a closed face). `goal_radius`: default half
    the goal's distance to its cell's faces, at most 5% of the map diameter, as in
    `build_field`. `field.info.options["goal_split"]` says whether cells were cut
    and how many. Returns a new `Field`; the input is unchanged.
    """
    from ._geometry.goal_cell import place_goal

    t0 = time.perf_counter()
    info = field.info
    o = info.options
    goal = np.asarray(goal, dtype=np.float64).reshape(-1)
    if goal.shape != (field.dim,) or not np.all(np.isfinite(goal)):
        raise GoalError(f"goal must be a finite point of dimension {field.dim}, got {goal.tolist()}")
    now = o.get("base_complex", info.complex)  # the current cells, doors open
    base = o.get("goal_base_complex", now)  # before any goal cell was cut
    env = info.environment
    new_env = None if env is None else env.with_goal(goal)  # GoalError outside the free space
    shut = _faces_in(now, o.get("closed_faces", ()), base)
    seconds = {}
    if base.dim == 2:
        placed = place_goal(base, goal, closed=shut)
        cx, old_to_new = placed.complex, placed.old_to_new
        split = placed.split
    else:  # n-D complexes: no goal cell is cut; the goal must be inside a cell
        from ._plan import find_cell

        if find_cell(base, goal) < 0:
            raise GoalError(f"goal {goal.tolist()} lies in no cell of the complex")
        cx, old_to_new, split, placed = base, np.arange(base.n_cells), False, None
    shut_new = []
    for c, j in shut:
        if old_to_new[c] < 0:  # the other side of the face was kept
            r = base.face_start[c] + j
            c, j = int(base.face_neighbor[r]), int(base.face_neighbor_face[r])
        shut_new.append(_canonical(cx, (int(old_to_new[c]), j)))
    shut_new = tuple(sorted(set(shut_new)))
    seconds["goal_cell"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    planned = _close(cx, shut_new)
    try:
        plan = make_plan(planned, goal, method=info.plan.method)
    except PlanError as e:
        raise GoalError(str(e)) from None
    seconds["plan"] = time.perf_counter() - t1
    if plan.n_unreachable:
        warnings.warn(f"{plan.n_unreachable} of {cx.n_cells} cells are not connected to the goal's "
                      "cell; the field is NaN there", UnreachableCellsWarning, stacklevel=2)
    t1 = time.perf_counter()
    base_grid = o.get("goal_base_grid")
    if base_grid is None:
        base_grid = grid_of(field.geometry, field.info.origin) if now is base else None
    if not split and now is base:  # the same cells as `field`: keep its geometry arrays
        out = _regoal(field, planned, plan, new_env, goal_radius, seconds)
    else:
        if base_grid is None:  # pragma: no cover - goal_base_grid is stored with every cut
            grid = None
        elif split:
            grid = regrid(base_grid, cx, old_to_new, cx.n_cells - placed.added)
        else:
            grid = base_grid
        seconds["grid"] = time.perf_counter() - t1
        out = pack(planned, plan, environment=new_env, goal_radius=goal_radius,
                   buckets_per_cell=o.get("buckets_per_cell", 2.0), dtype=field.dtype,
                   build_seconds=seconds, grid=grid)
    out = apply_families(out, *_families(o), o.get("field_options"))
    options = dict(o)
    options.update(out.info.options)
    options.update(update="with_goal", base_complex=cx, closed_faces=shut_new,
                   goal_base_complex=base, goal_base_grid=base_grid,
                   goal_split=dict(split=bool(split),
                                   cells_replaced=0 if placed is None else int(placed.replaced.size),
                                   cells_added=0 if placed is None else int(placed.added),
                                   half_size=0.0 if placed is None else placed.half_size))
    seconds = {**seconds, **out.info.build_seconds, "total": time.perf_counter() - t0}
    return dataclasses.replace(out, info=dataclasses.replace(out.info, options=options,
                                                             build_seconds=seconds))


# ---------------------------------------------------------------- obstacles


def _rebuild(field: Field, free, reason: str) -> Field:
    info = field.info
    env = info.environment
    starts = None if env is None else getattr(env, "starts", None)
    new_env = Environment(free, info.plan.goal, starts)
    o = info.options
    ff, cf = _families(o)
    out = build_field(new_env, method=info.complex.method if info.complex.method in
                      ("convex", "triangles", "trapezoids") else "convex",
                      plan=info.plan.method, buckets_per_cell=o.get("buckets_per_cell", 2.0),
                      face_field=ff, cell_field=cf, field_options=o.get("field_options"))
    out.info.options.update(update="rebuild", update_reason=reason)
    return out


#: a local repair whose region grows over more than this share of the cells (to
#: remove its T-junctions) gives way to a rebuild, which then costs about as much
GROW_SHARE = 0.25


def _local(field: Field, new_free, changed) -> Field:
    """Re-decompose the cells meeting `changed` inside `new_free`; raise on failure."""
    import shapely

    t0 = time.perf_counter()
    info = field.info
    if info.options.get("closed_faces"):
        raise JaxfieldError("faces are closed; a local repair would renumber them")
    cx = info.complex
    polys = cx.polygons()
    tree = shapely.STRtree(polys)
    touched = set(int(i) for i in tree.query(changed, predicate="intersects"))
    if not touched:
        raise JaxfieldError("the change touches no cell")
    goal = shapely.Point(info.plan.goal)
    method = cx.method if cx.method in ("convex", "triangles", "trapezoids") else "convex"
    while True:
        if info.plan.goal_cell in touched:
            raise JaxfieldError("the change touches the goal cell")
        region = shapely.intersection(shapely.union_all([polys[i] for i in touched] + [changed]),
                                      new_free)
        if region.is_empty or region.contains(goal):
            raise JaxfieldError("the region to repair is empty or holds the goal")
        pieces = decompose_polygons(region, method)
        kept = [i for i in range(cx.n_cells) if i not in touched]
        new_cx = CellComplex.from_polygons([np.asarray(cx.vertices[i]) for i in kept]
                                           + list(pieces), method=method, check=False)
        vi, fi = new_cx.t_junctions()
        if not len(vi):
            break
        # a new cell's vertex inside a kept cell's face, or the other way round (the
        # trapezoids' vertical cuts end where the region ends): the kept cell joins
        # the region, and its neighbours next round if the cut goes on
        owner = np.repeat(np.arange(new_cx.n_cells), np.diff(new_cx.vertex_start))
        both = np.concatenate([owner[vi], new_cx.face_cell[fi]])
        grow = {kept[j] for j in both.tolist() if j < len(kept)}
        if not grow:  # among the new cells only: growing cannot help
            new_cx._check_no_t_junctions()  # raises, naming the T-junction
        touched |= grow
        if len(touched) > GROW_SHARE * cx.n_cells:
            raise JaxfieldError(
                f"T-junctions: removing them would grow the repaired region over "
                f"{len(touched)} of {cx.n_cells} cells")
    # the repaired complex must tile the new free space exactly
    area = sum(p.area for p in new_cx.polygons())
    if abs(area - new_free.area) > 1e-9 * max(new_free.area, 1.0):
        raise JaxfieldError("the repaired cells do not tile the new free space")
    seconds = {"decompose": time.perf_counter() - t0}
    t0 = time.perf_counter()
    plan = make_plan(new_cx, info.plan.goal, method=info.plan.method)
    seconds["plan"] = time.perf_counter() - t0
    env = info.environment
    new_env = None if env is None else Environment(new_free, env.goal, getattr(env, "starts", None))
    o = info.options
    out = pack(new_cx, plan, environment=new_env,
               buckets_per_cell=o.get("buckets_per_cell", 2.0), build_seconds=seconds)
    out = apply_families(out, *_families(o), o.get("field_options"))
    out.info.options.update(update="local", cells_replaced=len(touched), cells_added=len(pieces))
    return out


def _change(field: Field, new_free, changed, local: bool) -> Field:
    if local:
        try:
            out = _local(field, new_free, changed)
            if certify(out).ok:
                return out
            reason = "the locally repaired field did not certify"
        except Exception as e:  # noqa: BLE001 - any failure of the repair means: rebuild
            reason = f"local repair impossible: {e}"
    else:
        reason = "local=False"
    return _rebuild(field, new_free, reason)


def add_obstacle(field: Field, obstacle, *, local: bool = True) -> Field:
    """A new field with `obstacle` (a shapely polygon) removed from the free space.

    Re-decomposes only the cells the obstacle meets where possible, else rebuilds
    (`out.info.options["update"]` is "local" or "rebuild"). Host side.
    """
    import shapely

    free = free_space(field)
    new_free = shapely.difference(free, obstacle)
    if isinstance(new_free, shapely.MultiPolygon):  # keep the goal's component
        g = shapely.Point(field.info.plan.goal)
        parts = [p for p in new_free.geoms if p.contains(g)]
        if not parts:
            raise JaxfieldError("the obstacle covers the goal")
        new_free = parts[0]
    if not new_free.contains(shapely.Point(field.info.plan.goal)):
        raise JaxfieldError("the obstacle covers the goal")
    return _change(field, new_free, obstacle, local)


def remove_obstacle(field: Field, obstacle, *, local: bool = True) -> Field:
    """A new field with `obstacle` (a shapely polygon: the region to free) added to
    the free space. Local re-decomposition where possible, else a rebuild. Host side."""
    import shapely

    free = free_space(field)
    new_free = shapely.union(free, obstacle)
    return _change(field, new_free, obstacle, local)


register_method("with_faces", with_faces)
register_method("with_goal", with_goal)
