"""Wheeled robots following the smooth field: unicycle and car-like tracking laws.

The field `V` lives on the plane; a wheeled robot has a pose `q = (x, y, theta)`.
The heading reference is `theta_V(x) = atan2(V(x))` and the heading error
`e = wrap(theta_V(x) - theta)`. Along the robot's own motion,

    d/dt theta_V = v * g,   g = grad(theta_V) . h = (V x (J h)) / |V|^2,

with `h = (cos theta, sin theta)` and `J = dV/dx` the field's exact Jacobian (one
`jax.jvp` of the kernel, no finite differences).

**Unicycle** (`Unicycle`, inputs `(v, omega)`, `|v| <= v_max`, `|omega| <= omega_max`):

    v     = v_max * min(1, |V|) * a(e) * min(1, share * omega_max / (v_max |g|))
    omega = clip(v g + k e, -omega_max, omega_max),   k = (1 - share) omega_max / align

with `a(e) = clip((cos e - cos align) / (1 - cos align), 0, 1)`: the robot drives
only while `|e| < align` and turns in place otherwise. The guarantees:

* started aligned (`e = 0`) it stays aligned: `omega = v g = d/dt theta_V`, so the
  position follows an integral curve of `V` exactly (reparametrised by `v`);
* while driving, `|v g| <= share * omega_max` and `k |e| <= (1 - share) omega_max`,
  so `omega` is never clipped and `e' = -k e` exactly; while turning in place
  `theta_V` is constant and `|e|` decreases. Hence `|e|` never increases, and
  `int |x' - v V/|V|| dt <= int v |e| dt <= v_max * align / k = margin`:
  the motion leaves the field's integral curves by at most `margin` in total.
  Build the field on the map inflated by `radius + margin`
  (`Unicycle.inflation`); beyond a boundary face of its last cell the kernel
  returns that face's inward normal (the cell formula, extrapolated), so the
  robot is pushed back and its centre stays within `margin` of the field's
  domain, its disc off the obstacles. The tests and the experiment check the
  disc exactly with shapely.

**Car-like robot** (`CarLike`, `v >= 0`, curvature `|omega / v| <= 1 / r_min`):
`omega = v * clip(g + k_c e, -1/r_min, 1/r_min)`, `v` reduced (never to 0) when
misaligned. It follows the field only where the field's integral curves are less
curved than `1 / r_min`: [`curvature_check`][] says where they are not.

Both laws are integrated with RK4 and the cell tracking of `jaxfield.rollout`
(an adjacency walk, the bucket grid for the points the walk lost). A step after
which `|e|` grew more than the inputs at its ends make it grow (without noise the
unicycle's `|e|` cannot grow at all: the step was longer than a fast turn of the
field) is redone on those rows only, in substeps that are cut finer (dt / 8,
/ 64, / 512) only where `|e|` still grows.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import JaxfieldError, StartError
from .._field.kernel import kernel_table, vector_at
from .._compact import on_subset
from .._field.locate import locate_points
from .._field.pack import in_process
from .._rollout import Rollout, SubstepLevels, _track, kept_states, step_plan

__all__ = [
    "Unicycle",
    "CarLike",
    "TrackingError",
    "TrackRollout",
    "track",
    "replay",
    "heading_of",
    "field_curvature",
    "CurvatureCheck",
    "curvature_check",
]


class TrackingError(JaxfieldError):
    """A wheeled-robot model or tracking request is invalid (bad bound, shape, pose)."""


def _positive(name, value):
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise TrackingError(f"{name} must be finite and > 0, got {value}")
    return value


@dataclass(frozen=True)
class Unicycle:
    """Unicycle / differential drive `(x, y, theta)` with inputs `(v, omega)`.

    Args:
        v_max: speed bound (m/s), `|v| <= v_max` (the law drives forward only).
        omega_max: turn-rate bound (rad/s), `|omega| <= omega_max`.
        radius: radius of the robot's disc (m); 0 for a point robot.
        align: heading error (rad) above which the robot turns in place; in (0, pi/2].
        share: fraction of `omega_max` kept for following the field's turning;
            the rest is the feedback's, which fixes the gain `k`. In (0, 1).
    """

    v_max: float = 1.0
    omega_max: float = 4.0
    radius: float = 0.0
    align: float = math.pi / 6
    share: float = 0.5

    def __post_init__(self):
        _positive("v_max", self.v_max)
        _positive("omega_max", self.omega_max)
        r = float(self.radius)
        if not (math.isfinite(r) and r >= 0):
            raise TrackingError(f"radius must be finite and >= 0, got {self.radius}")
        if not 0 < float(self.align) <= math.pi / 2:
            raise TrackingError(f"align must be in (0, pi/2], got {self.align}")
        if not 0 < float(self.share) < 1:
            raise TrackingError(f"share must be in (0, 1), got {self.share}")

    @property
    def gain(self) -> float:
        """The heading gain `k = (1 - share) omega_max / align` (1/s)."""
        return (1 - self.share) * self.omega_max / self.align

    @property
    def margin(self) -> float:
        """Bound on `int |x' - v V/|V|| dt`: `v_max align / k` (m)."""
        return self.v_max * self.align / self.gain

    @property
    def inflation(self) -> float:
        """Inflate the map by this much before building the field: `radius + margin`."""
        return float(self.radius) + self.margin


@dataclass(frozen=True)
class CarLike:
    """Car-like robot `(x, y, theta)`, forward motion with curvature `<= 1 / r_min`.

    Args:
        r_min: minimum turning radius (m).
        v_max: speed bound (m/s).
        radius: radius of the disc that contains the car (m).
        gain: heading gain (1/m): the commanded curvature is `g + gain * e`.
        v_min: fraction of `v_max` kept when badly misaligned (a car cannot turn
            in place), in (0, 1].
    """

    r_min: float = 1.0
    v_max: float = 1.0
    radius: float = 0.0
    gain: float | None = None
    v_min: float = 0.25

    def __post_init__(self):
        _positive("r_min", self.r_min)
        _positive("v_max", self.v_max)
        r = float(self.radius)
        if not (math.isfinite(r) and r >= 0):
            raise TrackingError(f"radius must be finite and >= 0, got {self.radius}")
        if self.gain is not None:
            _positive("gain", self.gain)
        if not 0 < float(self.v_min) <= 1:
            raise TrackingError(f"v_min must be in (0, 1], got {self.v_min}")

    @property
    def k(self) -> float:
        return float(self.gain) if self.gain is not None else 2.0 / self.r_min

    @property
    def omega_max(self) -> float:
        return self.v_max / self.r_min

    @property
    def inflation(self) -> float:
        return float(self.radius)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class TrackRollout(Rollout):
    """A `Rollout` of poses: `positions (N, T+1, 3)` hold `(x, y, theta)`.

    Attributes:
        inputs: `(N, T, 2)` the applied `(v, omega)` at the first step of each saved
            interval (noise included); zeros once a trajectory has reached the goal.
        heading_error: `(N, T+1)` `wrap(theta_V - theta)` at the saved poses (NaN
            where the field is undefined, e.g. at the goal).
        halted: `(N,)` bool (inherited): without noise, a robot whose step left
            its pose exactly as it was, short of the goal; it would stay there.
    """

    inputs: jax.Array = None
    heading_error: jax.Array = None


def wrap(a):
    """The angle `a` in (-pi, pi]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def _field_and_turn(geom, params, x, c, h):
    """(V, J h) at one point: one forward-mode pass through the kernel."""
    return jax.jvp(lambda p: vector_at(geom, params, p, c), (x,), (h,))


