"""Gradient-based tuning of the field's parameters with the guarantee kept.

The field is a smooth function of its attractors and face vectors, and
`rollout(..., stop_when_done=False)` is a reverse-differentiable `lax.scan`, so
path quality can be optimised with optax. Tuning must never leave the set of
fields that carry the convergence guarantee, so it does not move the field's
parameters directly: it moves an **unconstrained** pytree `z` that a smooth map
sends onto admissible parameters only.

The map (`Parameterization.constrain`) is a *gauge map* onto the interior of a
convex set K with a centre c0 strictly inside it:

    q(z) = c0 + w (1 - mu) tanh(g(w)) / g(w),   w = scale * z,

where `g(w) = min{t > 0 : c0 + w / t in K}` is the gauge (Minkowski functional)
of K - c0. Then `g(q - c0) = (1 - mu) tanh(g(w)) < 1`: every z lands strictly
inside K, and every interior point is reached (the map is a bijection of R^d
onto the open set {g < 1 - mu}). Both sets are convex, in any dimension:

* **attractors** (cell fields `unit(p - x)`, Proposition 2): K is the polytope
  `n_e . p >= o_e` (on or beyond the exit face), `n_j . p <= o_j` for every other
  face (inside their half-spaces), `n_e . p <= o_e + depth * diameter` (a bounded
  depth beyond the exit face). The gauge of a polytope `A w <= s` is
  `max_k A_k w / s_k`. The centre is the exit face's centroid moved a little
  beyond the exit face, so z = 0 is (almost) the default field;
* **face vectors** (Definition 3 in every cell that uses the slot, and the
  goal-cell cone): the unit directions u with `a_k . u >= m_k > 0` are exactly
  the directions of K' = {V : a_k . V >= m_k, |V| <= 1} (a direction of K' has
  `a . V/|V| >= m/|V| >= m`), and K' is convex: half-spaces and a ball. The face
  vector is `unit(q(z))`. The centre is 0.75 times the perpendicular vector
  (`m_k <= a_k . v0 / 2` leaves it strictly inside).

Goal and unreachable cells keep their attractors, cells with a constant cell
field keep it, and a cell whose polytope is degenerate keeps its attractor.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from dataclasses import dataclass, field as dc_field
from typing import Any, Callable

import numpy as np
import jax
import jax.numpy as jnp

from ._errors import StartError
from ._field.evaluate import _points
from ._field.pack import pad_rows, shift
from .losses import resolve as resolve_loss
from ._field.params import slot_constraints
from ._field.types import CELL_INTERMEDIATE, Field, FieldParams

__all__ = ["Parameterization", "Unconstrained", "parameterize", "make_step", "TuneStep", "tune",
           "TuneHistory"]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Unconstrained:
    """The unconstrained parameters tuning moves (any real values are admissible).

    Attributes:
        attractor: `(C, d)` one row per cell (dimensionless: cell diameters).
        face_vectors: `(S, d)` one row per face slot.
    """

    attractor: jax.Array
    face_vectors: jax.Array


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Parameterization:
    """The admissible sets of a field's parameters and the maps onto them (a pytree
    of fixed arrays: built once on the host by `parameterize`).

    Attributes:
        att_center: `(C, d)` centre c0 of each cell's attractor polytope.
        att_A: `(C, K, d)` constraint rows `A w <= s` relative to the centre.
        att_s: `(C, K)` slacks `s > 0` at the centre; padded rows are +inf.
        att_scale: `(C,)` cell diameters (z is in diameters).
        att_free: `(C,)` bool: tuned (False: goal, unreachable or degenerate cells
            keep `att_fixed`).
        att_fixed: `(C, d)` attractors of the cells that are not tuned.
        face_center: `(S, d)` centre of each slot's set K' (0.75 x perpendicular).
        face_A: `(S, K, d)` unit constraint normals `a . V >= m`.
        face_sigma: `(S, K)` slacks `a . c0 - m > 0`; padded rows are +inf.
        shrink: `()` the gap mu kept from the boundary (gauge <= 1 - mu).
    """

    att_center: jax.Array
    att_A: jax.Array
    att_s: jax.Array
    att_scale: jax.Array
    att_free: jax.Array
    att_fixed: jax.Array
    face_center: jax.Array
    face_A: jax.Array
    face_sigma: jax.Array
    shrink: jax.Array

    # -- the maps -------------------------------------------------------------
    def constrain(self, z: Unconstrained) -> FieldParams:
        """Admissible `FieldParams` for any unconstrained `z` (jit/grad friendly)."""
        w = z.attractor * self.att_scale[:, None]
        g = _polytope_gauge(self.att_A, self.att_s, w)
        p = self.att_center + w * _squash(g, self.shrink)[:, None]
        att = jnp.where(self.att_free[:, None], p, self.att_fixed)
        wf = z.face_vectors
        gf = self._face_gauge(wf)
        v = self.face_center + wf * _squash(gf, self.shrink)[:, None]
        return FieldParams(attractor=att, face_vectors=_unit(v))

    def unconstrain(self, params: FieldParams, clip: float = 0.9) -> Unconstrained:
        """An unconstrained z whose image is `params` (each point pulled along its ray
        from the centre to at most `clip` of the way to the boundary, so the start of
        a tuning run is not where tanh saturates). Face vectors are matched in
        direction: the admissible vector of K' on the ray from the centre towards
        the given direction's point 0.95 u."""
        w = params.attractor - self.att_center
        za = _unsquash(w, _polytope_gauge(self.att_A, self.att_s, w), self.shrink, clip)
        za = za / self.att_scale[:, None]
        za = jnp.where(self.att_free[:, None], za, 0.0)
        wf = 0.95 * _unit(params.face_vectors) - self.face_center
        zf = _unsquash(wf, self._face_gauge(wf), self.shrink, clip)
        return Unconstrained(attractor=za, face_vectors=zf)

    def _face_gauge(self, w):
        return jnp.maximum(_ball_gauge(self.face_center, w),
                           _halfspace_gauge(self.face_A, self.face_sigma, w))

    def field(self, field: Field, z: Unconstrained) -> Field:
        """`field` with the parameters `constrain(z)`."""
        return dataclasses.replace(field, params=self.constrain(z))

    def zeros(self) -> Unconstrained:
        """z = 0: the centres (attractors just beyond the exit-face centroids, the
        perpendicular face vectors): the default field up to a small shift."""
        return Unconstrained(jnp.zeros_like(self.att_center), jnp.zeros_like(self.face_center))


