"""The jitted evaluators: `evaluate` and `locate`, the documented jit boundary.

Pure functions of `(field, points)`, compiled once per shape and dtype. A field
type other than the packed `Field` (a CAD field) implements them itself and is
handed the call (`_foreign`).
"""

from __future__ import annotations

import warnings

import numpy as np
import jax
import jax.numpy as jnp

from .._compact import row_map
from .._errors import CoordinatePrecisionWarning
from .kernel import kernel_table, vectors_at
from .locate import locate_points
from .pack import in_process
from .types import Field

__all__ = ["evaluate", "locate"]


def _to_frame(field: Field, points):
    """User points in the field's frame (`Field.origin`): host NumPy in float64, then
    shifted; points that already arrive in a float dtype of 32 bits or less cannot
    resolve the map there, which a `CoordinatePrecisionWarning` says."""
    origin = field.info.origin
    if isinstance(points, jax.Array):
        if jnp.issubdtype(points.dtype, jnp.floating) and jnp.finfo(points.dtype).bits < 64:
            _precision_warning(points.dtype, origin)
        return points - jnp.asarray(origin, points.dtype)
    a = np.asarray(points)
    if np.issubdtype(a.dtype, np.floating) and np.finfo(a.dtype).bits < 64:
        _precision_warning(a.dtype, origin)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        return a  # _points names the bad dtype
    return a.astype(np.float64) - origin


def _precision_warning(dtype, origin):
    res = float(np.spacing(np.asarray(np.max(np.abs(origin)), dtype)))
    warnings.warn(f"points given as {np.dtype(dtype).name} near {np.asarray(origin).tolist()} are "
                  f"resolved only to ~{res:.3g} there; pass float64 NumPy arrays (the field "
                  "shifts them to its own origin before casting)", CoordinatePrecisionWarning,
                  stacklevel=4)


def _points(field: Field, points):
    """Points as an `(N, d)` array of the field's dtype (in the field's frame), plus
    the leading shape. Host input stays a NumPy array (cast on the host, sent with
    the call): casting or padding it on the device would compile a small program
    for every new number of points."""
    if field.info.origin is not None:
        points = _to_frame(field, points)
    on_device = isinstance(points, jax.Array)
    xp = jnp if on_device else np
    p = points if on_device else np.asarray(points)
    d = field.dim
    if p.ndim == 0 or p.shape[-1] != d:
        raise ValueError(f"points must have shape (..., {d}), got {tuple(p.shape)}")
    if not xp.issubdtype(p.dtype, xp.floating) and not xp.issubdtype(p.dtype, xp.integer):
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
    g = field.geometry
    tab = kernel_table(g, field.params)
    return row_map(lambda x, c: vectors_at(g, tab, x, c), points, cells, batched=True)


def _evaluate_body(field: Field, points):
    cells = locate_points(field.geometry, points)
    return _evaluate_cells_body(field, points, cells)


_locate = jax.jit(_locate_body)
_evaluate_cells = jax.jit(_evaluate_cells_body)
_evaluate = jax.jit(_evaluate_body)


#: batches up to this many rows are padded to a power of two
POW2_ROWS = 2048


def batch_rows(n: int) -> int:
    """The padded length of a batch of `n` rows: a power of two up to `POW2_ROWS`
    (a small batch costs little even doubled, and its sizes then share a handful
    of compiled programs), then a multiple of an eighth of the next power of two
    below (at most 12.5 % padding), so that batches of similar size share
    compiled code."""
    if n <= POW2_ROWS:
        return max(1, 1 << max(0, n - 1).bit_length())
    step = 1 << (n.bit_length() - 4)
    return -(-n // step) * step


def pad_batch(a, fill):
    """`a (N, ...)` padded with `fill` rows up to `batch_rows(N)` (on the host for a
    NumPy array, on the device for a jax.Array)."""
    n = a.shape[0]
    m = batch_rows(n)
    if m == n:
        return a
    xp = jnp if isinstance(a, jax.Array) else np
    return xp.concatenate([a, xp.full((m - n,) + a.shape[1:], fill, a.dtype)])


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
    from .._shard import mesh_of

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
        arrays = in_process(field, p.shape[0]).arrays()
        c = _locate(arrays, pad_batch(p, jnp.nan))[: p.shape[0]]
    else:
        from .._shard import sharded_call

        c = sharded_call(_locate_body, m, field.arrays(), (p,))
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
        c = (jnp.asarray(cells, dtype=jnp.int32) if isinstance(cells, jax.Array)
             else np.asarray(cells).astype(np.int32)).reshape(-1)
        if c.shape[0] != p.shape[0]:
            raise ValueError(f"cells must have shape {lead}, got {tuple(jnp.shape(cells))}")
    m = _mesh_for(mesh, p, c)
    if m is None:
        arrays = in_process(field, p.shape[0]).arrays()
        n, pp = p.shape[0], pad_batch(p, jnp.nan)
        v = (_evaluate(arrays, pp) if c is None else
             _evaluate_cells(arrays, pp, pad_batch(c, -1)))[:n]
    else:
        from .._shard import sharded_call

        arrays = field.arrays()
        if c is None:
            v = sharded_call(_evaluate_body, m, arrays, (p,))
        else:
            v = sharded_call(_evaluate_cells_body, m, arrays, (p, c))
    return v.reshape(*lead, field.dim) if len(lead) != 1 else v
