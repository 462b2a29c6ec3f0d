"""Chained form of the wheeled models (Sørdalen's construction), and its inverse.

For a two-input model with a *drive* field `D` (the one that moves `x`) and a
*steer* field `S` (`S x = 0`), the chained coordinates are

    z_1 = x,   z_n = y,   z_{k-1} = (L_D z_k) / (L_D x)   (k = n, ..., 3),

and the inputs `v_1 = (L_D x) u_D`, `v_2 = (L_D z_2) u_D + (L_S z_2) u_S`. Then

    z_1' = v_1,   z_2' = v_2,   z_k' = z_{k-1} v_1   (k >= 3),

because `z_3, ..., z_n` do not depend on the steered coordinate (`L_S z_k = 0`,
checked in the tests). Lie derivatives are exact forward-mode derivatives
(`jax.jvp`). The models:

* `nh.unicycle()` / `nh.car()` `(x, y, theta)`: `z = (x, tan theta, y)`;
* `nh.car(wheelbase=L)` `(x, y, theta, phi)`: `z = (x, tan(phi) / (L cos^3 theta), tan theta, y)`;
* `nh.car_with_trailers(n)` (Fliess / Sørdalen parametrisation, `(x, y)` on the last
  trailer): `z = (x, ..., tan theta_0, y)`, n + 3 coordinates.

The transformation is a diffeomorphism on the domain `|theta_0| < pi/2` (the
`x` axis of the frame is not perpendicular to the last body), consecutive angles
less than `pi/2` apart (`|phi| < pi/2` for the car). `from_chained` inverts it
coordinate by coordinate: `z_{n-j}` depends on the j-th angle and the previous
ones only (the transformation's Jacobian is triangular), so each angle is a root
of a scalar equation: bracketed on a grid over its interval of the domain (the
sign change with the smallest values, not a pole), then bisection and Newton.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from .._errors import JaxfieldError
from ._system import ControlSystem

__all__ = ["ChainedFormError", "to_chained", "from_chained", "chained_inputs",
           "inputs_from_chained", "chained_domain"]


class ChainedFormError(JaxfieldError):
    """The model has no chained form here (unknown model, or a pose off the domain)."""


def _roles(system: ControlSystem):
    """(drive index, steer index, kind) of a model of `nh`."""
    model = system.info.get("model")
    if model in ("unicycle", "car"):
        return 0, 1, ("car4" if system.dim == 4 else "car3")
    if model == "car_with_trailers":
        return 1, 0, "trailers"
    if model == "chained_form":
        return None, None, "chained"
    raise ChainedFormError(
        f"no chained form for model {model!r}: use nh.unicycle(), nh.car(), "
        "nh.car(wheelbase=L), nh.car_with_trailers(n) or nh.chained_form(n)")


def _lie(f, X):
    """q -> (L_X f)(q) = df(q) . X(q)."""
    return lambda q: jax.jvp(f, (q,), (X(q),))[1]


def _coordinate_functions(system: ControlSystem):
    """The scalar functions z_1, ..., z_n of q (a list of callables)."""
    d, _, kind = _roles(system)
    n = system.dim
    if kind == "chained":
        return [lambda q, i=i: q[i] for i in range(n)]
    D = system.fields[d]
    x = lambda q: q[0]  # noqa: E731
    Lx = _lie(x, D)
    zs = [None] * n
    zs[0] = x
    zs[n - 1] = lambda q: q[1]
    for k in range(n - 1, 1, -1):  # z_{k} (0-based k-1) from z_{k+1}
        nxt = zs[k]
        L = _lie(nxt, D)
        zs[k - 1] = lambda q, L=L: L(q) / Lx(q)
    return zs


def to_chained(system: ControlSystem, q):
    """Chained coordinates `z (..., n)` of poses `q (..., n)` of `system`.

    Pure JAX (jit/vmap/grad through it). Off the domain (see the module docstring)
    the result is meaningless or infinite; `chained_domain` tells.
    """
    _roles(system)  # refuses a model without a chained form
    q = jnp.asarray(q)
    if q.shape[-1] != system.dim:
        raise ChainedFormError(f"poses must have shape (..., {system.dim}), got {q.shape}")
    return _to_chained_jit(system, q.reshape(-1, system.dim)).reshape(q.shape)


@functools.partial(jax.jit, static_argnums=0)
def _to_chained_jit(system, flat):
    zs = _coordinate_functions(system)
    return jax.vmap(lambda p: jnp.stack([z(p) for z in zs]))(flat)


def chained_domain(system: ControlSystem, q, slack: float = 1e-6):
    """True where `q (..., n)` lies in the domain of the chained form."""
    _, _, kind = _roles(system)
    q = jnp.asarray(q)
    lim = math.pi / 2 - slack
    if kind == "chained":
        return jnp.ones(q.shape[:-1], bool)
    ok = jnp.abs(jnp.arctan2(jnp.sin(q[..., 2]), jnp.cos(q[..., 2]))) < lim
    if kind == "car4":
        ok = ok & (jnp.abs(q[..., 3]) < lim)
    if kind == "trailers":
        for i in range(3, system.dim):
            ok = ok & (jnp.abs(jnp.sin(q[..., i] - q[..., i - 1])) < math.sin(lim)) \
                & (jnp.cos(q[..., i] - q[..., i - 1]) > 0)
    return ok


def _input_map(system: ControlSystem, q, d, s):
    """(L_D z1, L_D z2, L_S z2) at `q`: the chained inputs are v1 = L_D z1 u_d and
    v2 = L_D z2 u_d + L_S z2 u_s for the drive field D and the steering field S."""
    zs = _coordinate_functions(system)
    D, S = system.fields[d], system.fields[s]
    return _lie(zs[0], D)(q), _lie(zs[1], D)(q), _lie(zs[1], S)(q)


def chained_inputs(system: ControlSystem, q, u):
    """Chained inputs `(v_1, v_2)` of the model's inputs `u (m,)` at one pose `q (n,)`."""
    d, s, kind = _roles(system)
    if kind == "chained":
        return jnp.asarray(u)
    Lx, z2D, z2S = _input_map(system, q, d, s)
    return jnp.stack([Lx * u[d], z2D * u[d] + z2S * u[s]])


