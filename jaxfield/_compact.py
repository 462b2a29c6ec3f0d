"""Run an expensive per-row branch only on the rows that need it, under jit.

Shapes are static under `jax.jit`, so "the few rows that need it" are gathered
into passes of a fixed size with `jnp.nonzero(..., size=...)` inside a
`while_loop` that runs no pass when no row is selected. Used by point location
(overflow candidates) and by rollouts (grid fallback, substeps, the step
itself once most trajectories are done).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["on_subset", "on_subset_once", "subset_size", "row_map", "ROW_BLOCK"]

#: rows per block of `row_map` (measured on a 2-core CPU: 256-512 is the sweet spot)
ROW_BLOCK = 512


def row_map(fn, *rows, block=None, batched=False):
    """`jax.vmap(fn)(*rows)` evaluated in blocks of `block` rows (`lax.map`);
    with `batched`, `fn` takes and returns whole blocks of rows itself.

    A vmapped per-point kernel compiles on CPU into a chain of loop fusions, each
    writing an intermediate array of the batch's length (argmin, products and
    sums do not fuse with their producers): for 10^6 points that is memory
    traffic, not arithmetic. Blocks of a few hundred rows keep every intermediate
    in cache, which makes the evaluation kernel ~1.4x faster and the gather floor
    ~3x faster (`experiments/bench_evaluate.py`). Results equal the plain vmap to
    rounding (fused multiply-adds may differ). Batches of at most `2 * block`
    rows are plain vmaps; otherwise the last block is padded by repeating the
    last row. Differentiable (a `lax.map` is a scan).
    """
    b = ROW_BLOCK if block is None else int(block)
    n = rows[0].shape[0]
    fn = fn if batched else jax.vmap(fn)
    if n <= 2 * b:
        return fn(*rows)
    m = -(-n // b) * b
    idx = jnp.minimum(jnp.arange(m), n - 1)
    blocks = tuple((r if m == n else r[idx]).reshape((m // b, b) + r.shape[1:]) for r in rows)
    out = jax.lax.map(lambda a: fn(*a), blocks)
    return jax.tree_util.tree_map(lambda o: o.reshape((m,) + o.shape[2:])[:n], out)


def subset_size(n: int) -> int:
    """Rows per pass of `on_subset`: a small fraction of the batch (static)."""
    return int(max(1, min(n, max(32, n // 32))))


def on_subset(mask, fn, inputs, outputs, compact=True, size=None):
    """`outputs` with the rows where `mask` holds replaced by `fn(*inputs[rows])`.

    With `compact`, the selected rows are gathered into passes of a fixed size
    (`size`, default `subset_size`) in a `while_loop` that runs no pass when no
    row is selected, so an expensive branch (global location, substeps, the step
    itself once most trajectories are done) costs in proportion to the rows that
    need it, not to the batch. Row results do not depend on the other rows.
    Without `compact` (the reverse-differentiable path), or when one pass would
    hold the whole batch, `fn` runs on the whole batch behind a batch-level
    `lax.cond`."""
    n = mask.shape[0]
    size = subset_size(n) if size is None else int(min(n, size))
    if not compact or size >= n:
        # one pass over every row behind a batch-level cond. Also when a pass would
        # hold the whole batch anyway: then gathering rows buys nothing, and for a
        # batch of ONE row the gather is provably the identity, so XLA hoists `fn`
        # out of the while_loop as loop-invariant and runs it even when no row is
        # selected (a one-start rollout ran ~150x slower than a two-start one)
        def full(outs):
            got = fn(*inputs)
            sel = lambda o: mask.reshape(mask.shape + (1,) * (o.ndim - 1))  # noqa: E731
            return tuple(jnp.where(sel(o), g, o) for o, g in zip(outs, got))

        return jax.lax.cond(jnp.any(mask), full, lambda o: o, tuple(outputs))

    def more(state):
        return jnp.any(state[0])

    def body(state):
        todo, outs = state
        (idx,) = jnp.nonzero(todo, size=size, fill_value=0)
        real = jnp.arange(size) < jnp.sum(todo)
        got = fn(*[a[idx] for a in inputs])
        idx = jnp.where(real, idx, n)  # out of range: dropped by the scatters
        outs = tuple(o.at[idx].set(g, mode="drop") for o, g in zip(outs, got))
        return todo.at[idx].set(False, mode="drop"), outs

    return jax.lax.while_loop(more, body, (mask, tuple(outputs)))[1]


def on_subset_once(mask, fn, inputs, outputs, size: int):
    """Like `on_subset`, but reverse-differentiable: ONE pass over the first `size`
    selected rows (gather, `fn`, scatter) behind a batch-level `lax.cond`, so it
    costs nothing when no row is selected and `size` rows when some are.
    Returns `(outputs, done)`: selected rows beyond the first `size` keep their
    `outputs` and have `done (N,)` False."""
    n = mask.shape[0]
    size = int(max(1, min(n, size)))

    def run(outs):
        (idx,) = jnp.nonzero(mask, size=size, fill_value=0)
        real = jnp.arange(size) < jnp.sum(mask)
        got = fn(*[a[idx] for a in inputs])
        idx = jnp.where(real, idx, n)  # out of range: dropped by the scatters
        done = jnp.zeros(n, bool).at[idx].set(True, mode="drop")
        return tuple(o.at[idx].set(g, mode="drop") for o, g in zip(outs, got)), done

    def skip(outs):
        return outs, jnp.zeros(n, bool)

    return jax.lax.cond(jnp.any(mask), run, skip, tuple(outputs))