def _unit(v):
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = n2 > 0
    return jnp.where(ok, v * jax.lax.rsqrt(jnp.where(ok, n2, 1.0)), 0.0)


def _squash(g, shrink):
    """(1 - mu) tanh(g) / g, smooth at g = 0 (value 1 - mu)."""
    small = g < 1e-4
    gs = jnp.where(small, 1.0, g)
    return (1 - shrink) * jnp.where(small, 1 - g * g / 3, jnp.tanh(gs) / gs)


def _unsquash(w, g, shrink, clip):
    """z with constrain-image c0 + w' on the ray of w, gauge(w') = min(g, clip (1-mu))."""
    target = jnp.minimum(g, clip * (1 - shrink))
    ok = g > 1e-12
    gz = jnp.arctanh(target / (1 - shrink))
    return jnp.where(ok[..., None], w * (gz / jnp.where(ok, g, 1.0))[..., None], 0.0)


def _polytope_gauge(A, s, w):
    """max_k A_k . w / s_k over rows with finite slack (>= 0 for a bounded polytope)."""
    r = jnp.einsum("ckd,cd->ck", A, w) / s
    return jnp.maximum(jnp.max(r, axis=-1), 0.0)


def _halfspace_gauge(A, sigma, w):
    """Gauge of {c0 + w : a_k . (c0 + w) >= m_k}: max_k (-a_k . w) / sigma_k."""
    r = -jnp.einsum("skd,sd->sk", A, w) / sigma
    return jnp.maximum(jnp.max(r, axis=-1), 0.0)


