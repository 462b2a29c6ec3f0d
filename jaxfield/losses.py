"""Path-quality losses of a `Rollout` (for `jaxfield.tune`, and for reporting).

Every loss is `loss(rollout, field=None, *, reduce="mean")`: a differentiable
function of the trajectories' saved positions `(N, T+1, d)`, averaged over the
trajectories (`reduce="none"` gives one value per trajectory). A trajectory that
reached the goal is frozen there, so its later (zero-length) segments add
nothing. Losses that need the map (the goal, the obstacles) read it from `field`.

* `length`: path length, plus the straight distance from the last state to the
  goal when `field` is given (a trajectory cut off by the horizon pays for what
  it has left, at least);
* `bending`: total bending, the sum of the absolute turning angles between
  consecutive segments (radians; the measure of the reduced-curvature follow-up
  paper);
* `curvature`: integrated squared curvature, sum theta_k^2 / ds_k (~ int kappa^2 ds);
* `time_to_goal`: time spent farther than the goal tolerance from the goal, with
  the arrival smoothed over a tenth of the tolerance (so it has a gradient);
* `clearance`: a smooth penalty `sum dt (1 - dist / radius)_+^2` on coming closer
  than `radius` to the free-space boundary (2-D: exact point-segment distances to
  the boundary edges near the current cell; n-D: distances to the current cell's
  boundary-face hyperplanes, a lower bound there);
* `control_effort`: `int |u|^2 dt` of a double-integrator robot `x'' = u` starting
  at rest at the start and tracking the trajectory with the PD law
  `u = omega^2 (x_ref - x) + 2 zeta omega (v_ref - v)` (critically damped for
  zeta = 1), `v_ref` the trajectory's velocity (docs/tuning.md states the model);
* `weighted({name: weight, ...})`: a weighted sum (names or callables).

`metrics(rollout, field)` returns all of them per trajectory (NumPy) for tables.
"""

from __future__ import annotations

import functools
import inspect
from typing import Callable

import numpy as np
import jax
import jax.numpy as jnp

__all__ = ["length", "bending", "curvature", "time_to_goal", "clearance", "control_effort",
           "weighted", "metrics", "resolve", "NAMES"]

NAMES = ("length", "bending", "curvature", "time_to_goal", "clearance", "control_effort")


def _positions(rollout):
    """The saved positions in the field's frame (where `field.geometry.goal` and the
    boundary tables live), as a jax array."""
    p = rollout.local_positions() if hasattr(rollout, "local_positions") else rollout.positions
    return p if isinstance(p, jax.Array) else jnp.asarray(p)


def _reduce(per, reduce):
    if reduce == "mean":
        return jnp.mean(per)
    if reduce in ("none", None):
        return per
    if reduce == "sum":
        return jnp.sum(per)
    raise ValueError(f"reduce must be 'mean', 'sum' or 'none', got {reduce!r}")


def _safe_norm(v):
    n2 = jnp.sum(v * v, axis=-1)
    ok = n2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)


def _segments(rollout):
    x = _positions(rollout)
    seg = x[:, 1:] - x[:, :-1]
    return seg, _safe_norm(seg)


def _turning(rollout):
    """(theta (N, T-1) turning angles >= 0, valid (N, T-1), ds (N, T-1) mean length)."""
    seg, ell = _segments(rollout)
    a, b = seg[:, :-1], seg[:, 1:]
    la, lb = ell[:, :-1], ell[:, 1:]
    eps = 1e-3 * rollout.dt
    valid = (la > eps) & (lb > eps)
    dot = jnp.sum(a * b, axis=-1)
    if seg.shape[-1] == 2:
        cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
        theta = jnp.abs(jnp.arctan2(jnp.where(valid, cross, 0.0), jnp.where(valid, dot, 1.0)))
    else:  # |a x b| from Lagrange's identity, with a safe square root
        q = jnp.maximum(la * la * lb * lb - dot * dot, 0.0)
        ok = valid & (q > 0)
        sin = jnp.where(ok, jnp.sqrt(jnp.where(ok, q, 1.0)), 0.0)
        theta = jnp.arctan2(sin, jnp.where(valid, dot, 1.0))
    theta = jnp.where(valid, theta, 0.0)
    return theta, valid, 0.5 * (la + lb)