def _controls(geom, params, model, q, c):
    """The law of `model` at one pose `q (3,)` in cell `c`: (v, omega, e, g), with
    `g` the turn of the field's heading per unit length along the robot's."""
    dt_ = q.dtype
    x, th = q[:2], q[2]
    h = jnp.stack([jnp.cos(th), jnp.sin(th)])
    V, JV = _field_and_turn(geom, params, x, c, h)
    n2 = jnp.sum(V * V)
    ok = n2 > jnp.asarray(1e-24, dt_)
    n2s = jnp.where(ok, n2, 1.0)
    g = jnp.where(ok, (V[0] * JV[1] - V[1] * JV[0]) / n2s, 0.0)
    e = jnp.where(ok, wrap(jnp.arctan2(V[1], V[0]) - th), 0.0)
    speed = jnp.minimum(1.0, jnp.sqrt(n2s)) * ok
    if isinstance(model, Unicycle):
        ca = math.cos(model.align)
        a = jnp.clip((jnp.cos(e) - ca) / (1 - ca), 0.0, 1.0) if model.align < math.pi / 2 \
            else jnp.clip(jnp.cos(e), 0.0, 1.0)
        budget = model.share * model.omega_max
        lim = jnp.minimum(1.0, budget / jnp.maximum(model.v_max * jnp.abs(g), 1e-30))
        v = model.v_max * speed * a * lim
        omega = jnp.clip(v * g + model.gain * e, -model.omega_max, model.omega_max)
    else:
        kmax = 1.0 / model.r_min
        a = model.v_min + (1 - model.v_min) * jnp.clip(jnp.cos(e), 0.0, 1.0)
        v = model.v_max * speed * a
        omega = v * jnp.clip(g + model.k * e, -kmax, kmax)
    nan = jnp.isnan(V[0])
    return (jnp.where(nan, 0.0, v), jnp.where(nan, 0.0, omega),
            jnp.where(nan | ~ok, jnp.nan, e), jnp.where(nan, 0.0, g))