def _ball_gauge(c0, w):
    """Gauge of the unit ball seen from c0 (|c0| < 1): t with |c0 + w / t| = 1."""
    rho2 = jnp.sum(c0 * c0, axis=-1)
    cw = jnp.sum(c0 * w, axis=-1)
    disc = cw * cw + jnp.sum(w * w, axis=-1) * (1 - rho2)
    ok = disc > 0
    root = jnp.where(ok, jnp.sqrt(jnp.where(ok, disc, 1.0)), 0.0)
    return (cw + root) / (1 - rho2)


def parameterize(field: Field, *, depth: float = 2.0, margin: float = 0.05,
                 shrink: float = 0.01) -> Parameterization:
    """The admissible sets of `field`'s cells and face slots (host side, not jitted).

    `depth`: how far beyond its exit face an attractor may go, in cell diameters.
    `margin`: the cosine margin every face vector keeps on each of its Definition 3
    constraints (capped at half the perpendicular vector's own margin).
    `shrink`: the gap mu from the boundary of each set.
    """
    cx, plan = field.info.complex, field.info.plan
    if cx is None or plan is None:
        raise ValueError("tuning needs the field's complex and plan (field.info); "
                         "build the field with jaxfield.build_field")
    if not 0 < margin < 1 or not depth > 0 or not 0 <= shrink < 1:
        raise ValueError(f"need 0 < margin < 1, depth > 0, 0 <= shrink < 1; got margin={margin}, "
                         f"depth={depth}, shrink={shrink}")
    C, d = cx.n_cells, cx.dim
    F = max(len(o) for o in cx.offsets)
    K = F + 1
    A = np.zeros((C, K, d))
    s = np.full((C, K), np.inf)
    center = np.zeros((C, d))
    scale = np.ones(C)
    free = np.zeros(C, bool)
    kind = np.asarray(field.geometry.cell_kind)[:C]  # the real cells (rows are padded)
    for c in np.flatnonzero((plan.exit_face >= 0) & (kind == CELL_INTERMEDIATE)):
        e = int(plan.exit_face[c])
        n, o = np.asarray(cx.normals[c], np.float64), np.asarray(cx.offsets[c], np.float64)
        v = np.asarray(cx.vertices[c], np.float64)
        diam = float(np.max(np.linalg.norm(v[:, None] - v[None], axis=-1))) or 1.0
        ce = np.asarray(cx.face_centroid(c, e), np.float64)
        others = [j for j in range(len(o)) if j != e]
        dots = n[others] @ n[e]
        room = (o[others] - n[others] @ ce) / np.where(dots > 1e-12, dots, 1.0)
        room = np.where(dots > 1e-12, room, np.inf)
        t0 = 0.05 * min(depth * diam, float(room.min(initial=np.inf)))
        c0 = ce + t0 * n[e]
        rows = np.concatenate([-n[e][None], n[e][None], n[others]])
        rhs = np.concatenate([[-o[e]], [o[e] + depth * diam], o[others]])
        slack = rhs - rows @ c0
        if not np.all(slack > 1e-9 * diam):
            continue  # degenerate: keep the default attractor
        A[c, : len(rows)] = rows
        s[c, : len(rows)] = slack
        center[c], scale[c], free[c] = c0, diam, True
    center = shift(center, field.info.origin)  # the field's frame (the rows are relative)
    fA, amask, v0, _, _ = slot_constraints(cx, plan)
    av0 = np.einsum("skd,sd->sk", fA, v0)
    if np.any(amask & (av0 <= 0)):
        bad = np.argwhere(amask & (av0 <= 0))[0]
        raise ValueError(f"face slot {bad[0]}: the perpendicular vector is not admissible "
                         f"(constraint {bad[1]}); the complex or plan is inconsistent")
    m = np.minimum(margin, 0.5 * av0)
    fc = 0.75 * v0
    sigma = np.where(amask, np.einsum("skd,sd->sk", fA, fc) - m, np.inf)
    # the packed arrays' bucketed rows (see `_field.pack.bucket`): padded cells are not
    # tuned, padded slots have no constraint and the centre 0 (their vector stays 0)
    Cp, Sp = field.geometry.n_cells, field.params.face_vectors.shape[0]
    A, s, center = pad_rows(A, Cp, 0.0), pad_rows(s, Cp, np.inf), pad_rows(center, Cp, 0.0)
    scale, free = pad_rows(scale, Cp, 1.0), pad_rows(free, Cp, False)
    fA, fc, sigma = pad_rows(fA, Sp, 0.0), pad_rows(fc, Sp, 0.0), pad_rows(sigma, Sp, np.inf)
    dtype = field.dtype
    j = lambda a, t=dtype: jnp.asarray(a, t)  # noqa: E731
    return Parameterization(
        att_center=j(center), att_A=j(A), att_s=j(s), att_scale=j(scale),
        att_free=jnp.asarray(free), att_fixed=j(np.asarray(field.params.attractor, np.float64)),
        face_center=j(fc), face_A=j(fA), face_sigma=j(sigma), shrink=j(shrink),
    )


