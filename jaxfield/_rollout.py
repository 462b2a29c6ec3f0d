"""Integration of many trajectories dx/dt = V(x) with cell tracking.

Fixed-step RK4 (or Heun, Euler) in `lax.scan` (with substeps where a step
jumps a thin cell, see `_step_compact`). With safe stepping (the default) the
chord from the last saved state to every new state is walked through the
complex (`segment_free`); a step whose chord would leave the free space is
replaced by the first of dt/4, dt/16, ... whose chord stays in it (`_shorten`),
so saved states and the straight segments between them never leave the free
space. The cell of every stage point is
found by one step of the adjacency walk from the trajectory's current cell (the
cell and its neighbours); only the points lost to the walk (a step longer than
a cell) are located with the bucket grid, and only the suspect trajectories are
redone with substeps: both gather their rows into small fixed-size passes
(`on_subset`), so the common step never pays for them and a rare one pays in
proportion to the rows that need it, not to the batch.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
import jax
import jax.numpy as jnp
from jax.sharding import PartitionSpec as P

from ._field.kernel import kernel_table, slack_at, vectors_at
from ._field.pack import in_process
from ._compact import on_subset, on_subset_once, row_map
from ._field.locate import locate_points, segment_free, walk_point
from ._field.types import Field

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
        shortened: `(N,)` int32 steps that safe stepping shortened (a step of less
            than `dt`, or a pause, so that the chord from the last saved state stays
            in the free space); None when the rollout did not use safe stepping.
        origin: None, or the `(d,)` origin of the field's frame when the field has
            one (`Field.origin`): `positions` are then float64 NumPy in the user's
            coordinates and `local_positions()` gives them in the field's frame.
        halted: `(N,)` bool, a trajectory that stopped short of the goal inside the
            free space because its step no longer moved it (safe stepping found no
            chord to take from a state that is also its chord's anchor: it would
            wait there at every later step). Stepping ends for it; it is not
            reached. None where the rollout does not track it (CAD fields).
    """

    positions: jax.Array
    cells: jax.Array
    reached: jax.Array
    steps_to_goal: jax.Array
    dt: jax.Array
    shortened: jax.Array | None = None
    origin: jax.Array | None = None
    halted: jax.Array | None = None

    def local_positions(self):
        """`positions` in the frame of the field that made them (`Field.origin`
        subtracted in float64 on the host when there is one)."""
        if self.origin is None:
            return self.positions
        if isinstance(self.positions, np.ndarray):
            return self.positions.astype(np.float64) - np.asarray(self.origin, np.float64)
        return self.positions - self.origin  # traced (under jit): as precise as its dtype

    @property
    def times(self):
        t = self.positions.shape[1]
        return jnp.arange(t) * self.dt


class StepAux(NamedTuple):
    """The polygonal rollout's own step state (`carry[4]`): the anchor of the chord
    checks (the last saved state and its cell), the rows that can no longer move,
    and each row's count of shortened steps."""

    anchor: jax.Array
    anchor_cell: jax.Array
    halted: jax.Array
    shortened: jax.Array


def _walk(geom, points, cells):
    return jax.vmap(walk_point, in_axes=(None, 0, 0))(geom, points, cells)


def _track(geom, points, cells, compact=True):
    """Cells of `points (N, d)` near `cells (N,)`, and whether the walk found them.

    One walk step (the cell and its neighbours); only the points that walk lost
    are located with the bucket grid. With `compact`, a point strictly inside its
    current cell keeps it without looking at the neighbours (the walk would pick
    it too: a face neighbour lies beyond the shared face, so its slack is >= 0),
    and only the other points walk."""
    # cells are integers: no gradient flows through tracking, so its while_loops
    # (row compaction) are safe inside a reverse-differentiated rollout
    points = jax.lax.stop_gradient(points)
    if compact:
        safe = jnp.where(cells >= 0, cells, 0)
        slack = jax.vmap(slack_at, in_axes=(None, 0, 0))(geom, points, safe)
        stay = (cells >= 0) & (slack < 0)
        (walked,) = on_subset(~stay & (cells >= 0), lambda p, c: (_walk(geom, p, c),),
                               (points, cells), (jnp.where(stay, cells, -1),))
    else:
        walked = _walk(geom, points, cells)
    lost = (walked < 0) & jnp.all(jnp.isfinite(points), axis=1)
    (found,) = on_subset(lost, lambda p: (locate_points(geom, p),), (points,), (walked,),
                          compact)
    return found, walked >= 0


def _velocity(geom, params, points, cells):
    return row_map(lambda x, c: vectors_at(geom, params, x, c), points, cells, batched=True)