def _pose_rate(q, v, omega):
    return jnp.stack([v * jnp.cos(q[..., 2]), v * jnp.sin(q[..., 2]), omega], axis=-1)


def _cells(geom, x, c):
    """Cells of `x (N, 2)` from `c (N,)`; a point outside every cell keeps its cell
    (the kernel then extrapolates that cell's formula: beyond a boundary face the
    field is the face's inward normal)."""
    found, _ = _track(geom, x, c, False)
    return jnp.where(found >= 0, found, c)


def _rates(geom, params, model, q, c, noise):
    """The closed loop at poses `q (N, 3)`: (pose rate, inputs (N, 2), e, growth,
    slack). `noise (N, 2)` is added to the inputs, which are then clipped to the
    model's bounds; `growth` is the rate at which `|e|` grows under those inputs,
    `max(0, sign(e) (v g - omega))`: 0 for the noise-free unicycle (whose law
    makes `e' = -k e`), positive under noise or where a car cannot turn as fast
    as the field. `slack` is how much `e` is uncertain by rounding alone: in
    float32, 16 ulps of the heading, and 2 ulps of the position times the
    field's turn rate `|g|` (near a vertex where the field turns ~400 rad/m, 2
    ulps of 17 m coordinates move `theta_V` by 1.6e-3 rad: shorter substeps
    cannot remove that, and refusing it sent crawling robots to the finest
    substeps on every step, for nothing: float32 office tracking, 40 poses,
    36 s against 4 s)."""
    v, om, e, g = jax.vmap(_controls, in_axes=(None, None, None, 0, 0))(
        geom, params, model, q, c)
    v = v + noise[:, 0]
    om = om + noise[:, 1]
    if isinstance(model, Unicycle):
        v = jnp.clip(v, -model.v_max, model.v_max)
        om = jnp.clip(om, -model.omega_max, model.omega_max)
    else:
        v = jnp.clip(v, 0.0, model.v_max)
        om = jnp.clip(om, -jnp.abs(v) / model.r_min, jnp.abs(v) / model.r_min)
    growth = jnp.where(jnp.isfinite(e), jnp.maximum(0.0, jnp.sign(e) * (v * g - om)), 0.0)
    if q.dtype == jnp.float64:
        slack = jnp.full(e.shape, 1e-8, q.dtype)
    else:
        eps = jnp.finfo(q.dtype).eps
        slack = 1e-5 + eps * (16.0 * (1.0 + jnp.abs(q[:, 2]))
                              + 2.0 * jnp.abs(g) * jnp.max(jnp.abs(q[:, :2]), 1))
    return _pose_rate(q, v, om), jnp.stack([v, om], axis=1), e, growth, slack


