"""The one evaluation kernel, written for ONE point and lifted with `jax.vmap`.

For a point x in cell c (section IV of the main paper):

* distances to the face hyperplanes, rho_j = w_j (offset_j - normal_j . x),
  with w_j = 1 in intermediate cells (so the nearest face is the generalised
  Voronoi region) and w_j = 1 / (offset_j - normal_j . goal) in the goal cell
  (so the nearest face is the cone from the goal over that face: the paper's
  goal-cell regions of influence). One kernel, the data picks the branch;
* the region of influence i = argmin_j rho_j;
* the bump parameter s = 1 - prod_{j != i} (rho_j - rho_i) / (rho_j + rho_i):
  0 on face i, 1 where another face is as near (the region's other boundary);
* b(s) = lambda(s) / (lambda(s) + lambda(1 - s)), lambda(s) = exp(-1/s) / s
  (eqs. (1)-(2)); every derivative of b vanishes at 0 and 1;
* V = unit((1 - b) V_f + b V_c): the face field on the face, the cell field on
  the region's other boundary, with V_c = unit(p - x) (attractor p) in an
  intermediate cell, the constant unit(p) in a cell of kind 2 (a constant cell
  field, Definition 2) and unit(goal - x) in the goal cell;
* in the goal cell V is multiplied by a smooth decay that is 1 outside the ball
  of radius `goal_radius` and vanishes linearly at the goal (eq. (5) asks for
  V_c(goal) = 0 and V_c . (goal - x) > 0; a linear decay converges
  exponentially instead of the flat bump's sub-exponential crawl).

Everything is gradient-safe: divisions and square roots see a safe operand on
the branch that is discarded (the double `jnp.where`).

Batched callers first gather every per-cell input of the kernel into one table
(`kernel_table`: a row per cell holding its weighted hyperplanes, its face
vectors, its cell-field point and its kind) and pass that in place of the
parameters: the kernel then reads ONE row per point. On CPU each gather of a
per-cell array is a loop of its own; one row of ~24 numbers instead of seven
arrays (two of them gathered through the face slots) made known-cell evaluation
~1.25x faster on its own (`experiments/bench_evaluate.py`). The table is a
function of the parameters, so gradients flow through it to `FieldParams` as
before.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dataclass_field

import jax
import jax.numpy as jnp

from .types import CELL_CONSTANT, CELL_GOAL, FieldGeometry, FieldParams

__all__ = ["bump", "unit", "bump_parameter", "vector_at", "vectors_at", "slack_at", "KernelTable",
           "kernel_table"]


def bump(s):
    """The C-infinity step b(s): 0 for s <= 0, 1 for s >= 1, smooth between.

    b = lambda(s) / (lambda(s) + lambda(1-s)) = 1 / (1 + (s/u) exp((u - s) / (s u))),
    u = 1 - s: one exp, no log. Where the exponent passes +-L, b is within
    exp(-L) of 0 or 1 (as are its derivatives) and is set to exactly 0 or 1, so
    nothing overflows and b stays monotone: L = 80 in float64; in float32 L = 30
    (exp(-30) ~ 1e-13, far below float32's resolution), because the chain rule
    squares exp(L) there and exp(2 x 80) overflows float32 (NaN derivatives).
    """
    lim = 80.0 if s.dtype == jnp.float64 else 30.0
    inside = (s > 0) & (s < 1)
    t = jnp.where(inside, s, 0.5)
    u = 1 - t
    z = (u - t) / (t * u)
    mid = inside & (jnp.abs(z) < lim)
    zs = jnp.where(mid, z, 0.0)
    one = jnp.where((s >= 1) | (inside & (z <= -lim)), 1.0, 0.0)
    return jnp.where(mid, 1 / (1 + (t / u) * jnp.exp(zs)), one.astype(s.dtype))


def unit(v, eps=None):
    """v / |v|, and 0 (with zero gradient) where |v| is 0.

    |v|^2 is a dot product, not `sum(v * v)`: on CPU a vmapped sum over the few
    coordinates is a slow reduction loop of its own, the batched dot is not
    (~12 % of known-cell evaluation, `experiments/bench_evaluate.py`)."""
    n2 = jnp.einsum("...i,...i->...", v, v)
    tiny = jnp.finfo(v.dtype).tiny if eps is None else eps
    ok = n2 > tiny
    r = jax.lax.rsqrt(jnp.where(ok, n2, 1.0))
    return jnp.where(ok[..., None], v * r[..., None], 0.0)


def bump_parameter(rho, mask):
    """(region index i, s) from face distances `rho (F,)` and the real-face `mask (F,)`.

    `mask=None`: every slot counts, padded ones carrying a huge distance (the
    `KernelTable` convention), whose factor of the product is then exactly 1."""
    rho = jnp.maximum(rho, 0.0)  # a point a rounding error outside its cell sits on the face
    if mask is None:
        masked = rho
        use = True
    else:
        big = jnp.asarray(jnp.finfo(rho.dtype).max, rho.dtype)
        masked = jnp.where(mask, rho, big)
        use = mask
    i = jnp.argmin(masked)
    ri = jnp.min(masked)  # = rho[i], without a dependent gather
    num = rho - ri
    den = rho + ri
    use = use & (jnp.arange(rho.shape[0]) != i)
    ok = den > 0
    # den == 0 only at a vertex where face i and j meet (both distances 0):
    # the ratio 0 puts V on the cell field there, which points into the cell.
    ratio = jnp.where(use, jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0), 1.0)
    return i, 1.0 - jnp.prod(ratio)


def slack_at(geom: FieldGeometry, x, c):
    """max_j (normal_j . x - offset_j) over the real faces of cell c: <= 0 inside."""
    n = geom.normals[c]
    viol = n @ x - geom.offsets[c]
    return jnp.max(jnp.where(geom.face_mask[c], viol, -jnp.inf))



def goal_decay(dist, radius):
    """1 for dist >= radius, ~2 dist / radius near 0, smooth (flat blend by `bump`)."""
    t = dist / radius
    b = bump(t)
    return b + (1 - b) * (2 * t) * jax.lax.rsqrt(1 + 4 * t * t)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class KernelTable:
    """Every per-cell input of the kernel, one row per cell (`kernel_table`).

    `rows (C, K)`, K = F (weighted offsets) + F d (weighted normals) + F d (face
    vectors) + d (cell-field point) + 2 (constant-field flag, kind), in the
    field's dtype. A padded face has offset `_pad_rho` and normal 0, so its
    distance is never the least and its factor of the bump product is exactly 1:
    the kernel needs no face mask.
    """

    rows: jax.Array
    faces: int = dataclass_field(metadata=dict(static=True))


def _pad_rho(dtype):
    """The distance of a padded face: so large that `(PAD - r) / (PAD + r)` rounds to
    exactly 1 for every real distance r, and finite (max / 4: no overflow in the sum)."""
    return jnp.asarray(jnp.finfo(dtype).max / 4, dtype)


def kernel_table(geom: FieldGeometry, params: FieldParams) -> KernelTable:
    """The `KernelTable` of a field: what `vector_at` reads, gathered once.

    Cheap (C rows, no point data) and differentiable in `params`; build it once
    outside a loop over points or steps and pass it to `vector_at` in place of
    the parameters."""
    w = geom.face_weight
    mask = geom.face_mask
    C, F, d = geom.normals.shape
    dt = geom.normals.dtype
    wn = jnp.where(mask[..., None], geom.normals * w[..., None], 0.0)
    wo = jnp.where(mask, w * geom.offsets, _pad_rho(dt))
    vf = params.face_vectors[geom.face_slot].astype(dt)
    kind = geom.cell_kind
    # the cell field: unit(a - x), or unit(a) for a constant cell field
    a = jnp.where((kind == CELL_GOAL)[:, None], geom.goal, params.attractor).astype(dt)
    flags = jnp.stack([(kind == CELL_CONSTANT).astype(dt), kind.astype(dt)], axis=1)
    rows = jnp.concatenate([wo, wn.reshape(C, F * d), vf.reshape(C, F * d), a, flags], axis=1)
    return KernelTable(rows=rows, faces=F)


def _undecayed(geom: FieldGeometry, table: KernelTable, x, c):
    """The kernel at one point before the goal decay: `(V (d,), x, decays, valid)`,
    `x` the point it was computed at (the goal for an invalid row) and `decays`
    whether the goal decay applies (a goal cell)."""
    F, d = table.faces, x.shape[0]
    valid = (c >= 0) & (c < geom.n_cells)
    c = jnp.where(valid, c, 0)
    # one gather per point; the barrier keeps XLA from re-gathering inside each
    # consumer of the row (measured: ~6 % of the kernel's time)
    row = jax.lax.optimization_barrier(table.rows[c])
    o = F + F * d
    wo, wn, vfs = row[:F], row[F:o].reshape(F, d), row[o:o + F * d].reshape(F, d)
    a, const, kind = row[o + F * d:o + F * d + d], row[-2] > 0.5, row[-1]
    valid = valid & (kind >= 0) & jnp.all(jnp.isfinite(x))
    # an invalid row is computed at the goal (finite), then set to NaN: reverse mode
    # then multiplies its zero cotangent by finite partials, never 0 * NaN
    x = jnp.where(valid, x, geom.goal)
    rho = wo - wn @ x
    i, s = bump_parameter(rho, None)
    b = bump(s)
    vf = vfs[i]
    # the cell field: toward the goal (goal cell), constant (kind 2) or toward p
    vc = unit(a - jnp.where(const, 0.0, x))
    v = unit((1 - b) * vf + b * vc)
    return v, x, kind == CELL_GOAL, valid


def _decay_at(geom: FieldGeometry, x):
    """`goal_decay` of the distance from `x (d,)` to the goal."""
    d2 = jnp.sum((geom.goal - x) ** 2)
    near = d2 > 0
    dist = jnp.where(near, jnp.sqrt(jnp.where(near, d2, 1.0)), 0.0)
    return goal_decay(dist, geom.goal_radius)


def _table(geom, params) -> KernelTable:
    return params if isinstance(params, KernelTable) else kernel_table(geom, params)


def vector_at(geom: FieldGeometry, params, x, c):
    """The field at one point `x (d,)` known to lie in cell `c` (int, -1 = none).

    `params` is the field's `FieldParams`, or its `kernel_table` (what batched
    callers pass: built once, not per point). Returns `(d,)`; NaN when `c < 0`
    or the cell is not connected to the goal.
    """
    v, x, decays, valid = _undecayed(geom, _table(geom, params), x, c)
    v = v * jnp.where(decays, _decay_at(geom, x), 1.0)
    return jnp.where(valid, v, jnp.nan)


def vectors_at(geom: FieldGeometry, params, xs, cs):
    """`vmap(vector_at)` over a block of points `xs (B, d)` in cells `cs (B,)`, the
    goal decay computed only when some row of the block lies in a goal cell
    (behind a `lax.cond`): most blocks of a large batch have none, and the decay
    costs ~15 % of the kernel. Equal to `vector_at` row by row."""
    table = _table(geom, params)
    v, _, decays, valid = jax.vmap(lambda x, c: _undecayed(geom, table, x, c))(xs, cs)

    def decayed(v):
        x = jnp.where(valid[:, None], xs, geom.goal)  # as `_undecayed` computed it
        f = jax.vmap(lambda x: _decay_at(geom, x))(x)
        return v * jnp.where(decays, f, 1.0)[:, None]

    v = jax.lax.cond(jnp.any(decays), decayed, lambda v: v, v)
    return jnp.where(valid[:, None], v, jnp.nan)