def _explicit(geom, params, x, c, dt, compact, a, w, div):
    """One step of an explicit Runge-Kutta method whose stages are
    `y_s = x + a_s dt k_(s-1)` (RK4, Heun, Euler), `x_new = x + (dt / div) sum_s w_s k_s`.
    `ok` says every stage point and the result lie in the current cell or a
    neighbour: a step that jumps over a whole (thin) cell is suspect, since the field
    may turn inside that cell. A step whose stages disagree is suspect too: when
    `|sum_s w_s k_s| < STALL * sum_s w_s |k_s|` the field turns within the step by
    far more than the step resolves. In a cell narrower than dt whose two long
    sides both feed it (face vectors pointing into the cell from each side, the
    cell field along it), RK4's stages land on alternate sides and cancel: a
    discrete fixed point of a field without one (clutter, trapezoids, away-from-exit
    faces on the geodesic plan: a start stalled at dt = 0.02 in a cell 0.013 wide,
    its stages (0.80, 0.60), (-1.00, -0.10), (0.73, -0.69), (-0.26, 0.97)).

    All stages, and the tracking of the result, run in one `fori_loop` (the first
    stage point is x itself, in its own cell; the last pass tracks x_new and
    evaluates nothing), so the kernel and the tracking are compiled once per call
    site, not once per stage: compile time is most of a first rollout's cost."""
    S = len(a)
    av, wv = jnp.asarray(a, x.dtype), jnp.asarray(w, x.dtype)
    dt = _toward_goal(geom, x, dt)

    def stage(s, carry):
        k, acc, speed, ok, _ = carry
        y = jnp.where(s < S, x + av[jnp.minimum(s, S - 1)] * dt * k, x + (dt / div) * acc)
        cy, oks = jax.lax.cond(s > 0, lambda yy: _track(geom, yy, c, compact),
                               lambda yy: (c, jnp.ones(c.shape, bool)), y)
        k = jax.lax.cond(s < S, lambda: _velocity(geom, params, y, cy), lambda: k)
        ws = jnp.where(s < S, wv[jnp.minimum(s, S - 1)], 0.0)
        return k, acc + ws * k, speed + ws * _speed(k), ok & oks, cy

    zero = jnp.zeros_like(x)
    _, acc, speed, ok, c_new = jax.lax.fori_loop(
        0, S + 1, stage, (zero, zero, jnp.zeros(c.shape, x.dtype), jnp.ones(c.shape, bool), c))
    x_new = x + (dt / div) * acc
    agree = _speed(acc) >= STALL * speed
    return x_new, c_new, ok & agree & jnp.all(jnp.isfinite(x_new), axis=1)


#: a step whose stages' weighted mean velocity is shorter than this share of
#: their weighted mean speed is suspect (see `_explicit`)
STALL = 0.5


def _speed(v):
    """Row norms for the stall test only: it decides, it carries no gradient (a
    reverse pass skips it, and sqrt's gradient at a zero stage never arises)."""
    return jnp.linalg.norm(jax.lax.stop_gradient(v), axis=1)


def _toward_goal(geom, x, dt):
    """`(N, 1)` per-row step lengths: `dt`, or the distance to the goal where that is
    less. A step that could pass the goal is cut to reach it at most: the field
    turns around at the goal (it points at it from every side), so from within
    half a step RK4's stages land on both sides and cancel, `x + dt/6 (V - 2V +
    2V - V) = x`, a fixed point outside a goal ball smaller than the step (a
    fuzzed map whose goal lay 0.02 from a cell face, dt 0.047: 9 of 12 starts
    stopped 0.01 from the goal). Cut to the distance d, the last stage lands on
    the goal and the step ends ~d/6 from it. The distance is floored away from 0
    so its gradient stays finite at the goal."""
    d = jnp.sqrt(jnp.maximum(jnp.sum((x - geom.goal) ** 2, axis=1), jnp.finfo(x.dtype).tiny))
    return jnp.minimum(dt, d)[:, None]


def _rk4(geom, params, x, c, dt, compact=True):
    """One RK4 step (see `_explicit`)."""
    return _explicit(geom, params, x, c, dt, compact, (0.0, 0.5, 0.5, 1.0),
                     (1.0, 2.0, 2.0, 1.0), 6.0)


def _heun(geom, params, x, c, dt, compact=True):
    """One step of Heun's method (explicit trapezoid, 2nd order; see `_explicit`)."""
    return _explicit(geom, params, x, c, dt, compact, (0.0, 1.0), (1.0, 1.0), 2.0)