def _step(geom, params, model, q, c, dt, noise):
    """One RK4 step of the closed loop for `q (N, 3)`; `noise (N, 2)` is added to the
    inputs (held over the step) and the result clipped to the model's bounds.
    Returns the new pose and cell, the inputs at the start, `(e, growth, slack)` at
    the start (`_rates`) and the increment."""

    def rate(qs, cs):
        return _rates(geom, params, model, qs, cs, noise)

    k1, u1, e1, g1, s1 = rate(q, c)
    a = jnp.asarray([0.5, 0.5, 1.0], q.dtype)
    w = jnp.asarray([2.0, 2.0, 1.0], q.dtype)

    def stage(i, carry):  # stages 2-4 in a loop: the law is compiled once, not thrice
        k, acc = carry
        y = q + a[i] * dt * k
        k = rate(y, _cells(geom, y[:, :2], c))[0]
        return k, acc + w[i] * k

    _, acc = jax.lax.fori_loop(0, 3, stage, (k1, k1))
    inc = (dt / 6) * acc
    q_new = q + inc
    return q_new, _cells(geom, q_new[:, :2], c), u1, (e1, g1, s1), inc


def _grew(geom, params, model, q1, c1, noise, start, h):
    """Did `|e|` grow over a (sub)step of `h` that ended at `q1` more than the inputs
    make it grow (`h` times its growth rate at either end) and rounding allows?
    `start = (e, growth, slack)` at the step's start (`_rates`)."""
    e0, g0, s0 = start
    _, _, e1, g1, s1 = _rates(geom, params, model, q1, c1, noise)
    allowed = jnp.maximum(s0, s1) + h * jnp.maximum(g0, g1)
    return jnp.isfinite(e0) & jnp.isfinite(e1) & (jnp.abs(e1) > jnp.abs(e0) + allowed)


def _adaptive(geom, params, model, q, c, dt, noise, q1, c1, refine):
    """The step of dt from `q (n, 3)` redone in substeps whose length adapts row by
    row; `q1, c1` the plain step's result, kept where the substeps all round away.

    `refine`: the levels (`jaxfield._rollout.SubstepLevels`). A row tries a
    substep at its level; a substep after
    which `|e|` grew is refused and tried again one level finer, except at the
    finest, which is always taken; after a taken substep the row goes back one
    level coarser where its time is aligned to that level. Only the part of the
    step where the field turns fast is cut fine: one fast turn in a step costs
    about 8 substeps per level where redoing the whole step at each level cost
    8 + 64 + 512; the worst case (every substep refused down to the finest) is
    the same.

    The substeps' increments are summed apart from `q` and added to it once: a
    slow robot's finest substep (v = 1.4 mm/s near a vertex where the field turns
    fast) moves less than half an ulp of float32 coordinates of 17 m, so added to
    the pose one by one they all rounded away and the robot froze."""
    lv = SubstepLevels(refine)

    def more(state):
        return jnp.any(state[2] < lv.fine)

    def body(state):
        d, cc, t, lvl = state
        h = lv.length(dt, lvl, q.dtype)
        _, cn, _, start, inc = _step(geom, params, model, q + d, cc, h[:, None], noise)
        dn = d + inc
        take, t, lvl = lv.after(t, lvl, _grew(geom, params, model, q + dn, cn, noise, start, h))
        return (jnp.where(take[:, None], dn, d), jnp.where(take, cn, cc), t, lvl)

    n = q.shape[0]
    zero = jnp.zeros(n, jnp.int32)
    d, _, _, _ = jax.lax.while_loop(more, body, (jnp.zeros_like(q), c, zero, zero))
    qs = q + d
    cs = _cells(geom, qs[:, :2], c)
    # substeps that all round away (a slow robot's finest substep moves less than
    # half an ulp of its coordinates) leave the pose exactly as it was, and |e|
    # then "did not grow": taken, that froze a float32 robot for good (office map,
    # 0.6 mm from a vertex where the field turns ~900 rad/m, v = 1.4 mm/s). Keep
    # the plain step instead
    moved = jnp.any(qs != q, axis=1)
    return jnp.where(moved[:, None], qs, q1), jnp.where(moved, cs, c1)


