"""save_field / load_field: a versioned `.npz` of the packed arrays (host side).

The file holds the geometry and parameter arrays, the format version, and the
complex's cells (vertex arrays) and plan so plotting works after loading. The
environment is stored as GeoJSON text when it has one.

A complex of dimension d != 2 is also stored flat (`complex/nd/*`: the face and
vertex rows of `CellComplex` and every face's vertices) and rebuilt from those
arrays; 2-D files are unchanged, so the format version stays 1 (earlier
versions could not reload an n-D complex at all).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import fields

import numpy as np
import jax

from .._errors import FieldFileError
from .pack import to_device
from .types import Field, FieldGeometry, FieldInfo, FieldParams

__all__ = ["save_field", "load_field", "FORMAT_VERSION"]

FORMAT_VERSION = 1
_MAGIC = "jaxfield-field"


def save_field(field: Field, path) -> None:
    """Write `field` to `path` (a `.npz`; host side)."""
    arrays = {}
    for f in fields(FieldGeometry):
        arrays["geometry/" + f.name] = np.asarray(getattr(field.geometry, f.name))
    for f in fields(FieldParams):
        arrays["params/" + f.name] = np.asarray(getattr(field.params, f.name))
    info = field.info
    meta = dict(magic=_MAGIC, version=FORMAT_VERSION, dtype=str(field.dtype),
                options=info.options, build_seconds=info.build_seconds)
    if info.origin is not None:  # float64 in JSON (repr round-trips exactly)
        meta["origin"] = [float(v) for v in np.asarray(info.origin, np.float64)]
    cx, plan = info.complex, info.plan
    if cx is not None:
        arrays["complex/vertex_counts"] = np.array([len(v) for v in cx.vertices])
        arrays["complex/vertices"] = np.concatenate(cx.vertices)
        meta["complex_method"] = cx.method
        meta["complex_dim"] = cx.dim
        if cx.dim != 2:  # n-D: the flat complex itself (2-D files keep the polygon form)
            for name in ("face_start", "face_normal", "face_offset", "face_neighbor",
                         "face_neighbor_face", "vertex_start", "vertex"):
                arrays["complex/nd/" + name] = np.asarray(getattr(cx, name))
            arrays["complex/nd/face_centroids"] = np.asarray(cx.face_centroids)
            table = cx.explicit_face_vertices
            if hasattr(table, "index"):  # the lazy table of the n-D builders: no loop over faces
                arrays["complex/nd/face_vertices"] = table.vertex[table.index]
                arrays["complex/nd/face_vertex_start"] = np.asarray(table.start)
            else:
                fv = [f for fs in cx.face_vertices for f in fs]
                arrays["complex/nd/face_vertices"] = np.concatenate(fv)
                arrays["complex/nd/face_vertex_start"] = np.concatenate([[0], np.cumsum([len(f) for f in fv])])
    if plan is not None:
        for name in ("successor", "exit_face", "reachable", "cost"):
            arrays["plan/" + name] = np.asarray(getattr(plan, name))
        arrays["plan/goal"] = np.asarray(plan.goal)
        meta["plan_goal_cell"] = int(plan.goal_cell)
        meta["plan_method"] = plan.method
    env = info.environment
    if env is not None and hasattr(env, "to_geojson"):
        meta["environment_geojson"] = env.to_geojson()
    arrays["meta"] = np.array(json.dumps(meta))
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def load_field(path) -> Field:
    """Read a field written by `save_field`; a corrupt file or another format
    version raises `FieldFileError`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data.pop("meta")))
    except FileNotFoundError:
        raise FieldFileError(f"{path}: no such field file") from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise FieldFileError(f"{path}: not a readable jaxfield field file ({e})") from None
    if not isinstance(meta, dict) or meta.get("magic") != _MAGIC:
        raise FieldFileError(f"{path}: not a jaxfield field file")
    if meta.get("version") != FORMAT_VERSION:
        raise FieldFileError(
            f"{path}: field file format version {meta.get('version')}, this jaxfield reads "
            f"version {FORMAT_VERSION}; rebuild the field with `jaxfield build`"
        )
    try:
        if "geometry/grid_edges" not in data:  # written before breakpoint grids: uniform
            n = data["geometry/normals"]
            data["geometry/grid_edges"] = np.zeros((n.shape[2], 0), n.dtype)
        if "geometry/face_corner" not in data:  # written before the corner flags
            data["geometry/face_corner"] = np.zeros(data["geometry/face_mask"].shape, bool)
        # cast on the host, one transfer (`pack.to_device`): `jnp.asarray` of float64
        # arrays without x64 compiled a conversion for every new map's shapes
        dtype = jax.dtypes.canonicalize_dtype(data["geometry/normals"].dtype)
        gn, pn = [f.name for f in fields(FieldGeometry)], [f.name for f in fields(FieldParams)]
        arrays = to_device([data["geometry/" + k] for k in gn] + [data["params/" + k] for k in pn],
                           dtype)
        geom = FieldGeometry(**dict(zip(gn, arrays[:len(gn)])))
        params = FieldParams(**dict(zip(pn, arrays[len(gn):])))
    except KeyError as e:
        raise FieldFileError(f"{path}: field file is missing array {e}") from None
    cx = plan = env = None
    if "complex/vertices" in data:
        from .._geometry.complex import CellComplex

        if "complex/nd/face_start" in data:
            nd = {k[len("complex/nd/"):]: v for k, v in data.items() if k.startswith("complex/nd/")}
            fvc = nd.pop("face_vertices")
            cx = CellComplex._from_flat(**nd, face_vertex_index=np.arange(len(fvc)),
                                        face_vertex_source=fvc,
                                        method=meta.get("complex_method", "custom"))
        else:
            counts = data["complex/vertex_counts"]
            polys = np.split(data["complex/vertices"], np.cumsum(counts)[:-1])
            cx = CellComplex.from_polygons(polys, method=meta.get("complex_method", "custom"), check=False)
    if "plan/successor" in data:
        from .._plan import Plan

        plan = Plan(goal=data["plan/goal"], goal_cell=meta["plan_goal_cell"],
                    successor=data["plan/successor"], exit_face=data["plan/exit_face"],
                    reachable=data["plan/reachable"], cost=data["plan/cost"],
                    method=meta.get("plan_method", "dijkstra"))
    if "environment_geojson" in meta:
        try:
            from .._geometry.env import Environment

            env = Environment.from_geojson(meta["environment_geojson"])
        except Exception:  # the field itself is intact; the map is only for plots
            env = None
    origin = meta.get("origin")
    info = FieldInfo(complex=cx, plan=plan, environment=env, bounds=None if cx is None else cx.bounds,
                     build_seconds=meta.get("build_seconds", {}), options=meta.get("options", {}),
                     origin=None if origin is None else np.asarray(origin, np.float64))
    return Field(geometry=geom, params=params, info=info)