def _euler(geom, params, x, c, dt, compact=True):
    """One explicit Euler step (1st order; see `_explicit`)."""
    return _explicit(geom, params, x, c, dt, compact, (0.0,), (1.0,), 1.0)


INTEGRATORS = {"rk4": _rk4, "heun": _heun, "euler": _euler}


def _substeps(geom, params, x, c, h, n, method=_rk4, compact=True, taken=False):
    """n steps of h (`h`, `n` may be traced); a substep that would leave the free
    space is not taken. Returns `(x, c, ok)` (ok: every substep's tracking was), and
    with `taken` also whether every substep was taken."""

    def body_h(_, carry):
        x, c, ok_all, in_all = carry
        x1, c1, ok = method(geom, params, x, c, h, compact)
        inside = (c1 >= 0) & jnp.all(jnp.isfinite(x1), axis=1)
        return (jnp.where(inside[:, None], x1, x), jnp.where(inside, c1, c), ok_all & ok,
                in_all & inside)

    ones = jnp.ones(c.shape, bool)
    x, c, ok, took = jax.lax.fori_loop(0, n, body_h, (x, c, ones, ones))
    return (x, c, ok, took) if taken else (x, c, ok)


#: the shortened steps safe stepping tries, as fractions of dt (then: wait this step)
SHORTEN = (4, 16, 64, 256)


def _chords_free(geom, a, ca, b, cb):
    return jax.vmap(segment_free, in_axes=(None, 0, 0, 0, 0))(geom, a, ca, b, cb)


def _step_compact(geom, params, x, c, a, ca, dt, refine, method, safe):
    """One step of dt for the still-moving rows (the compact, early-stopping path).

    After the full step, rows whose step is suspect for accuracy (a stage left the
    free space or jumped past the neighbours of the current cell: a step too long
    for a thin cell or a sharp corner) are redone with `refine` substeps (8, 64,
    512: the same time dt; cells thinner than dt/512 can still stall a
    trajectory). With `safe`, rows whose chord from the anchor `a` (the last saved
    state, in cell `ca`) to the new state leaves the free space are then redone as
    ONE step of dt/4, dt/16, dt/64, dt/256 (`SHORTEN`), the first whose chord is
    free, else they wait for this step. All levels are one `fori_loop` with a
    traced (step, count) table over one `on_subset`, so the retry code is compiled
    once and costs nothing unless some row needs it. Returns `(x1, c1, shortened)`.
    """
    x1, c1, ok = method(geom, params, x, c, dt, True)
    ones = jnp.ones(c.shape, bool)
    fr = _chords_free(geom, a, ca, x1, c1) if safe else ones
    short = tuple(SHORTEN) if safe else ()
    counts = jnp.asarray(tuple(refine) + (1,) * len(short), jnp.int32)
    div = jnp.asarray(tuple(refine) + short, x.dtype)
    accuracy = jnp.asarray((True,) * len(refine) + (False,) * len(short))

    def level(i, state):
        x1, c1, ok, fr, cut = state
        acc = accuracy[i]
        sel = (c >= 0) & jnp.where(acc, ~ok, ~fr)

        def redo(xb, cb, ab, cab, x1b, c1b, okb, frb, cutb):
            xs, cs, oks, took = _substeps(geom, params, xb, cb, dt / div[i], counts[i], method,
                                          False, taken=True)
            frs = _chords_free(geom, ab, cab, xs, cs) if safe else jnp.ones(cb.shape, bool)
            # an accuracy retry replaces the step; a short one only if it was taken
            # (stayed in the free space) and its chord is free
            take = acc | (frs & took)
            return (jnp.where(take[:, None], xs, x1b), jnp.where(take, cs, c1b),
                    jnp.where(acc, oks, okb), jnp.where(take, frs, frb), cutb | (take & ~acc))

        return on_subset(sel, redo, (x, c, a, ca, x1, c1, ok, fr, cut), (x1, c1, ok, fr, cut))

    x1, c1, _, fr, cut = jax.lax.fori_loop(0, len(refine) + len(short), level,
                                           (x1, c1, ok, fr, ~ones))
    if safe:  # no short step kept the chord free: wait for this step
        wait = (c >= 0) & ~fr
        x1, c1, cut = jnp.where(wait[:, None], x, x1), jnp.where(wait, c, c1), cut | wait
    return x1, c1, cut


#: blocks of 8 attempted substeps that the reverse-differentiable retry of one
#: suspect step may use (`_adaptive_substeps`); each block runs only if a row needs it
ATTEMPT_BLOCKS = 6