# -- the tuning loop -------------------------------------------------------------


def default_horizon(field: Field, dt: float | None = None, horizon: int | None = None):
    """(dt, horizon) for tuning rollouts: with `horizon` steps (default 400) of `dt`
    (default: so that 1.5 times the longest planned path fits), the slowest start
    still reaches the goal."""
    horizon = 400 if horizon is None else int(horizon)
    if horizon < 2:
        raise ValueError(f"horizon must be >= 2 integration steps, got {horizon}")
    if dt is None:
        plan, cx = field.info.plan, field.info.complex
        cell = max(float(np.linalg.norm(np.ptp(v, axis=0))) for v in cx.vertices)
        cost = float(np.max(plan.cost[plan.reachable]))
        # "dijkstra" and "geodesic" costs are lengths, "bfs" counts cells (a geodesic
        # length read as a cell count made dt 3x too long on bench_tune's map,
        # whose largest cell is 3.2 across: 56 % of the training steps were suspect)
        length = (cost if plan.method in ("dijkstra", "geodesic") else (cost + 1) * cell) + cell
        dt = 1.5 * length / horizon
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    return float(dt), horizon


@dataclass(frozen=True)
class TuneStep:
    """What `make_step` returns.

    Attributes:
        step: jitted `step(z, opt_state, starts) -> (z, opt_state, loss)`: one
            optimiser update of the unconstrained parameters on a batch of starts;
            `loss` is the value before the update.
        loss: jitted `loss(z, starts) -> scalar` (no update).
        parameterization: the `Parameterization` (`.constrain(z)` gives FieldParams).
        z0: the initial unconstrained parameters (the field's own, pulled inside).
        optimizer: the optax optimiser.
        dt, horizon: the rollout used inside the loss.
        step_with_stats: `step` that also returns the number of non-finite
            gradient entries it dropped (set to 0 before the update).
    """

    step: Callable
    loss: Callable
    parameterization: Parameterization
    z0: Unconstrained
    optimizer: Any
    field0: Field
    dt: float
    horizon: int
    step_with_stats: Callable | None = None
    #: `step_with_stats` / `loss` on starts already in the field's frame (what `tune` uses)
    local_step: Callable | None = dc_field(default=None, repr=False)
    local_loss: Callable | None = dc_field(default=None, repr=False)

    def init(self):
        """(z0, opt_state) to start a loop from."""
        return self.z0, self.optimizer.init(self.z0)

    def field(self, z: Unconstrained) -> Field:
        """The (admissible) field of the unconstrained parameters z."""
        return self.parameterization.field(self.field0, z)


