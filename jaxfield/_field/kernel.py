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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .types import CELL_CONSTANT, CELL_GOAL, FieldGeometry, FieldParams

__all__ = ["bump", "unit", "bump_parameter", "vector_at", "slack_at"]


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
    """v / |v|, and 0 (with zero gradient) where |v| is 0."""
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    tiny = jnp.finfo(v.dtype).tiny if eps is None else eps
    ok = n2 > tiny
    return jnp.where(ok, v * jax.lax.rsqrt(jnp.where(ok, n2, 1.0)), 0.0)


def bump_parameter(rho, mask):
    """(region index i, s) from face distances `rho (F,)` and the real-face `mask (F,)`."""
    big = jnp.asarray(jnp.finfo(rho.dtype).max, rho.dtype)
    rho = jnp.maximum(rho, 0.0)  # a point a rounding error outside its cell sits on the face
    masked = jnp.where(mask, rho, big)
    i = jnp.argmin(masked)
    ri = jnp.min(masked)  # = rho[i], without a dependent gather
    num = rho - ri
    den = rho + ri
    use = mask & (jnp.arange(rho.shape[0]) != i)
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


def vector_at(geom: FieldGeometry, params: FieldParams, x, c):
    """The field at one point `x (d,)` known to lie in cell `c` (int, -1 = none).

    Returns `(d,)`; NaN when `c < 0` or the cell is not connected to the goal.
    """
    valid = (c >= 0) & (c < geom.n_cells)
    c = jnp.where(valid, c, 0)
    kind = geom.cell_kind[c]
    valid = valid & (kind >= 0) & jnp.all(jnp.isfinite(x))
    # an invalid row is computed at the goal (finite), then set to NaN: reverse mode
    # then multiplies its zero cotangent by finite partials, never 0 * NaN
    x = jnp.where(valid, x, geom.goal)
    mask = geom.face_mask[c]
    rho = geom.face_weight[c] * (geom.offsets[c] - geom.normals[c] @ x)
    i, s = bump_parameter(rho, mask)
    b = bump(s)
    vf = params.face_vectors[geom.face_slot[c, i]]
    is_goal = kind == CELL_GOAL
    p = params.attractor[c]
    # the cell field: toward the goal (goal cell), constant (kind 2) or toward p
    vc = unit(jnp.where(kind == CELL_CONSTANT, p, jnp.where(is_goal, geom.goal, p) - x))
    v = unit((1 - b) * vf + b * vc)
    d2 = jnp.sum((geom.goal - x) ** 2)
    near = d2 > 0
    dist = jnp.where(near, jnp.sqrt(jnp.where(near, d2, 1.0)), 0.0)
    v = v * jnp.where(is_goal, goal_decay(dist, geom.goal_radius), 1.0)
    return jnp.where(valid, v, jnp.nan)
