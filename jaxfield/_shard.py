"""Scale-out over several devices (and hosts) with JAX's own sharding machinery.

The batch axis of the points (or rollout starts) is split over a
`jax.sharding.Mesh`; the field is replicated on every device of the mesh. The
kernels are per-point (or per-trajectory) and need no communication, so each
device runs the single-device code on its own block under `jax.shard_map`:
results are identical to the single-device run, and a rollout's early stop
(`stop_when_done`) is decided per device, so a device whose trajectories have
all arrived stops early.

Host side, not jitted: `make_mesh`, `replicate`, `shard_points`. The sharded
calls themselves are jitted once per (function, mesh, static options).

Several processes: after `jax.distributed.initialize()` (or
`jaxfield.distributed.initialize()`), `make_mesh()` spans the devices of every
process; a host batch that every process holds alike is placed block by block
(each process its own devices' blocks), and points built with
`jax.make_array_from_process_local_data(sharding, local_points)` are passed to
`evaluate` / `locate` / `rollout` as they are; `to_host` gathers a result
(see `docs/scale.md`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import jax
import jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

__all__ = ["make_mesh", "replicate", "shard_points", "mesh_of", "to_host"]

AXIS = "points"


def make_mesh(devices=None, axis_name: str = AXIS) -> Mesh:
    """A 1-D mesh over `devices` (default: every device of every process,
    `jax.devices()`), with one axis named `axis_name`, for the batch of points."""
    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("make_mesh: no devices")
    return Mesh(np.array(devs, dtype=object), (axis_name,))


def _batch_spec(mesh: Mesh) -> P:
    """Split the leading axis over every axis of the mesh (all its devices)."""
    names = tuple(mesh.axis_names)
    return P(names if len(names) > 1 else names[0])


def replicate(tree, mesh: Mesh):
    """Place every array leaf of `tree` (e.g. a `Field`) whole on every device of
    `mesh`. Leaves already placed that way are left alone. Works when the mesh
    spans several processes (each process passes the same values)."""
    sharding = NamedSharding(mesh, P())

    def put(a):
        if not isinstance(a, (jax.Array, np.ndarray)):
            return a
        if isinstance(a, jax.Array) and a.sharding == sharding:
            return a
        if _multi_process(mesh):
            host = np.asarray(a)
            return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])
        return jax.device_put(a, sharding)

    return jax.tree_util.tree_map(put, tree)


def _multi_process(mesh: Mesh) -> bool:
    me = jax.process_index()
    return any(d.process_index != me for d in mesh.devices.flat)


def to_host(a):
    """`a` as NumPy holding its whole value. An array split over several processes
    is all-gathered (`multihost_utils.process_allgather`): every process must make
    the call (SPMD) and each receives the whole array. Non-arrays pass through."""
    if isinstance(a, jax.Array) and not a.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(a, tiled=True))
    return np.asarray(a) if isinstance(a, (jax.Array, np.ndarray)) else a


def mesh_of(x) -> Mesh | None:
    """The mesh of `x` if it is a jax.Array split (NamedSharding) over several devices."""
    s = getattr(x, "sharding", None)
    if isinstance(s, NamedSharding) and len(s.device_set) > 1:
        return s.mesh
    return None


def shard_points(points, mesh: Mesh | None = None, *, fill=np.nan):
    """`points (N, ...)` split along the leading axis over `mesh` (default
    `make_mesh()`), padded with `fill` rows up to a multiple of the device count.

    Returns `(sharded, n)` with `n` the number of real rows. Padding with NaN is
    harmless: NaN points are located in no cell (-1) and evaluate to NaN.
    """
    mesh = make_mesh() if mesh is None else mesh
    sharding = NamedSharding(mesh, _batch_spec(mesh))
    n_dev = mesh.size
    if isinstance(points, jax.Array) and not points.is_fully_addressable:
        n = points.shape[0]
        if n % n_dev:
            raise ValueError(
                f"a multi-process batch of {n} rows must be a multiple of the {n_dev} devices"
            )
        if points.sharding != sharding:
            points = jax.jit(lambda a: a, out_shardings=sharding)(points)
        return points, n
    if _multi_process(mesh):
        # the same host batch on every process: each places only its own blocks
        # (`jax.device_put` would first compare the value across processes, which
        # costs a collective and fails on the NaN rows of a padded batch)
        host = np.asarray(points)
        n = host.shape[0]
        pad = (-n) % n_dev
        if pad:
            width = [(0, pad)] + [(0, 0)] * (host.ndim - 1)
            host = np.pad(host, width, constant_values=np.asarray(fill, host.dtype))
        return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx]), n
    a = jnp.asarray(points) if not isinstance(points, jax.Array) else points
    n = a.shape[0]
    pad = (-n) % n_dev
    if pad:
        width = [(0, pad)] + [(0, 0)] * (a.ndim - 1)
        a = jnp.pad(a, width, constant_values=jnp.asarray(fill, a.dtype))
    if a.sharding != sharding:
        a = jax.device_put(a, sharding)
    return a, n


@lru_cache(maxsize=64)
def _sharded(fn, mesh: Mesh, n_batched: int, out_specs_key, static: tuple):
    """jit(shard_map(fn)) with the field (first argument) replicated and the next
    `n_batched` arguments split along their leading axis; further arguments
    (replicated scalars) follow. `static` is passed to `fn` as keyword arguments."""
    spec = _batch_spec(mesh)
    kw = dict(static)

    def body(field, *args):
        return fn(field, *args, **kw)

    def in_specs_for(n_extra):
        return (P(),) + (spec,) * n_batched + (P(),) * n_extra

    out_specs = out_specs_key(spec)

    @jax.jit
    def run(field, *args):
        n_extra = len(args) - n_batched
        return jax.shard_map(
            body, mesh=mesh, in_specs=in_specs_for(n_extra), out_specs=out_specs, check_vma=False
        )(field, *args)

    return run


def sharded_call(fn, mesh: Mesh, field, batched, extra=(), *, out_specs=None, static=()):
    """Run `fn(field, *batched, *extra, **static)` split over `mesh`.

    `batched` arrays are padded (NaN for floats, -1 for ints) to a multiple of
    the device count and split along axis 0; `extra` are replicated. Returns the
    output with the padding rows removed. `out_specs(spec)` gives the output's
    partition specs from the batch spec (default: every output split like the input).
    """
    placed, ns = [], []
    for a in batched:
        fill = -1 if jnp.issubdtype(jnp.asarray(a).dtype, jnp.integer) else np.nan
        s, n = shard_points(a, mesh, fill=fill)
        placed.append(s)
        ns.append(n)
    n = ns[0]
    field = replicate(field, mesh)
    extra = tuple(replicate(jnp.asarray(e), mesh) for e in extra)
    key = out_specs if out_specs is not None else _same_spec
    run = _sharded(fn, mesh, len(placed), key, tuple(sorted(static)))
    out = run(field, *placed, *extra)
    padded = placed[0].shape[0]
    if padded == n:
        return out
    flat, treedef = jax.tree_util.tree_flatten(out)
    marks = _split_leaves(key(_batch_spec(mesh)), len(flat))
    flat = [a[:n] if m else a for a, m in zip(flat, marks)]
    return jax.tree_util.tree_unflatten(treedef, flat)


def _same_spec(spec):
    return spec


def _split_leaves(specs, n_leaves):
    """For each output leaf: is it split along the batch axis (a non-empty spec)?"""
    if isinstance(specs, P):
        return [len(specs) > 0] * n_leaves
    flat = jax.tree_util.tree_flatten(specs, is_leaf=lambda s: isinstance(s, P))[0]
    return [len(s) > 0 for s in flat]