REFINE = (8, 64, 512)


def _safe_step(geom, params, model, q, c, dt, noise, active, refine=None):
    """One step of dt. The closed loop never lets `|e|` grow faster than its inputs
    make it (for the noise-free unicycle: not at all, module docstring); a step
    after which it grew more has met a feature of the field (a fast turn near a
    face) shorter than the step, and is redone in adaptive substeps (`_adaptive`,
    down to `dt / refine[-1]`), on those rows only. Only `active` rows (not yet at
    the goal, where the heading reference degenerates) are redone."""
    refine = REFINE if refine is None else refine
    q1, c1, u, start, _ = _step(geom, params, model, q, c, dt, noise)
    if not refine:
        return q1, c1, u
    grew = active & _grew(geom, params, model, q1, c1, noise, start, dt)

    def redo(qq, cc, nn, q1b, c1b):
        return _adaptive(geom, params, model, qq, cc, dt, nn, q1b, c1b, refine)

    # the inputs of a redone step stay those at its start, as for a plain step
    q1, c1 = on_subset(grew, redo, (q, c, noise, q1, c1), (q1, c1),
                       size=max(8, q.shape[0] // 16))
    return q1, c1, u


def _track_body(field, poses, dt, goal_tol, noise_scale, key, limit, *, model, steps,
                save_every, refine=REFINE):
    """`steps // save_every` is the saved poses' buffer (bucketed, see
    `jaxfield._rollout.step_plan`); `limit` (traced) the chunks to integrate."""
    geom = field.geometry
    params = kernel_table(geom, field.params)  # gathered once, read by every step
    c0 = locate_points(geom, poses[:, :2])
    n = poses.shape[0]
    d0 = jnp.linalg.norm(poses[:, :2] - geom.goal, axis=1)
    reached0 = (d0 <= goal_tol) & (c0 >= 0)
    hit0 = jnp.where(reached0, 0, -1).astype(jnp.int32)
    dtype = poses.dtype

    deterministic = jnp.all(noise_scale == 0)

    def step(carry, k):
        q, c, reached, hit, key, halted = carry
        key, sub = jax.random.split(key)
        noise = noise_scale * jax.random.normal(sub, (n, 2), dtype)
        done = reached | halted
        q1, c1, u = _safe_step(geom, params, model, q, c, dt, noise, ~done, refine)
        q1 = jnp.where(done[:, None], q, q1)
        c1 = jnp.where(done, c, c1)
        u = jnp.where(done[:, None], 0.0, u)
        now = ~halted & (jnp.linalg.norm(q1[:, :2] - geom.goal, axis=1) <= goal_tol)
        hit = jnp.where(~reached & now, k + 1, hit)
        # a pose the step left exactly as it was (without noise) stays so at every
        # later step: the robot is stuck short of the goal (e.g. where its step
        # rounds to nothing); it is reported (`halted`), not stepped on
        halted = halted | (deterministic & ~done & ~now & jnp.all(q1 == q, axis=1))
        return (q1, c1, reached | now, hit, key, halted), u

    def chunk(carry, k0):
        carry, us = jax.lax.scan(step, carry, k0 + jnp.arange(save_every, dtype=jnp.int32))
        return carry, us[0]

    n_saved = steps // save_every
    qs = jnp.zeros((n_saved, n, 3), dtype)
    cs = jnp.zeros((n_saved, n), jnp.int32)
    us = jnp.zeros((n_saved, n, 2), dtype)

    def more(state):
        k, carry = state[0], state[1]
        return (k < jnp.minimum(limit, n_saved)) & ~jnp.all(carry[2] | carry[5])

    def body(state):
        k, carry, qs, cs, us = state
        carry, u = chunk(carry, k * save_every)
        return k + 1, carry, qs.at[k].set(carry[0]), cs.at[k].set(carry[1]), us.at[k].set(u)

    carry0 = (poses, c0, reached0, hit0, key, jnp.zeros(n, bool))
    k, carry, qs, cs, us = jax.lax.while_loop(more, body, (jnp.int32(0), carry0, qs, cs, us))
    later = (jnp.arange(n_saved) >= k)[:, None]
    qs = jnp.where(later[..., None], carry[0][None], qs)
    cs = jnp.where(later, carry[1][None], cs)
    us = jnp.where(later[..., None], 0.0, us)
    positions = jnp.concatenate([poses[None], qs], 0).swapaxes(0, 1)
    cells = jnp.concatenate([c0[None], cs], 0).swapaxes(0, 1)
    law = jax.vmap(_controls, in_axes=(None, None, None, 0, 0))
    flat_q = positions.reshape(-1, 3)
    err = law(geom, params, model, flat_q, jnp.maximum(cells.reshape(-1), 0))[2]
    err = err.reshape(positions.shape[:2])
    return TrackRollout(positions, cells, carry[2], carry[3], jnp.asarray(dt, dtype),
                        halted=carry[5], inputs=us.swapaxes(0, 1), heading_error=err)


_track_jit = jax.jit(_track_body, static_argnames=("model", "steps", "save_every", "refine"))


def _poses(field, poses):
    """Poses `(N, 3)` in the field's frame and dtype (positions shifted to
    `field.origin` on the host in float64 when the field has one)."""
    if field.info.origin is not None:
        q = np.array(poses, dtype=np.float64)
        if q.ndim == 2 and q.shape[1] == 3 and field.dim == 2:
            q[:, :2] -= field.info.origin
        poses = q
    p = jnp.asarray(poses, dtype=field.dtype)
    if p.ndim != 2 or p.shape[1] != 3:
        raise TrackingError(f"poses must have shape (N, 3) (x, y, theta), got {tuple(p.shape)}")
    if field.dim != 2:
        raise TrackingError(f"wheeled robots need a planar field, got dimension {field.dim}")
    if not bool(jnp.all(jnp.isfinite(p))):
        raise TrackingError("poses contain NaN or infinite coordinates")
    return p


def _user_poses(field, r):
    """A TrackRollout of the field's frame in the user's coordinates (see
    `jaxfield._rollout.to_user_frame`): x, y shifted back, theta unchanged."""
    origin = field.info.origin
    if origin is None:
        return r
    q = np.asarray(r.positions, np.float64).copy()
    q[..., :2] += origin
    return dataclasses.replace(r, positions=q, origin=np.asarray(origin, np.float64))


def track(
    field,
    poses,
    model: Unicycle | CarLike | None = None,
    dt: float = 0.02,
    steps: int = 4000,
    *,
    goal_tol: float | None = None,
    save_every: int = 1,
    noise: tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
    refine: tuple[int, ...] = REFINE,
) -> TrackRollout:
    """Closed-loop rollouts of a wheeled robot following `field` from `poses (N, 3)`.

    `model` is a [`Unicycle`][] (default) or a [`CarLike`][]; the law and its
    guarantees are in the module docstring. Build the field on the map inflated by
    `model.inflation` for the disc to stay off the obstacles. `noise = (sigma_v,
    sigma_omega)` adds Gaussian actuation noise to the inputs at each step (held
    over the step, then clipped to the bounds). A trajectory within `goal_tol`
    (default: a quarter of the field's goal radius) of the goal is frozen and
    counts as reached; without noise, a robot whose step left its pose exactly as
    it was is stuck there for good: it is `halted` (`TrackRollout.halted`), not
    reached, and no longer stepped. `steps` must be a multiple of `save_every`. `refine`: the
    substep counts per step (each a multiple of the one before) with which a step
    after which `|e|` grew is redone, cut finer only where `|e|` still grows
    (default (8, 64, 512); fewer levels run faster on fields with many sharp
    turns, `()` turns it off). Jitted; a new model, `save_every` or `refine` compiles anew, a
    new `steps` only when it needs a larger buffer of saved poses (bucketed).

    **Raises** `TrackingError` for bad shapes or bounds, `StartError` when a start
    lies outside the field's free space.
    """
    model = Unicycle() if model is None else model
    if not isinstance(model, (Unicycle, CarLike)):
        raise TrackingError(f"model must be nh.Unicycle or nh.CarLike, got {type(model).__name__}")
    if steps < 1 or save_every < 1 or steps % save_every:
        raise TrackingError(f"steps ({steps}) must be >= 1 and a multiple of save_every "
                            f"({save_every}) >= 1")
    _positive("dt", dt)
    refine = tuple(int(n) for n in refine)
    if any(n < 1 for n in refine) or any(b % a or b <= a for a, b in zip(refine, refine[1:])):
        raise TrackingError(f"refine must be increasing substep counts >= 1, each a multiple "
                            f"of the one before, got {refine}")
    p = _poses(field, poses)
    # small work runs the field padded to sizes shared in this process (`in_process`)
    arrays = in_process(field, p.shape[0] * int(steps)).arrays()
    c = np.asarray(_locate_local(arrays, p[:, :2]))
    if np.any(c < 0):
        bad = np.flatnonzero(c < 0)
        raise StartError(f"{len(bad)} start pose(s) outside the field's free space, e.g. row "
                         f"{int(bad[0])} at {np.asarray(poses)[bad[0], :2].tolist()}")
    if goal_tol is None:
        goal_tol = 0.25 * float(field.geometry.goal_radius)
    sv, so = (float(s) for s in noise)
    if sv < 0 or so < 0:
        raise TrackingError(f"noise standard deviations must be >= 0, got {noise}")
    dtype = field.dtype
    cap, limit = step_plan(int(steps), int(save_every), True, False)
    r = _track_jit(arrays, p, jnp.asarray(dt, dtype), jnp.asarray(goal_tol, dtype),
                   jnp.asarray([sv, so], dtype), jax.random.PRNGKey(seed), limit,
                   model=model, steps=cap, save_every=int(save_every),
                   refine=refine)
    keep = kept_states(int(steps), int(save_every))   # the saved poses asked for
    if r.positions.shape[1] != keep:
        r = dataclasses.replace(r, positions=r.positions[:, :keep], cells=r.cells[:, :keep],
                                heading_error=r.heading_error[:, :keep],
                                inputs=r.inputs[:, :keep - 1])
    return _user_poses(field, r)


@jax.jit
def _locate_local(field, points):
    """Cells of points already in the field's frame (no shift)."""
    return locate_points(field.geometry, points)


def replay(poses, inputs, dt: float, *, noise: tuple[float, float] = (0.0, 0.0),
           seed: int = 0):
    """Open-loop replay: integrate the unicycle `(x, y, theta)` from `poses (N, 3)`
    with the input sequences `inputs (N, T, 2)` (e.g. a `TrackRollout.inputs` with
    `save_every=1`), plus Gaussian actuation noise. Returns poses `(N, T+1, 3)`.
    Exact integration of each constant-input step (arcs)."""
    q0 = jnp.asarray(poses)
    u = jnp.asarray(inputs, q0.dtype)
    if q0.ndim != 2 or q0.shape[1] != 3 or u.ndim != 3 or u.shape[0] != q0.shape[0] \
            or u.shape[2] != 2:
        raise TrackingError(f"replay needs poses (N, 3) and inputs (N, T, 2), got "
                            f"{tuple(q0.shape)} and {tuple(u.shape)}")
    key = jax.random.PRNGKey(seed)
    sig = jnp.asarray(noise, q0.dtype)
    xi = sig * jax.random.normal(key, u.shape, q0.dtype)
    u = u + jnp.where(jnp.any(u != 0, axis=-1, keepdims=True), xi, 0.0)

    def step(q, uk):
        v, om = uk[:, 0], uk[:, 1]
        th = q[:, 2]
        th1 = th + om * dt
        small = jnp.abs(om * dt) < 1e-9
        oms = jnp.where(small, 1.0, om)
        dx = jnp.where(small, v * dt * jnp.cos(th), v / oms * (jnp.sin(th1) - jnp.sin(th)))
        dy = jnp.where(small, v * dt * jnp.sin(th), -v / oms * (jnp.cos(th1) - jnp.cos(th)))
        q1 = jnp.stack([q[:, 0] + dx, q[:, 1] + dy, th1], axis=1)
        return q1, q1

    _, qs = jax.lax.scan(step, q0, u.swapaxes(0, 1))
    return jnp.concatenate([q0[None], qs], 0).swapaxes(0, 1)


def heading_of(field, points):
    """`theta_V = atan2(V)` at `points (N, 2)` (NaN outside the free space or at the goal)."""
    from .._field.evaluate import evaluate

    v = evaluate(field, points)
    return jnp.where(jnp.sum(v * v, axis=-1) > 0, jnp.arctan2(v[..., 1], v[..., 0]), jnp.nan)


def _curv_one(geom, params, x, c):
    f = lambda p: vector_at(geom, params, p, c)  # noqa: E731
    V = f(x)
    _, JV = _field_and_turn(geom, params, x, c, V)
    n2 = jnp.sum(V * V)
    ok = n2 > 1e-24
    n3 = jnp.where(ok, n2, 1.0) ** 1.5
    return jnp.where(ok, (V[0] * JV[1] - V[1] * JV[0]) / n3, jnp.nan)


@jax.jit
def _curv(field, points):
    cells = locate_points(field.geometry, points)
    g = field.geometry
    return jax.vmap(_curv_one, in_axes=(None, None, 0, 0))(g, kernel_table(g, field.params),
                                                          points, cells)


def field_curvature(field, points):
    """Signed curvature `kappa = (V x J V) / |V|^3` of the field's integral curves at
    `points (N, 2)`, from the exact Jacobian (NaN outside the free space / at the goal)."""
    from .._field.evaluate import _points

    if np.ndim(points) != 2 or np.shape(points)[1] != 2:
        raise TrackingError(f"points must have shape (N, 2), got {tuple(np.shape(points))}")
    return _curv(field.arrays(), _points(field, points)[0])


class CurvatureCheck(NamedTuple):
    """Result of [`curvature_check`][]."""

    ok: bool                 #: max |kappa| <= 1 / r_min on the samples
    max_curvature: float     #: max |kappa| over the samples (1/m)
    where: np.ndarray        #: the sample where it is attained, (2,)
    fraction_over: float     #: fraction of samples with |kappa| > 1 / r_min
    r_min: float
    n_samples: int


def curvature_check(field, r_min: float, *, n: int = 20000, seed: int = 0,
                    exclude_goal: float | None = None) -> CurvatureCheck:
    """Is the field followable by a car of turning radius `r_min`? Samples `n` points
    uniformly over the field's cells (host side rejection sampling of the bounding
    box), drops those within `exclude_goal` (default: the goal radius) of the goal,
    and compares `max |kappa|` of the integral curves with `1 / r_min`."""
    from .._field.evaluate import locate

    r_min = _positive("r_min", r_min)
    geom = field.geometry
    # the grid's box, in the user's frame
    lo = np.asarray(geom.grid_lo, np.float64) + field.origin
    ext = np.asarray(geom.grid_shape, np.float64) / np.asarray(geom.grid_inv_h, np.float64)
    rng = np.random.default_rng(seed)
    goal = np.asarray(field.goal, np.float64)
    rad = float(geom.goal_radius) if exclude_goal is None else float(exclude_goal)
    pts = []
    have = 0
    for _ in range(100):
        cand = lo + ext * rng.random((max(n, 1024), 2))
        c = np.asarray(locate(field, cand))
        cand = cand[(c >= 0) & (np.linalg.norm(cand - goal, axis=1) > rad)]
        pts.append(cand)
        have += len(cand)
        if have >= n:
            break
    pts = np.concatenate(pts)[:n]
    k = np.abs(np.asarray(field_curvature(field, pts), np.float64))
    k = np.where(np.isfinite(k), k, 0.0)
    i = int(np.argmax(k))
    return CurvatureCheck(bool(k[i] <= 1 / r_min), float(k[i]), pts[i],
                          float(np.mean(k > 1 / r_min)), r_min, len(pts))