class SubstepLevels:
    """The level bookkeeping of adaptive substeps, shared by the differentiable
    rollout (`_adaptive_substeps`) and `nh.track`.

    `refine` (static) are substep counts per step, each a multiple of the one
    before: with `fine = refine[-1]`, level `i` steps `fine // refine[i]` of the
    finest substeps `dt / fine` at once. Per row, `t` counts the finest substeps
    done (the step is through at `fine`) and `lvl` is the current level."""

    def __init__(self, refine):
        self.fine = int(refine[-1])
        self.sizes = jnp.asarray([self.fine // int(r) for r in refine], jnp.int32)
        self.last = len(refine) - 1

    def length(self, dt, lvl, dtype):
        """`(n,)` substep lengths at levels `lvl`."""
        return dt * (self.sizes[lvl].astype(dtype) / self.fine)

    def after(self, t, lvl, bad):
        """One attempt: a `bad` substep is refused (the row goes one level finer)
        unless at the finest level; a taken one advances `t`, and the row goes
        back one level coarser where `t` is aligned to it. Rows already through
        do nothing. Returns `(take, t, lvl)`."""
        go = t < self.fine
        refused = go & bad & (lvl < self.last)
        take = go & ~refused
        t = jnp.where(take, t + self.sizes[lvl], t)
        up = take & (lvl > 0) & (t % self.sizes[jnp.maximum(lvl - 1, 0)] == 0)
        return take, t, jnp.where(refused, lvl + 1, jnp.where(up, lvl - 1, lvl))


def _adaptive_substeps(geom, params, x, c, dt, refine, method, blocks=ATTEMPT_BLOCKS):
    """The step of dt from `x (n, d)` redone in substeps whose length adapts row by row,
    in a fixed number of attempts (reverse-differentiable: static loop bounds).

    `refine`: the levels (`SubstepLevels`). A row attempts a substep at its level;
    a suspect one (`_explicit`'s `ok` is False: it jumped past a neighbour of its
    cell, or its stages disagree) is refused and attempted again one level finer,
    except at the finest, which is taken unless it leaves the free space; after a
    taken substep the row goes back one level coarser where its time is aligned
    to it.
    So a thin cell inside the step costs about 8 substeps per level, where
    redoing the whole step at 8, 64 and 512 substeps cost 584. The attempts come
    in `blocks` blocks of 8, each behind a `lax.cond` that skips it once every row
    is through. Returns `(x, c, done)`: a row whose attempts ran out before its
    time reached dt keeps the substeps it took (`done` False), a shorter step."""
    lv = SubstepLevels(refine)

    def attempt(_, state):
        x, c, t, lvl = state
        x1, c1, ok = method(geom, params, x, c, lv.length(dt, lvl, x.dtype), False)
        take, t, lvl = lv.after(t, lvl, ~ok)
        move = take & (c1 >= 0) & jnp.all(jnp.isfinite(x1), axis=1)
        return jnp.where(move[:, None], x1, x), jnp.where(move, c1, c), t, lvl

    def block(_, state):
        return jax.lax.cond(jnp.any(state[2] < lv.fine),
                            lambda s: jax.lax.fori_loop(0, 8, attempt, s), lambda s: s, state)

    zero = jnp.zeros(c.shape, jnp.int32)
    x, c, t, _ = jax.lax.fori_loop(0, int(blocks), block, (x, c, zero, zero))
    return x, c, t >= lv.fine


def _refined_step(geom, params, x, c, dt, refine=(8, 64, 512), method=_rk4, active=None):
    """The reverse-differentiable form of `_step_compact`'s accuracy retries (the
    fixed-length scan of `stop_when_done=False`): one fixed-size pass over the
    first suspect rows (an eighth of the batch, behind a batch-level `lax.cond`)
    redoes their step in adaptive substeps (`_adaptive_substeps`). A suspect row
    that no pass took, and that left the free space, stays where it is for this
    step. Only `active` rows (default all) are retried: the caller freezes the rows
    that have arrived, and at the goal a step is suspect (the field turns around
    there and the stages cancel), so retrying them would be work thrown away."""
    # tracking is compacted (it carries no gradient, see `_track`); the retries are not
    x1, c1, ok = method(geom, params, x, c, dt, True)
    if refine:
        bad = ~ok & (c >= 0) & (True if active is None else active)
        redo = lambda xb, cb: _adaptive_substeps(geom, params, xb, cb, dt, refine, method)  # noqa: E731
        (x1, c1, ok), _ = on_subset_once(bad, redo, (x, c), (x1, c1, ok),
                                         max(4, -(-x.shape[0] // 8)))
    lost = (c1 < 0) & (c >= 0)
    return jnp.where(lost[:, None], x, x1), jnp.where(lost, c, c1)


def _shorten(geom, params, x, c, a, ca, dt, method, levels=SHORTEN):
    """The reverse-differentiable form of safe stepping's short steps: the first
    single step of dt/4, dt/16, ... (`levels`) from x whose chord from the anchor `a`
    (in cell `ca`) is free; rows where none is stay at x. A step of h moves at most h
    (|V| <= 1), so with the anchor at x (every state saved) a short enough step
    always stays in x's cell and is taken."""
    fr = jnp.asarray(levels, x.dtype)

    def level(i, state):  # a fori_loop with static bounds: a scan, differentiable
        x1, c1, done = state
        xs, cs, _ = method(geom, params, x, c, dt / fr[i], False)
        take = ~done & jnp.all(jnp.isfinite(xs), axis=1) & _chords_free(geom, a, ca, xs, cs)
        return jnp.where(take[:, None], xs, x1), jnp.where(take, cs, c1), done | take

    x1, c1, _ = jax.lax.fori_loop(0, len(levels), level, (x, c, jnp.zeros(c.shape, bool)))
    return x1, c1


def _safe_step(geom, params, x, c, a, ca, dt, refine, method, active):
    """Safe stepping on the reverse-differentiable path: `_refined_step`, then `active`
    rows whose chord from the anchor leaves the free space are shortened (`_shorten`,
    one batch-level `lax.cond`). Returns `(x1, c1, shortened)`."""
    x1, c1 = _refined_step(geom, params, x, c, dt, refine, method=method, active=active)
    bad = (c >= 0) & active & ~_chords_free(geom, a, ca, x1, c1)
    redo = lambda xb, cb, ab, cab: _shorten(geom, params, xb, cb, ab, cab, dt, method)  # noqa: E731
    x1, c1 = on_subset(bad, redo, (x, c, a, ca), (x1, c1), False)
    return x1, c1, bad


def _active_pass(n: int) -> int:
    """Rows per pass over the still-moving trajectories (static): an eighth of
    the batch, so that once most have arrived a step costs a pass or two."""
    return int(min(n, max(256, -(-n // 8))))


def _rollout_body(field, starts, dt, goal_tol, limit=None, *, steps, save_every,
                  stop_when_done, integrator="rk4", summary_only=False, refine=(8, 64, 512),
                  safe=True):
    """The rollout of one batch (not jitted here: `_rollout` jits it, the sharded
    path runs it per device under `shard_map`). `refine`: the substep counts of
    the retries of a suspect step (see `_refined_step`); `safe`: safe stepping
    (`_safe_step`), the chords walked from the last saved state. `limit`: see
    `drive` (a traced chunk count, so `steps` is only the buffer's capacity)."""
    geom = field.geometry
    params = kernel_table(geom, field.params)  # gathered once, read by every step
    method = INTEGRATORS[integrator]
    c0 = locate_points(geom, starts)
    d0 = jnp.linalg.norm(starts - geom.goal, axis=1)
    reached0 = (d0 <= goal_tol) & (c0 >= 0)
    hit0 = jnp.where(reached0, 0, -1).astype(jnp.int32)

    # the fixed-length scan stays reverse-differentiable (no while_loops inside);
    # otherwise only the still-moving rows are stepped, in passes (`on_subset`)
    compact = bool(stop_when_done)
    n = starts.shape[0]

    def advance(x, c, a, ca, active=None):
        if compact:  # only the moving rows are passed in
            return _step_compact(geom, params, x, c, a, ca, dt, refine, method, safe)
        if safe:
            return _safe_step(geom, params, x, c, a, ca, dt, refine, method, active)
        x1, c1 = _refined_step(geom, params, x, c, dt, refine, method=method, active=active)
        return x1, c1, jnp.zeros(c.shape, bool)

    def step(carry, k):
        x, c, reached, hit, (a, ca, halt, short) = carry
        # the anchor of the chord checks: the last saved state (saved before step k
        # when k is a multiple of save_every)
        new_chunk = (k % save_every) == 0
        a = jnp.where(new_chunk, x, a)
        ca = jnp.where(new_chunk, c, ca)
        if compact:
            moving = ~reached & (c >= 0) & ~halt
            x_new, c_new, cut = on_subset(moving, advance, (x, c, a, ca),
                                          (x, c, jnp.zeros(c.shape, bool)), size=_active_pass(n))
            # a trajectory outside every cell has no field: NaN, as a full step gives
            x_new = jnp.where((~reached & (c < 0))[:, None], jnp.nan, x_new)
            # a row that stayed where it was with its anchor there too will stay there
            # at every later step (the step is a function of x, c and the anchor):
            # stop stepping it (it is reported as not reached) instead of paying every
            # retry level at every step
            halt = halt | (moving & jnp.all(x_new == x, axis=1) & jnp.all(a == x, axis=1))
        else:
            x_new, c_new, cut = advance(x, c, a, ca, ~reached)
            x_new = jnp.where(reached[:, None], x, x_new)
            c_new = jnp.where(reached, c, c_new)
            cut = cut & ~reached
        now = (jnp.linalg.norm(x_new - geom.goal, axis=1) <= goal_tol) & (c_new >= 0)
        hit = jnp.where(~reached & now, k + 1, hit)
        short = short + cut.astype(jnp.int32)
        return (x_new, c_new, reached | now, hit, StepAux(a, ca, halt, short)), None

    if not compact:
        # reverse mode keeps only each step's carry and recomputes the step's
        # internals on the way back: memory O(steps * N * d), not O(steps * stages)
        step = jax.checkpoint(step)

    aux = StepAux(starts, c0, jnp.zeros(n, bool), jnp.zeros(n, jnp.int32))
    out = drive(step, (starts, c0, reached0, hit0, aux), dt, steps=steps, save_every=save_every,
                stop_when_done=stop_when_done, summary_only=summary_only, limit=limit)
    return out if safe else dataclasses.replace(out, shortened=None)


def drive(step, carry0, dt, *, steps, save_every, stop_when_done, summary_only, limit=None):
    """The time loop of a rollout, shared by polygonal and CAD fields.

    `step(carry, k) -> (carry, None)` advances `carry = (x, c, reached, hit, aux)` by
    one integration step (k the step index); `aux` is the step's own state: when
    it is a `StepAux` its `shortened` counts each trajectory's shortened steps
    (`Rollout.shortened`) and its `halted` rows count as done (`Rollout.halted`).
    Every `save_every`-th state is kept (or only the last, `summary_only`); with
    `stop_when_done` a `while_loop` ends once every trajectory has reached the goal
    or left the free space (later rows repeat the last state), otherwise
    fixed-length scans (reverse-differentiable).

    `limit` (with `stop_when_done`; traced): integrate at most `limit` chunks of
    `save_every` steps, `steps // save_every` being then only the capacity of the
    saved-state buffer, so one compiled program serves every step count up to it
    (see `step_plan`); rows past `limit` repeat the last state."""
    starts, c0 = carry0[0], carry0[1]

    def chunk(carry, k0):
        carry, _ = jax.lax.scan(step, carry, k0 + jnp.arange(save_every, dtype=jnp.int32))
        return carry, (carry[0], carry[1])

    def done(carry):
        over = carry[2] | (carry[1] < 0)
        if isinstance(carry[4], StepAux):
            over = over | carry[4].halted
        return jnp.all(over)

    n_saved = steps // save_every
    # with summary_only there is no buffer: `limit` alone bounds the loop
    stop = n_saved if limit is None else limit if summary_only else jnp.minimum(limit, n_saved)
    if summary_only:
        # no stored path: the carry alone, so memory is O(N) whatever `steps` is
        if not stop_when_done:
            carry, _ = jax.lax.scan(step, carry0, jnp.arange(steps, dtype=jnp.int32))
        else:
            def more(state):
                k, carry = state
                return (k < stop) & ~done(carry)

            def body(state):
                k, carry = state
                return k + 1, chunk(carry, k * save_every)[0]

            _, carry = jax.lax.while_loop(more, body, (jnp.int32(0), carry0))
        positions = jnp.stack([starts, carry[0]], axis=1)
        cells = jnp.stack([c0, carry[1]], axis=1)
        return _result(positions, cells, carry, dt)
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
            return (k < stop) & ~done(carry)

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
    return _result(positions, cells, carry, dt)


def _capacity(n: int) -> int:
    """The saved-state buffer for `n` chunks: the least of 2^e and 3 * 2^(e-2) that
    holds them (at most 1.5 x, usually less), so nearby step counts share one
    compiled program."""
    if n <= 3:
        return n
    e = (n - 1).bit_length()
    three = 3 << (e - 2)
    return three if three >= n else 1 << e


def step_plan(steps: int, save_every: int, stop_when_done: bool, summary_only: bool):
    """`(static steps, traced chunk limit or None)` for `drive`: a rollout that stops
    when done runs in a `while_loop`, so its step count need not be static; only
    its saved-state buffer's size is, bucketed by `_capacity` (none at all with
    `summary_only`). Fixed-length scans (reverse mode) keep `steps` static."""
    if not stop_when_done:
        return steps, None
    n = steps // save_every
    cap = 1 if summary_only else _capacity(n)
    return cap * save_every, jnp.asarray(n, jnp.int32)


def kept_states(steps: int, save_every: int, summary_only: bool = False) -> int:
    """How many saved states a rollout of `steps` returns (the start included)."""
    return 2 if summary_only else steps // save_every + 1


def trim(r, steps: int, save_every: int, summary_only: bool):
    """The first `kept_states` saved states of a rollout run with a bucketed buffer
    (`step_plan`): what the user asked for."""
    keep = kept_states(steps, save_every, summary_only)
    if r.positions.shape[1] == keep:
        return r
    return dataclasses.replace(r, positions=r.positions[:, :keep], cells=r.cells[:, :keep])


def run_batch(jitted, body, mesh, field, batch, scalars, static: dict, steps: int):
    """One batch of a rollout (polygonal or CAD): `jitted(field, batch, dt, goal_tol,
    limit, **static)` on one device, or `body` split over `mesh`; the result cut to
    the `steps` asked for (`trim`). `scalars = (dt, goal_tol, limit)`, from `step_plan`."""
    if mesh is None:
        r = jitted(field, batch, *scalars, **static)
    else:
        from ._shard import sharded_call

        extra = scalars if scalars[2] is not None else scalars[:2]
        r = sharded_call(body, mesh, field, (batch,), extra, out_specs=_rollout_specs,
                         static=tuple(sorted(static.items())))
    return trim(r, steps, static["save_every"], static["summary_only"])


def _result(positions, cells, carry, dt):
    aux = carry[4]
    short, halted = (aux.shortened, aux.halted) if isinstance(aux, StepAux) else (None, None)
    return Rollout(positions, cells, carry[2], carry[3], jnp.asarray(dt, positions.dtype), short,
                   halted=halted)


_STATIC = ("steps", "save_every", "stop_when_done", "integrator", "summary_only", "safe",
           "refine")
_rollout = jax.jit(_rollout_body, static_argnames=_STATIC)


def _rollout_specs(spec):
    """shard_map output specs of a Rollout: everything split but the scalar dt."""
    return Rollout(spec, spec, spec, spec, P(), spec, halted=spec)


def _concat(parts, n):
    """Rollouts of consecutive chunks as one Rollout of the first n trajectories."""
    cat = lambda *a: (a[0] if len(a) == 1 else jnp.concatenate(a, axis=0))[:n]  # noqa: E731
    return Rollout(
        cat(*[r.positions for r in parts]),
        cat(*[r.cells for r in parts]),
        cat(*[r.reached for r in parts]),
        cat(*[r.steps_to_goal for r in parts]),
        parts[0].dt,
        None if parts[0].shortened is None else cat(*[r.shortened for r in parts]),
        halted=None if parts[0].halted is None else cat(*[r.halted for r in parts]),
    )


def rollout(
    field: Field,
    starts,
    dt: float = 0.02,
    steps: int = 2000,
    *,
    goal_tol: float | None = None,
    save_every: int = 1,
    stop_when_done: bool = True,
    integrator: str = "rk4",
    summary_only: bool = False,
    chunk_size: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    mesh=None,
    safe: bool = True,
) -> Rollout:
    """Integrate dx/dt = V(x) from each of `starts (N, d)` for `steps` steps of `dt`.

    A trajectory counts as reached once it is within `goal_tol` (default: a quarter
    of the field's goal radius) of the goal, and is frozen there. `save_every`
    keeps every k-th state only (`steps` must be a multiple of it). With
    `stop_when_done` (default) integration ends once every trajectory has reached
    the goal (or left the free space) and the remaining rows repeat the final
    state; pass False for a fixed-length `lax.scan` (reverse-mode differentiable).
    Jitted; with `stop_when_done` the step count is a traced value (the saved
    states' buffer is bucketed to at most 1.5 x), so a new `steps` rarely
    compiles anew; a new `save_every`, or `steps` with `stop_when_done=False`, does.

    Options for large batches:

    * `integrator`: "rk4" (default, 4th order), "heun" (2nd order, 2 field
      evaluations a step) or "euler" (1st order, 1 evaluation). All are fixed-step
      with the same cell tracking and substeps for steps that jump a thin cell.
    * `summary_only`: keep no path: `positions`/`cells` are `(N, 2, d)`/`(N, 2)`
      (start and final state), with `reached` and `steps_to_goal` as usual. Memory
      is then O(N) whatever `steps` is; with `stop_when_done`, the final state is
      the state after the last integrated chunk of `save_every` steps.
    * `chunk_size`: integrate the trajectories `chunk_size` at a time (the last
      chunk padded, so one compilation serves all), which bounds the working
      memory; results are identical to one batch. Each chunk stops on its own once
      its trajectories are done.
    * `progress`: called as `progress(done, total)` after each chunk (host side).
    * `mesh`: split the starts over the devices of a `jax.sharding.Mesh` (field
      replicated); starts already split over several devices use their own mesh.
      Results are identical to the single-device run (see `docs/scale.md`).

    Safe stepping (`safe=True`, the default): the straight chord from the last
    saved state to each new state is walked through the cell complex, and a step
    whose chord would leave the free space (cutting an obstacle corner, say) is
    replaced by the first of dt/4, dt/16, dt/64, dt/256 whose chord stays in it,
    or, failing those, the trajectory waits for this step. So every saved state
    *and every straight segment between consecutive saved states* lies in the
    free space (exact in any dimension). A shortened step advances less than dt
    in time: `Rollout.shortened` counts them per trajectory (the saved states are
    then not evenly spaced in time; `steps_to_goal * dt` over-counts the time).
    `safe=False` gives plain fixed steps (the chord between saved states may then
    cut a corner the integral curve goes around).
    """
    from ._field.evaluate import _foreign, _mesh_for, _points, pad_batch

    if _foreign(field):
        return field._jf_rollout(starts, dt, steps, goal_tol=goal_tol, save_every=save_every,
                                 stop_when_done=stop_when_done, integrator=integrator,
                                 summary_only=summary_only, chunk_size=chunk_size,
                                 progress=progress, mesh=mesh, safe=safe)
    if steps < 0 or save_every < 1 or steps % save_every:
        raise ValueError(
            f"steps ({steps}) must be >= 0 and a multiple of save_every ({save_every}) >= 1"
        )
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {tuple(INTEGRATORS)}, got {integrator!r}")
    if chunk_size is not None and chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    x, lead = _points(field, starts)
    if len(lead) != 1:
        raise ValueError(f"starts must have shape (N, {field.dim}), got {tuple(jnp.shape(starts))}")
    if goal_tol is None:
        goal_tol = 0.25 * field.geometry.goal_radius
    dtype = field.dtype
    dt_a, tol_a = jnp.asarray(dt, dtype), jnp.asarray(goal_tol, dtype)
    cap, limit = step_plan(steps, save_every, bool(stop_when_done), bool(summary_only))
    static = dict(steps=cap, save_every=save_every, stop_when_done=bool(stop_when_done),
                  integrator=integrator, summary_only=bool(summary_only), safe=bool(safe))
    m = _mesh_for(mesh, x)

    # compiled code shared by every map of the same shapes, and for small work by the
    # maps of similar shapes used before in this process (padded, `in_process`)
    arrays = (in_process(field, x.shape[0] * max(int(steps), 1)) if m is None else field).arrays()

    def run(batch):
        return run_batch(_rollout, _rollout_body, m, arrays, batch, (dt_a, tol_a, limit), static,
                         steps)

    n = x.shape[0]
    if chunk_size is None or chunk_size >= n:
        # NaN rows up to a bucketed batch (located nowhere: they never move)
        out = run(x) if m is not None else _concat([run(pad_batch(x, jnp.nan))], n)
        if progress is not None:
            jax.block_until_ready(out.reached)
            progress(n, n)
        return to_user_frame(field, out)
    parts = []
    for lo in range(0, n, chunk_size):
        batch = x[lo:lo + chunk_size]
        if batch.shape[0] < chunk_size:  # pad the last chunk: one compilation for all
            pad = chunk_size - batch.shape[0]
            batch = jnp.concatenate([batch, jnp.full((pad, x.shape[1]), jnp.nan, x.dtype)])
        r = run(batch)
        parts.append(r)
        if progress is not None:
            jax.block_until_ready(r.reached)
            progress(min(n, lo + chunk_size), n)
    return to_user_frame(field, _concat(parts, n))


def to_user_frame(field, r):
    """A rollout of the field's frame in the user's coordinates: unchanged for a
    field without an origin, else positions as float64 NumPy `local + origin`
    (float32 cannot hold them there) and `Rollout.origin` set. Positions split over
    several processes are gathered for that (every process receives them all)."""
    origin = field.info.origin
    if origin is None:
        return r
    from ._shard import to_host

    pos = to_host(r.positions).astype(np.float64) + origin
    return dataclasses.replace(r, positions=pos, origin=np.asarray(origin, np.float64))