def length(rollout, field=None, *, reduce="mean"):
    """Path length (plus the straight remainder to the goal when `field` is given)."""
    _, ell = _segments(rollout)
    per = jnp.sum(ell, axis=1)
    if field is not None:
        per = per + _safe_norm(_positions(rollout)[:, -1] - field.geometry.goal)
    return _reduce(per, reduce)


def bending(rollout, field=None, *, reduce="mean"):
    """Total bending: the sum of absolute turning angles (radians)."""
    theta, _, _ = _turning(rollout)
    return _reduce(jnp.sum(theta, axis=1), reduce)


def curvature(rollout, field=None, *, reduce="mean"):
    """Integrated squared curvature, sum theta^2 / ds (1 / length units)."""
    theta, valid, ds = _turning(rollout)
    per = jnp.sum(jnp.where(valid, theta * theta / jnp.where(valid, ds, 1.0), 0.0), axis=1)
    return _reduce(per, reduce)


def time_to_goal(rollout, field=None, *, reduce="mean", goal_tol=None):
    """Time spent farther than `goal_tol` (default: the rollout's, a quarter of the
    goal radius) from the goal, the arrival smoothed over a tenth of the tolerance.
    Without `field` it is the exact (gradient-free) `steps_to_goal * dt`, the
    horizon for a trajectory that did not arrive."""
    if field is None:
        t = _positions(rollout).shape[1] - 1
        k = jnp.where(rollout.steps_to_goal >= 0, rollout.steps_to_goal, t)
        return _reduce(k * rollout.dt, reduce)
    tol = 0.25 * field.geometry.goal_radius if goal_tol is None else goal_tol
    dist = _safe_norm(_positions(rollout)[:, :-1] - field.geometry.goal)
    away = jax.nn.sigmoid((dist - tol) / (0.1 * tol))
    return _reduce(jnp.sum(away, axis=1) * rollout.dt, reduce)


def _boundary_table(field, radius: float):
    """Per cell, the free-space boundary edges within `radius` of it: `(C, K, 2, 2)`
    segments in the field's frame and a `(C, K)` mask (host side, 2-D; cached on the
    complex)."""
    cx = field.info.complex
    origin = field.info.origin
    key = ("_clearance_table", float(radius), None if origin is None else tuple(origin))
    cache = cx.__dict__.setdefault("_loss_cache", {})
    if key in cache:
        return cache[key]
    import shapely

    rows = np.flatnonzero(cx.face_neighbor < 0)
    segs = np.asarray([cx.face_vertices[int(cx.face_cell[r])][int(cx.face_local[r])] for r in rows],
                      np.float64).reshape(-1, 2, 2)
    lines = shapely.linestrings(segs)
    tree = shapely.STRtree(lines)
    cells, hits = tree.query(cx.polygons(), predicate="dwithin", distance=radius)
    C = cx.n_cells
    counts = np.bincount(cells, minlength=C)
    K = max(1, int(counts.max(initial=0)))
    table = np.zeros((C, K, 2, 2))
    mask = np.zeros((C, K), bool)
    order = np.argsort(cells, kind="stable")
    cells, hits = cells[order], hits[order]
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pos = np.arange(len(cells)) - start[cells]
    table[cells, pos] = segs[hits] if origin is None else segs[hits] - origin
    mask[cells, pos] = True
    cache[key] = (table, mask)
    return table, mask


