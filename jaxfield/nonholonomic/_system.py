"""Driftless control systems `q' = sum_i u_i X_i(q)` and the ready-made models of the text."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "ControlSystem",
    "unicycle",
    "car",
    "car_with_trailers",
    "chained_form",
    "brockett",
    "r2_example",
    "r3_example",
    "polynomial_example_plane",
    "polynomial_example_chain",
]

VectorField = Callable[[jax.Array], jax.Array]


@dataclass(frozen=True)
class ControlSystem:
    """A driftless control system `q' = u_1 X_1(q) + ... + u_m X_m(q)` on R^n.

    Args:
        fields: the vector fields `X_i: (n,) -> (n,)`, pure JAX functions of one point
            (batch them with `jax.vmap`). Write them with elementwise `jnp` operations
            (sin, cos, exp, products, powers, slicing, `jnp.stack`/`concatenate`) so
            that the Taylor engine of [`growth_vector`][] can expand them exactly.
        dim: n, the dimension of the configuration space.
        names: optional labels of the fields (default `X1, X2, ...`).
        coordinates: optional labels of the coordinates (default `q1, q2, ...`).
        info: free-form metadata of a model (e.g. the number of trailers).
    """

    fields: tuple
    dim: int
    names: tuple = ()
    coordinates: tuple = ()
    info: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        fields = tuple(self.fields)
        if not fields:
            raise ValueError("ControlSystem needs at least one vector field")
        for f in fields:
            if not callable(f):
                raise TypeError(f"each field must be a callable (n,) -> (n,), got {f!r}")
        if int(self.dim) < 1:
            raise ValueError(f"dim must be >= 1, got {self.dim}")
        object.__setattr__(self, "fields", fields)
        object.__setattr__(self, "dim", int(self.dim))
        names = tuple(self.names) or tuple(f"X{i + 1}" for i in range(len(fields)))
        if len(names) != len(fields):
            raise ValueError(f"{len(names)} names for {len(fields)} fields")
        object.__setattr__(self, "names", names)
        coords = tuple(self.coordinates) or tuple(f"q{i + 1}" for i in range(self.dim))
        if len(coords) != self.dim:
            raise ValueError(f"{len(coords)} coordinate names for dim {self.dim}")
        object.__setattr__(self, "coordinates", coords)
        # check the output shape once, on a zero point (abstract evaluation: no FLOPs)
        for f, nm in zip(fields, names):
            out = jax.eval_shape(f, jax.ShapeDtypeStruct((self.dim,), jnp.float32))
            if tuple(out.shape) != (self.dim,):
                raise ValueError(f"field {nm} maps ({self.dim},) to {tuple(out.shape)}, "
                                 f"expected ({self.dim},)")

    @property
    def m(self) -> int:
        """Number of vector fields (inputs)."""
        return len(self.fields)

    def matrix(self, q) -> jax.Array:
        """The `(n, m)` matrix whose columns are `X_i(q)`."""
        return jnp.stack([f(q) for f in self.fields], axis=-1)

    def velocity(self, q, u) -> jax.Array:
        """`sum_i u_i X_i(q)` for one point `q` `(n,)` and control `u` `(m,)`."""
        return self.matrix(q) @ u


# ------------------------------------------------------------------------------------
# models
# ------------------------------------------------------------------------------------


def _e(n, i):
    v = np.zeros(n)
    v[i] = 1.0

    def f(q):
        return jnp.asarray(v, dtype=q.dtype)

    return f


def unicycle() -> ControlSystem:
    """Unicycle / differential drive, q = (x, y, theta): X1 = (cos, sin, 0), X2 = d/dtheta."""

    def X1(q):
        return jnp.stack([jnp.cos(q[2]), jnp.sin(q[2]), 0.0 * q[2]])

    return ControlSystem((X1, _e(3, 2)), 3, names=("v", "omega"),
                         coordinates=("x", "y", "theta"), info={"model": "unicycle"})


def car(wheelbase: float | None = None) -> ControlSystem:
    """The car-like robot of §1.9.

    With `wheelbase=None` (the text's model), q = (x, y, theta) and
    X1 = (cos theta, sin theta, 0), X2 = d/dtheta: L^2(q) = R^3 everywhere.
    With a wheelbase `L`, the kinematic car with steering angle,
    q = (x, y, theta, phi): X1 = (cos theta, sin theta, tan(phi) / L, 0), X2 = d/dphi.
    """
    if wheelbase is None:
        s = unicycle()
        return ControlSystem(s.fields, 3, names=s.names, coordinates=s.coordinates,
                             info={"model": "car"})
    L = float(wheelbase)

    def X1(q):
        return jnp.stack([jnp.cos(q[2]), jnp.sin(q[2]), jnp.tan(q[3]) / L, 0.0 * q[3]])

    return ControlSystem((X1, _e(4, 3)), 4, names=("v", "steer"),
                         coordinates=("x", "y", "theta", "phi"),
                         info={"model": "car", "wheelbase": L})


def car_with_trailers(n: int = 1, r: Sequence[float] | float | None = None) -> ControlSystem:
    """The car with `n` trailers, Fliess/Sørdalen parametrisation (§2.2, eq. (18)).

    q = (x, y, theta_0, ..., theta_n): (x, y) is the middle of the axle of the *last*
    trailer, theta_n the orientation of the pulling car, theta_i (i < n) that of
    trailer n - i. With `f_i = prod_{j=i+1}^{n} cos(theta_j - theta_{j-1})` (f_n = 1):

        X1 = d/dtheta_n                                     (the angular velocity w)
        X2 = (cos th0 f_0, sin th0 f_0, sin(th1 - th0) f_1 / r_1, ...,
              sin(th_n - th_{n-1}) f_n / r_n, 0)             (the car's speed v = v_n)

    Args:
        n: number of trailers (n = 0 is the unicycle).
        r: the hitch distances r_1..r_n (a number for all, default 1).
    """
    n = int(n)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if r is None:
        r = [1.0] * n
    elif np.isscalar(r):
        r = [float(r)] * n
    r = [float(v) for v in r]
    if len(r) != n:
        raise ValueError(f"need {n} distances r_1..r_n, got {len(r)}")
    if any(v <= 0 for v in r):
        raise ValueError(f"distances must be > 0, got {r}")
    dim = n + 3

    def X2(q):
        th = [q[2 + i] for i in range(n + 1)]
        # f_i = prod_{j > i} cos(th_j - th_{j-1}), built from the car backwards
        f = [None] * (n + 1)
        f[n] = 1.0 + 0.0 * th[n]
        for i in range(n - 1, -1, -1):
            f[i] = f[i + 1] * jnp.cos(th[i + 1] - th[i])
        comps = [jnp.cos(th[0]) * f[0], jnp.sin(th[0]) * f[0]]
        for i in range(1, n + 1):
            comps.append(jnp.sin(th[i] - th[i - 1]) * f[i] / r[i - 1])
        comps.append(0.0 * th[n])
        return jnp.stack(comps)

    coords = ("x", "y") + tuple(f"theta{i}" for i in range(n + 1))
    return ControlSystem((_e(dim, dim - 1), X2), dim, names=("omega", "v"),
                         coordinates=coords,
                         info={"model": "car_with_trailers", "n": n, "r": tuple(r)})


def chained_form(n: int = 3) -> ControlSystem:
    """Two-input chained form on R^n: z1' = v1, z2' = v2, z_k' = z_{k-1} v1 (k >= 3)."""
    n = int(n)
    if n < 2:
        raise ValueError(f"chained form needs n >= 2, got {n}")

    def X1(q):
        return jnp.concatenate([jnp.ones(1, q.dtype), jnp.zeros(1, q.dtype), q[1:n - 1]])

    return ControlSystem((X1, _e(n, 1)), n, names=("v1", "v2"),
                         coordinates=tuple(f"z{i + 1}" for i in range(n)),
                         info={"model": "chained_form", "n": n})


def brockett() -> ControlSystem:
    """The Brockett / Heisenberg integrator (9): x1' = u1, x2' = u2, x3' = x1 u2 - x2 u1."""

    def X1(q):
        return jnp.stack([1.0 + 0.0 * q[0], 0.0 * q[0], -q[1]])

    def X2(q):
        return jnp.stack([0.0 * q[0], 1.0 + 0.0 * q[0], q[0]])

    return ControlSystem((X1, X2), 3, coordinates=("x1", "x2", "x3"),
                         info={"model": "brockett"})


def r2_example(k: int = 2) -> ControlSystem:
    """The example of §1.6 on R^2: X1 = d/dx, X2 = x^k d/dy (singular on x = 0)."""
    k = int(k)

    def X2(q):
        return jnp.stack([0.0 * q[0], q[0] ** k])

    return ControlSystem((_e(2, 0), X2), 2, coordinates=("x", "y"),
                         info={"model": "r2_example", "k": k})


def r3_example() -> ControlSystem:
    """Example (14) of §1.7 on R^3: X1 = d/dx, X2 = d/dy + (x^2 + y) d/dz."""

    def X2(q):
        return jnp.stack([0.0 * q[0], 1.0 + 0.0 * q[0], q[0] ** 2 + q[1]])

    return ControlSystem((_e(3, 0), X2), 3, coordinates=("x", "y", "z"),
                         info={"model": "r3_example"})


def polynomial_example_plane(d: int = 1) -> ControlSystem:
    """Example 1) of §3.4 on R^2: V1 = d/dx + x^d d/dy, V2 = y^d d/dx.

    The text states r(0) = d^2 + 2d + 1 (so the bound (27), 6 d^2 - 2d + 2, is
    asymptotically optimal up to the constant).
    """
    d = int(d)

    def V1(q):
        return jnp.stack([1.0 + 0.0 * q[0], q[0] ** d])

    def V2(q):
        return jnp.stack([q[1] ** d, 0.0 * q[0]])

    return ControlSystem((V1, V2), 2, names=("V1", "V2"), coordinates=("x", "y"),
                         info={"model": "polynomial_example_plane", "d": d})


def polynomial_example_chain(n: int = 3, d: int = 2) -> ControlSystem:
    """Example 2) of §3.4 on R^n: V1 = d/dx1, V_k = x_{k-1}^d d/dx_k (k = 2..n).

    The degree of nonholonomy at 0 is 1 + d + ... + d^(n-1) >= d^(n-1) (the text's
    point: at least exponential in n).
    """
    n, d = int(n), int(d)
    fields = [_e(n, 0)]
    for k in range(1, n):
        def Vk(q, k=k):
            comps = [0.0 * q[0]] * n
            comps[k] = q[k - 1] ** d
            return jnp.stack(comps)
        fields.append(Vk)
    return ControlSystem(tuple(fields), n, names=tuple(f"V{i + 1}" for i in range(n)),
                         coordinates=tuple(f"x{i + 1}" for i in range(n)),
                         info={"model": "polynomial_example_chain", "n": n, "d": d})