def _loss_of(field, par, dt, tol, z, starts, *, fn, horizon, integrator):
    from ._rollout import _rollout_body

    f = par.field(field, z)
    # a step that jumps a thin cell is redone in adaptive substeps (down to dt/512,
    # `_rollout._adaptive_substeps`). With one level of 8 substeps only, 29 % of
    # the 256 starts of experiments/bench_tune.py stayed stuck in cells thinner
    # than dt/8 and the loss trained on them; the adaptive retry reaches 100 %
    # and its gradient costs less than that single level did (1.2 s against 1.7 s)
    # plain stepping (safe=False): the loss sees the integral curve; safe stepping's
    # shortened steps are for what users receive, and would cost a batch-wide
    # retry pass in this uncompacted, differentiated scan
    r = _rollout_body(f, starts, dt, tol, steps=horizon, save_every=1, stop_when_done=False,
                      integrator=integrator, safe=False)
    return fn(r, f)


_LOSS_STATIC = ("fn", "horizon", "integrator")
_loss_jit = jax.jit(_loss_of, static_argnames=_LOSS_STATIC)


@functools.partial(jax.jit, static_argnames=_LOSS_STATIC + ("optimizer",))
def _step(field, par, dt, tol, z, opt_state, starts, *, optimizer, fn, horizon, integrator):
    """One update (module level and jitted with the loss, optimiser, horizon and
    integrator static: every field of the same shapes reuses the compiled code)."""
    import optax

    value, grads = jax.value_and_grad(_loss_of, argnums=4)(
        field, par, dt, tol, z, starts, fn=fn, horizon=horizon, integrator=integrator)
    # a non-finite gradient entry (a float32 overflow somewhere in a long reverse
    # pass) is dropped rather than allowed to turn the parameters into NaN: any
    # finite z maps to an admissible field, a NaN one does not; tune() counts them
    bad = sum(jnp.sum(~jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(grads))
    grads = jax.tree_util.tree_map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grads)
    updates, opt_state = optimizer.update(grads, opt_state, z)
    return optax.apply_updates(z, updates), opt_state, value, bad


@functools.lru_cache(maxsize=None)
def _default_optimizer(learning_rate: float = 0.1):
    """optax.adam(learning_rate), one instance per rate, so that runs with the default
    optimiser share compiled code."""
    import optax

    return optax.adam(learning_rate)


def make_step(field: Field, loss="bending", optimizer=None, *, dt: float | None = None,
              horizon: int | None = None, integrator: str = "heun", goal_tol: float | None = None,
              depth: float = 2.0, margin: float = 0.05, shrink: float = 0.01,
              init: str = "field", learning_rate: float = 0.1) -> TuneStep:
    """The jitted optimisation step of `tune`, for writing your own loop.

    ```python
    ts = jf.make_step(field, loss="bending", optimizer=optax.adam(0.1))
    z, opt_state = ts.init()
    for k in range(200):
        z, opt_state, value = ts.step(z, opt_state, starts)
    tuned = ts.field(z)          # an ordinary, admissible Field
    ```

    `loss`: a name from `jaxfield.losses`, a dict `{name: weight}`, or a callable
    of a `Rollout` (or of a Rollout and the field). The rollout inside the loss
    is `rollout(field, starts, dt, horizon, stop_when_done=False)` (a
    rematerialised `lax.scan`: memory O(horizon x N x d)), with Heun's method by
    default (2 field evaluations a step: its reverse pass costs about a fifth of
    RK4's here; the tuned field is an ordinary field, roll it out with RK4). `init`: "field" (start
    from the field's own parameters, pulled slightly inside the admissible sets)
    or "center" (z = 0). Without `optimizer`, `optax.adam(learning_rate)`.
    """
    from ._rollout import INTEGRATORS

    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {tuple(INTEGRATORS)}, got {integrator!r}")
    if init not in ("field", "center"):
        raise ValueError(f"init must be 'field' or 'center', got {init!r}")
    fn = resolve_loss(loss)
    optimizer = _default_optimizer(float(learning_rate)) if optimizer is None else optimizer
    dt, horizon = default_horizon(field, dt, horizon)
    par = parameterize(field, depth=depth, margin=margin, shrink=shrink)
    z0 = par.unconstrain(field.params) if init == "field" else par.zeros()
    tol = 0.25 * float(field.geometry.goal_radius) if goal_tol is None else float(goal_tol)
    args = (field, par, jnp.asarray(dt, field.dtype), jnp.asarray(tol, field.dtype))
    static = dict(fn=fn, horizon=horizon, integrator=integrator)
    local_step = functools.partial(_step, *args, optimizer=optimizer, **static)
    local_loss = functools.partial(_loss_jit, *args, **static)
    if field.info.origin is None:
        with_stats, loss_fn = local_step, local_loss
    else:  # starts in the user's frame: shifted on the host in float64 first
        def with_stats(z, opt_state, starts):
            return local_step(z, opt_state, _points(field, starts)[0])

        def loss_fn(z, starts):
            return local_loss(z, _points(field, starts)[0])

    def step(z, opt_state, starts):
        return with_stats(z, opt_state, starts)[:3]

    return TuneStep(step=step, loss=loss_fn, parameterization=par, z0=z0,
                    optimizer=optimizer, field0=field, dt=dt, horizon=horizon,
                    step_with_stats=with_stats, local_step=local_step, local_loss=local_loss)


