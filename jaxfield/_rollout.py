"""Integration of many trajectories dx/dt = V(x) with cell tracking.

Fixed-step RK4 in `lax.scan`. The cell of every stage point is found by one
step of the adjacency walk from the trajectory's current cell (the cell and
its neighbours); only when some point of the batch is lost to the walk (a step
longer than a cell) does the batch fall back to the bucket grid, behind a
batch-level `lax.cond`, so the common step never pays for global location.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp

from ._kernel import vector_at
from ._locate import locate_point, walk_point
from ._types import Field

__all__ = ["Rollout", "rollout"]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Rollout:
    """Trajectories of `rollout` (a pytree).

    Attributes:
        positions: `(N, T+1, d)` states at the saved steps (every `save_every`-th,
            the start first); a trajectory that reached the goal stays put.
        cells: `(N, T+1)` int32 cell of each saved state (-1 if it left the free space).
        reached: `(N,)` bool, came within `goal_tol` of the goal.
        steps_to_goal: `(N,)` int32 first step (in integration steps) at which it was
            within `goal_tol`; -1 if never.
        dt: `()` the step size.
    """

    positions: jax.Array
    cells: jax.Array
    reached: jax.Array
    steps_to_goal: jax.Array
    dt: jax.Array

    @property
    def times(self):
        t = self.positions.shape[1]
        return jnp.arange(t) * self.dt


def _track(geom, points, cells):
    """Cells of `points (N, d)` near `cells (N,)`: walk, grid only if the walk lost one."""
    walked = jax.vmap(walk_point, in_axes=(None, 0, 0))(geom, points, cells)
    lost = (walked < 0) & jnp.all(jnp.isfinite(points), axis=1)
    return jax.lax.cond(
        jnp.any(lost),
        lambda: jnp.where(lost, jax.vmap(locate_point, in_axes=(None, 0))(geom, points), walked),
        lambda: walked,
    )


def _velocity(geom, params, points, cells):
    return jax.vmap(vector_at, in_axes=(None, None, 0, 0))(geom, params, points, cells)


def _rk4(geom, params, x, c, dt):
    k1 = _velocity(geom, params, x, c)
    y = x + 0.5 * dt * k1
    k2 = _velocity(geom, params, y, _track(geom, y, c))
    y = x + 0.5 * dt * k2
    k3 = _velocity(geom, params, y, _track(geom, y, c))
    y = x + dt * k3
    k4 = _velocity(geom, params, y, _track(geom, y, c))
    x_new = x + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x_new, _track(geom, x_new, c)


@partial(jax.jit, static_argnames=("steps", "save_every"))
def _rollout(field, starts, dt, goal_tol, steps, save_every):
    geom, params = field.geometry, field.params
    c0 = jax.vmap(locate_point, in_axes=(None, 0))(geom, starts)
    d0 = jnp.linalg.norm(starts - geom.goal, axis=1)
    reached0 = (d0 <= goal_tol) & (c0 >= 0)
    hit0 = jnp.where(reached0, 0, -1).astype(jnp.int32)

    def step(carry, k):
        x, c, reached, hit = carry
        x_new, c_new = _rk4(geom, params, x, c, dt)
        x_new = jnp.where(reached[:, None], x, x_new)
        c_new = jnp.where(reached, c, c_new)
        now = (jnp.linalg.norm(x_new - geom.goal, axis=1) <= goal_tol) & (c_new >= 0)
        hit = jnp.where(~reached & now, k + 1, hit)
        return (x_new, c_new, reached | now, hit), None

    def chunk(carry, k0):
        carry, _ = jax.lax.scan(step, carry, k0 + jnp.arange(save_every, dtype=jnp.int32))
        return carry, (carry[0], carry[1])

    carry0 = (starts, c0, reached0, hit0)
    n_saved = steps // save_every
    carry, (xs, cs) = jax.lax.scan(chunk, carry0, jnp.arange(n_saved, dtype=jnp.int32) * save_every)
    positions = jnp.concatenate([starts[None], xs], axis=0).swapaxes(0, 1)
    cells = jnp.concatenate([c0[None], cs], axis=0).swapaxes(0, 1)
    return Rollout(positions, cells, carry[2], carry[3], jnp.asarray(dt, starts.dtype))


def rollout(
    field: Field,
    starts,
    dt: float = 0.02,
    steps: int = 2000,
    *,
    goal_tol: float | None = None,
    save_every: int = 1,
) -> Rollout:
    """Integrate dx/dt = V(x) from each of `starts (N, d)` for `steps` RK4 steps of `dt`.

    A trajectory counts as reached once it is within `goal_tol` (default: a quarter
    of the field's goal radius) of the goal, and is frozen there. `save_every`
    keeps every k-th state only (`steps` must be a multiple of it). Jitted; a new
    `steps`/`save_every` compiles anew.
    """
    from ._field import _points

    if steps < 0 or save_every < 1 or steps % save_every:
        raise ValueError(
            f"steps ({steps}) must be >= 0 and a multiple of save_every ({save_every}) >= 1"
        )
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    x, lead = _points(field, starts)
    if len(lead) != 1:
        raise ValueError(f"starts must have shape (N, {field.dim}), got {tuple(jnp.shape(starts))}")
    if goal_tol is None:
        goal_tol = 0.25 * field.geometry.goal_radius
    dtype = field.dtype
    return _rollout(field, x, jnp.asarray(dt, dtype), jnp.asarray(goal_tol, dtype), steps, save_every)
