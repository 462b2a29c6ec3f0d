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
from ._errors import JaxfieldError, UnreachableCellsWarning
from ._field.assemble import pack
from ._field.pack import plan_arrays, shift, to_device
from ._field.params import apply_families, default_attractors, face_slots, pad_params
from ._field.types import Field, register_method
from ._geometry.complex import CellComplex
from ._geometry.decompose import decompose_polygons
from ._geometry.env import Environment
from ._plan import make_plan

__all__ = ["with_faces", "faces_crossing", "add_obstacle", "remove_obstacle"]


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
    nb_, slot_, ex_, kind_, fv_, att_ = to_device(host, field.dtype)
    geom = dataclasses.replace(geom, neighbor=nb_, face_slot=slot_, exit_face=ex_, cell_kind=kind_)
    params = dataclasses.replace(field.params, face_vectors=fv_, attractor=att_)
    options = dict(info.options)
    options.update(extra_options)
    new = Field(geometry=geom, params=params,
                info=dataclasses.replace(info, complex=cx, plan=plan, options=options,
                                         build_seconds=seconds))
    out = apply_families(new, *_families(options), options.get("field_options"))
    seconds["assign"] = time.perf_counter() - t0
    return out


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
    nb = base.face_neighbor.copy()
    nbf = base.face_neighbor_face.copy()
    for c, j in shut:
        r = base.face_start[c] + j
        m, mj = nb[r], nbf[r]
        r2 = base.face_start[m] + mj
        nb[[r, r2]] = -1
        nbf[[r, r2]] = -1
    cx = dataclasses.replace(base, face_neighbor=nb, face_neighbor_face=nbf)
    seconds = {"faces": time.perf_counter() - t0}
    out = _replan(field, cx, dict(base_complex=base, closed_faces=tuple(sorted(shut)),
                                  update="with_faces"), seconds)
    out.info.build_seconds["total"] = time.perf_counter() - t0
    return out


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
    if info.plan.goal_cell in touched:
        raise JaxfieldError("the change touches the goal cell")
    if not touched:
        raise JaxfieldError("the change touches no cell")
    region = shapely.intersection(shapely.union_all([polys[i] for i in touched] + [changed]), new_free)
    goal = shapely.Point(info.plan.goal)
    if region.is_empty or region.contains(goal):
        raise JaxfieldError("the region to repair is empty or holds the goal")
    method = cx.method if cx.method in ("convex", "triangles", "trapezoids") else "convex"
    pieces = decompose_polygons(region, method)
    keep = [np.asarray(cx.vertices[i]) for i in range(cx.n_cells) if i not in touched]
    new_cx = CellComplex.from_polygons(keep + list(pieces), method=method)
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