@dataclass(frozen=True)
class TuneHistory:
    """The record of a `tune` run.

    Attributes:
        loss: `(steps + 1,)` training loss before each update and after the last.
        best_step: index into `loss` of the returned parameters.
        seconds: wall time per update (the first includes compilation).
        dt, horizon: the rollout inside the loss.
        loss_name: what was optimised.
        nonfinite_gradients: `(steps,)` gradient entries that were not finite at
            each update and were dropped (0 in a healthy run).
    """

    loss: np.ndarray
    best_step: int
    seconds: np.ndarray
    dt: float
    horizon: int
    loss_name: str = ""
    nonfinite_gradients: np.ndarray = dc_field(default_factory=lambda: np.zeros(0, np.int64))
    extra: dict = dc_field(default_factory=dict)

    @property
    def wall_seconds(self) -> float:
        return float(np.sum(self.seconds))


def _check_starts(field: Field, starts):
    from ._field.evaluate import locate

    x = np.asarray(starts, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != field.dim or len(x) == 0:
        raise StartError(f"starts must have shape (N, {field.dim}) with N >= 1, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise StartError(f"starts contain NaN or infinite coordinates (row {int(np.argwhere(~np.isfinite(x))[0, 0])})")
    c = np.asarray(locate(field, x))
    kind = np.asarray(field.geometry.cell_kind)
    bad = (c < 0) | (kind[np.maximum(c, 0)] < 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        where = "outside the free space" if c[i] < 0 else "in a cell not connected to the goal"
        raise StartError(f"{int(bad.sum())} of {len(x)} starts are {where} or unreachable "
                         f"(first: start {i} {x[i].tolist()})")
    return jnp.asarray(shift(x, field.info.origin), field.dtype)


def _bar(k: int, total: int, value: float, t0: float):
    width = 30
    fill = int(round(width * k / max(1, total)))
    el = time.perf_counter() - t0
    eta = f", ~{el / k * (total - k):.0f} s left" if 0 < k < total else ""
    sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {k}/{total} steps, loss {value:.5g}, "
                     f"{el:.1f} s{eta}   ")
    sys.stderr.flush()


def tune(field: Field, starts, loss="bending", steps: int = 200, optimizer=None, key=None, *,
         batch_size: int | None = None, dt: float | None = None, horizon: int | None = None,
         integrator: str = "heun", goal_tol: float | None = None, depth: float = 2.0,
         margin: float = 0.05, shrink: float = 0.01, init: str = "field",
         learning_rate: float = 0.1, progress: bool | Callable = False,
         callback: Callable | None = None):
    """Tune the field's attractors and face vectors for path quality, keeping the
    guarantee: every iterate is an admissible field (see the module docstring).

    `starts (N, d)`: training starts (in reachable free space). `loss`: a name
    from `jaxfield.losses` ("bending", "length", "curvature", "time_to_goal",
    "clearance", "control_effort"), a dict `{name: weight}`, or a callable of a
    `Rollout`. `steps` optimiser updates of `optimizer` (default
    `optax.adam(learning_rate)`, rate 0.1), each on all starts or, with
    `batch_size`, on a random batch drawn with `key` (a `jax.random` key, default
    key 0). `dt`/`horizon`:
    the rollout inside the loss (default 400 steps long enough for the slowest
    start). `progress`: True for a progress bar on stderr, or a callable
    `progress(k, steps, loss)`. `callback(k, field_k, loss_k)` is called on the
    host with each iterate (e.g. to certify it).

    Returns `(tuned_field, history)`: the iterate of lowest training loss (with
    `batch_size`, whose losses are on different batches, the last iterate), an
    ordinary `Field` (evaluate, rollout, certify, save), and a `TuneHistory`.
    """
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    x = _check_starts(field, starts)
    if batch_size is not None and not 1 <= batch_size:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    ts = make_step(field, loss, optimizer, dt=dt, horizon=horizon, integrator=integrator,
                   goal_tol=goal_tol, depth=depth, margin=margin, shrink=shrink, init=init,
                   learning_rate=learning_rate)
    key = jax.random.PRNGKey(0) if key is None else key
    z, opt_state = ts.init()
    n = x.shape[0]
    values, secs, dropped = [], [], []
    best, best_z = np.inf, z
    t0 = time.perf_counter()
    bar = progress if callable(progress) else (None if not progress else
                                               (lambda k, tot, v: _bar(k, tot, v, t0)))

    def batch(k):
        if batch_size is None or batch_size >= n:
            return x
        return x[jax.random.choice(jax.random.fold_in(key, k), n, (batch_size,), replace=False)]

    for k in range(steps):
        t = time.perf_counter()
        z_new, opt_state, value, bad = ts.local_step(z, opt_state, batch(k))
        value = float(value)
        dropped.append(int(bad))
        secs.append(time.perf_counter() - t)
        values.append(value)
        if callback is not None:
            callback(k, ts.field(z), value)
        if np.isfinite(value) and value < best:
            best, best_z = value, z
        z = z_new
        if bar is not None:
            bar(k + 1, steps, value)
    final = float(ts.local_loss(z, batch(steps)))
    values.append(final)
    if callback is not None:
        callback(steps, ts.field(z), final)
    if (np.isfinite(final) and final <= best) or (batch_size is not None and batch_size < n):
        best, best_z = final, z
    if bar is not None and not callable(progress):
        sys.stderr.write("\n")
    name = loss if isinstance(loss, str) else ("weighted" if isinstance(loss, dict) else
                                               getattr(loss, "__name__", "custom"))
    vals = np.asarray(values)
    if batch_size is not None and batch_size < n:
        best_step = len(vals) - 1
    else:
        best_step = int(np.argmin(np.where(np.isfinite(vals), vals, np.inf)))
    tuned = ts.field(best_z)
    options = dict(tuned.info.options, tuned=dict(loss=name, steps=steps, dt=ts.dt,
                                                   horizon=ts.horizon))
    tuned = dataclasses.replace(tuned, info=dataclasses.replace(tuned.info, options=options))
    hist = TuneHistory(loss=vals, best_step=best_step, seconds=np.asarray(secs), dt=ts.dt,
                       horizon=ts.horizon, loss_name=name,
                       nonfinite_gradients=np.asarray(dropped, np.int64))
    return tuned, hist