def clearance(rollout, field=None, *, reduce="mean", radius=None):
    """`sum_k dt (1 - dist(x_k) / radius)_+^2`: a smooth penalty on passing closer
    than `radius` (default: the goal radius) to the free-space boundary."""
    if field is None:
        raise ValueError("clearance needs the field (the obstacles): clearance(rollout, field)")
    radius = float(field.geometry.goal_radius) if radius is None else float(radius)
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius}")
    x, c = _positions(rollout), rollout.cells
    safe = jnp.where(c >= 0, c, 0)
    if field.dim == 2 and field.info.complex is not None:
        table, mask = _boundary_table(field, radius)
        seg = jnp.asarray(table, x.dtype)[safe]            # (N, T, K, 2, 2)
        m = jnp.asarray(mask)[safe]                        # (N, T, K)
        a, b = seg[..., 0, :], seg[..., 1, :]
        ab = b - a
        t = jnp.sum((x[..., None, :] - a) * ab, axis=-1) / jnp.maximum(jnp.sum(ab * ab, axis=-1), 1e-30)
        near = a + jnp.clip(t, 0.0, 1.0)[..., None] * ab
        dist = _safe_norm(x[..., None, :] - near)
    else:
        g = field.geometry
        n, o = g.normals[safe], g.offsets[safe]           # (N, T, F, d), (N, T, F)
        m = g.face_mask[safe] & (g.neighbor[safe] < 0)
        dist = jnp.maximum(o - jnp.einsum("ntfd,ntd->ntf", n, x), 0.0)
    pen = jnp.where(m, jnp.maximum(1.0 - dist / radius, 0.0) ** 2, 0.0)
    per = jnp.sum(jnp.where((c >= 0), jnp.sum(pen, axis=-1), 0.0), axis=1) * rollout.dt
    return _reduce(per, reduce)


def control_effort(rollout, field=None, *, reduce="mean", omega: float = 4.0, zeta: float = 1.0):
    """`int |u|^2 dt` of a double integrator x'' = u, at rest at the start, tracking
    the trajectory with `u = omega^2 (x_ref - x) + 2 zeta omega (v_ref - v)`
    (semi-implicit Euler at the rollout's dt; `v_ref` by forward differences)."""
    x = _positions(rollout)
    dt = rollout.dt
    v_ref = jnp.concatenate([(x[:, 1:] - x[:, :-1]) / dt, jnp.zeros_like(x[:, :1])], axis=1)
    kp, kd = omega * omega, 2.0 * zeta * omega

    def body(state, ref):
        p, v = state
        xr, vr = ref
        u = kp * (xr - p) + kd * (vr - v)
        v = v + dt * u
        p = p + dt * v
        return (p, v), jnp.sum(u * u, axis=-1)

    refs = (x.swapaxes(0, 1), v_ref.swapaxes(0, 1))
    _, u2 = jax.lax.scan(body, (x[:, 0], jnp.zeros_like(x[:, 0])), refs)
    return _reduce(jnp.sum(u2, axis=0) * dt, reduce)


def weighted(weights: dict) -> Callable:
    """A weighted sum of losses: `weighted({"bending": 1.0, "length": 0.1})`; keys
    are names of this module or callables `f(rollout, field)`."""
    if not weights:
        raise ValueError("weighted needs at least one loss")
    parts = [(resolve(k), float(w)) for k, w in weights.items()]

    def loss(rollout, field=None):
        return sum(w * f(rollout, field) for f, w in parts)

    return loss


def resolve(loss) -> Callable:
    """A loss as `f(rollout, field) -> scalar`: a name from `jaxfield.losses`, a
    dict of name -> weight, or a callable of a Rollout (optionally of the field)."""
    if isinstance(loss, str):
        if loss not in NAMES:
            raise ValueError(f"loss must be one of {NAMES}, a dict of weights or a callable; "
                             f"got {loss!r}")
        return globals()[loss]
    if isinstance(loss, dict):
        return weighted(loss)
    if not callable(loss):
        raise ValueError(f"loss must be a name, a dict of weights or a callable, got {type(loss).__name__}")
    try:
        params = inspect.signature(loss).parameters
        takes_field = "field" in params or len(
            [p for p in params.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        ) >= 2 or any(p.kind == p.VAR_POSITIONAL for p in params.values())
    except (TypeError, ValueError):
        takes_field = False
    return loss if takes_field else _of_rollout_only(loss)


@functools.lru_cache(maxsize=None)
def _of_rollout_only(loss):
    """`loss(rollout)` as `f(rollout, field)` (cached: one wrapper, one compilation)."""
    return lambda r, field=None: loss(r)


def metrics(rollout, field=None) -> dict:
    """Every loss per trajectory (NumPy), plus `reached` and the exact time to goal."""
    out = {name: np.asarray(globals()[name](rollout, field, reduce="none"))
           for name in ("length", "bending", "curvature", "control_effort")}
    out["path_length"] = np.asarray(length(rollout, None, reduce="none"))
    out["time_to_goal"] = np.asarray(time_to_goal(rollout, None, reduce="none"))
    out["reached"] = np.asarray(rollout.reached)
    return out
