"""Integration of many trajectories dx/dt = V(x) with cell tracking.

Fixed-step RK4 in `lax.scan` (with substeps where a step would leave the
free space, see `_safe_step`). The cell of every stage point is found by one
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
from ._locate import locate_points, walk_point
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
    """Cells of `points (N, d)` near `cells (N,)`, and whether the walk found them.

    One walk step (the cell and its neighbours); only if that lost a point does
    the batch use the bucket grid, behind a batch-level `lax.cond`."""
    walked = jax.vmap(walk_point, in_axes=(None, 0, 0))(geom, points, cells)
    lost = (walked < 0) & jnp.all(jnp.isfinite(points), axis=1)
    found = jax.lax.cond(
        jnp.any(lost),
        lambda: jnp.where(lost, locate_points(geom, points), walked),
        lambda: walked,
    )
    return found, walked >= 0


def _velocity(geom, params, points, cells):
    return jax.vmap(vector_at, in_axes=(None, None, 0, 0))(geom, params, points, cells)


def _rk4(geom, params, x, c, dt):
    """One RK4 step. `ok` says every stage point and the result lie in the current
    cell or a neighbour: a step that jumps over a whole (thin) cell is suspect,
    since the field may turn inside that cell."""
    k1 = _velocity(geom, params, x, c)
    y = x + 0.5 * dt * k1
    cy, ok2 = _track(geom, y, c)
    k2 = _velocity(geom, params, y, cy)
    y = x + 0.5 * dt * k2
    cy, ok3 = _track(geom, y, c)
    k3 = _velocity(geom, params, y, cy)
    y = x + dt * k3
    cy, ok4 = _track(geom, y, c)
    k4 = _velocity(geom, params, y, cy)
    x_new = x + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    c_new, ok5 = _track(geom, x_new, c)
    ok = ok2 & ok3 & ok4 & ok5 & jnp.all(jnp.isfinite(x_new), axis=1)
    return x_new, c_new, ok


def _substeps(geom, params, x, c, dt, n):
    """n RK4 steps of dt/n; a substep that would leave the free space is not taken."""

    def body(_, carry):
        x, c, ok_all = carry
        x1, c1, ok = _rk4(geom, params, x, c, dt / n)
        inside = (c1 >= 0) & jnp.all(jnp.isfinite(x1), axis=1)
        return jnp.where(inside[:, None], x1, x), jnp.where(inside, c1, c), ok_all & ok

    return jax.lax.fori_loop(0, n, body, (x, c, jnp.ones(c.shape, bool)))


def _safe_step(geom, params, x, c, dt, refine=(8, 64)):
    """One RK4 step of dt; trajectories whose step is suspect (left the free space,
    or jumped past the neighbours of the current cell - a step too long for a thin
    cell or a sharp corner) are redone with 8, then 64 substeps. Each retry is
    behind a batch-level `lax.cond`, so it costs nothing unless some trajectory
    needs it. A substep that would leave the free space is not taken."""
    x1, c1, ok = _rk4(geom, params, x, c, dt)
    for n in refine:
        bad = ~ok & (c >= 0)

        def redo(args, n=n, bad=bad):
            x1, c1, ok = args
            xs, cs, oks = _substeps(geom, params, x, c, dt, n)
            return (jnp.where(bad[:, None], xs, x1), jnp.where(bad, cs, c1), jnp.where(bad, oks, ok))

        x1, c1, ok = jax.lax.cond(jnp.any(bad), redo, lambda a: a, (x1, c1, ok))
    return x1, c1


@partial(jax.jit, static_argnames=("steps", "save_every", "stop_when_done"))
def _rollout(field, starts, dt, goal_tol, steps, save_every, stop_when_done):
    geom, params = field.geometry, field.params
    c0 = locate_points(geom, starts)
    d0 = jnp.linalg.norm(starts - geom.goal, axis=1)
    reached0 = (d0 <= goal_tol) & (c0 >= 0)
    hit0 = jnp.where(reached0, 0, -1).astype(jnp.int32)

    def step(carry, k):
        x, c, reached, hit = carry
        x_new, c_new = _safe_step(geom, params, x, c, dt)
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
    if not stop_when_done:
        carry, (xs, cs) = jax.lax.scan(
            chunk, carry0, jnp.arange(n_saved, dtype=jnp.int32) * save_every
        )
    else:
        # the same chunks in a while_loop that ends once every trajectory has
        # reached the goal or left the free space; later rows repeat the last state
        xs = jnp.zeros((n_saved,) + starts.shape, starts.dtype)
        cs = jnp.zeros((n_saved,) + c0.shape, jnp.int32)

        def more(state):
            k, carry, _, _ = state
            return (k < n_saved) & ~jnp.all(carry[2] | (carry[1] < 0))

        def body(state):
            k, carry, xs, cs = state
            carry, (x, c) = chunk(carry, k * save_every)
            return k + 1, carry, xs.at[k].set(x), cs.at[k].set(c)

        k, carry, xs, cs = jax.lax.while_loop(more, body, (jnp.int32(0), carry0, xs, cs))
        later = (jnp.arange(n_saved) >= k)[:, None]
        xs = jnp.where(later[..., None], carry[0][None], xs)
        cs = jnp.where(later, carry[1][None], cs)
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
    stop_when_done: bool = True,
) -> Rollout:
    """Integrate dx/dt = V(x) from each of `starts (N, d)` for `steps` RK4 steps of `dt`.

    A trajectory counts as reached once it is within `goal_tol` (default: a quarter
    of the field's goal radius) of the goal, and is frozen there. `save_every`
    keeps every k-th state only (`steps` must be a multiple of it). With
    `stop_when_done` (default) integration ends once every trajectory has reached
    the goal (or left the free space) and the remaining rows repeat the final
    state; pass False for a fixed-length `lax.scan` (reverse-mode differentiable).
    Jitted; a new `steps`/`save_every` compiles anew.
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
    return _rollout(field, x, jnp.asarray(dt, dtype), jnp.asarray(goal_tol, dtype), steps, save_every,
                    stop_when_done)