def inputs_from_chained(system: ControlSystem, q, v):
    """The model's inputs `u (m,)` that produce the chained inputs `v (2,)` at `q (n,)`."""
    d, s, kind = _roles(system)
    if kind == "chained":
        return jnp.asarray(v)
    Lx, z2D, z2S = _input_map(system, q, d, s)
    ud = v[0] / Lx
    us = (v[1] - z2D * ud) / z2S
    out = [None, None]
    out[d], out[s] = ud, us
    return jnp.stack(out)


def _angle_interval(kind, j, prev):
    """(lo, hi) of the j-th angle (j = 0: q[2]) given the previous angle `prev`."""
    h = math.pi / 2 * (1 - 1e-9)
    if j == 0:
        return -h, h
    if kind == "car4":
        return -h, h
    return prev - h, prev + h


def from_chained(system: ControlSystem, z, *, iterations: int = 60, grid_points: int = 257):
    """Poses `q (..., n)` of chained coordinates `z (..., n)` (the inverse of
    [`to_chained`][]), with the angles in the domain's branch (`theta_0` in
    `(-pi/2, pi/2)`, each trailer within `pi/2` of the body before it)."""
    _, _, kind = _roles(system)
    n = system.dim
    z = jnp.asarray(z)
    if z.shape[-1] != n:
        raise ChainedFormError(f"chained coordinates must have shape (..., {n}), got {z.shape}")
    if kind == "chained":
        return z
    return _from_chained_jit(system, z.reshape(-1, n), iterations, grid_points).reshape(z.shape)


@functools.partial(jax.jit, static_argnums=(0, 2, 3))
def _from_chained_jit(system, flat, iterations, grid_points):
    _, _, kind = _roles(system)
    n = system.dim
    zs = _coordinate_functions(system)
    def one(zz):
        q = jnp.zeros(n, zz.dtype).at[0].set(zz[0]).at[1].set(zz[n - 1])
        prev = jnp.asarray(0.0, zz.dtype)
        for j in range(n - 2):  # angle q[2 + j] from z_{n-1-j} (0-based n-2-j)
            target = zz[n - 2 - j]
            fn = zs[n - 2 - j]
            lo, hi = _angle_interval(kind, j, prev)
            lo = jnp.asarray(lo, zz.dtype) + 0 * prev
            hi = jnp.asarray(hi, zz.dtype) + 0 * prev

            def g(a, q=q, j=j, fn=fn, target=target):
                return fn(q.at[2 + j].set(a)) - target

            # bracket: the sign change on a grid over the interval with the smallest
            # |g| at its ends (a pole also changes sign, but with huge values there)
            grid = lo + (hi - lo) * jnp.linspace(0.0, 1.0, grid_points, dtype=zz.dtype)
            vals = jax.vmap(g)(grid)
            change = (jnp.sign(vals[:-1]) != jnp.sign(vals[1:])) & jnp.isfinite(vals[:-1]) \
                & jnp.isfinite(vals[1:])
            size = jnp.where(change, jnp.abs(vals[:-1]) + jnp.abs(vals[1:]), jnp.inf)
            k = jnp.argmin(size)
            lo, hi = grid[k], grid[k + 1]
            up = vals[k + 1] > vals[k]

            def bis(_, lh, g=g, up=up):
                lo, hi = lh
                mid = 0.5 * (lo + hi)
                pos = g(mid) > 0
                go_down = jnp.where(up, pos, ~pos)
                return jnp.where(go_down, lo, mid), jnp.where(go_down, mid, hi)

            lo, hi = jax.lax.fori_loop(0, iterations, bis, (lo, hi))
            a = 0.5 * (lo + hi)
            for _ in range(3):  # Newton polish (the bisection is at the float floor already)
                val, der = jax.jvp(g, (a,), (jnp.ones_like(a),))
                a = jnp.where(jnp.abs(der) > 0, a - val / jnp.where(der != 0, der, 1.0), a)
                a = jnp.clip(a, lo - 1e-6, hi + 1e-6)
            q = q.at[2 + j].set(a)
            prev = a
        return q

    return jax.vmap(one)(flat)
