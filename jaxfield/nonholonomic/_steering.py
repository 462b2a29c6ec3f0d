"""Steering methods: sinusoidal inputs in chained form (`Steer_sin` of the annex) and
Reeds–Shepp shortest paths (the `rsplan` package), behind one interface.

**Sinusoidal steering.** For the chained form `z_1' = v_1, z_2' = v_2,
z_k' = z_{k-1} v_1` on R^n, over one period `T = 2 pi / omega`,

    v_1(t) = a_0 + a_1 sin(omega t),
    v_2(t) = b_0 + b_1 cos(omega t) + ... + b_{n-2} cos((n-2) omega t).

`z_1(T) - z_1(0) = a_0 T` and `z_2(T) - z_2(0) = b_0 T` fix `a_0` and `b_0`; for a
fixed `a_1 != 0` every `z_k(T)` (k >= 3) is affine in `(b_1, ..., b_{n-2})`, so the
remaining coefficients solve an `(n-2) x (n-2)` linear system. The states are
integrated on a fine time grid with cumulative Simpson sums (host side, numpy);
the linear system uses the same discrete operator, so the sampled path ends at
the goal to rounding.

**Lemma 7.1** (annex). With `delta_i(t) = z_i(t) - z_i(0)`, for all t in [0, T]:

    |delta_1| <= |a_0 T| + |a_1 T| = A_1,     |delta_2| <= sum_i |b_i T| = A_2,
    |delta_{k+1}| <= |z_k^0| A_1 + |z_{k-1}^0| A_1^2 + ... + |z_3^0| A_1^{k-2}
                     + (|z_2^0| + A_2) A_1^{k-1}   (k >= 2),

i.e. `A_{k+1} = (A_k + |z_k^0|) A_1` (from `delta_{k+1}' = (z_k^0 + delta_k) v_1` and
`int |v_1| <= A_1`). [`lemma71_bound`][] returns these bounds.

**Reeds–Shepp.** [`reeds_shepp`][] wraps `rsplan.planner.path` (pip install
"jaxfield[wheeled]"): the shortest path of a car with turning radius `r_min`
moving forward and backward.

Both return a [`SteerPath`][]: poses `(M, 3)`, the sign of the speed on each
sample interval, length and number of cusps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._errors import JaxfieldError

__all__ = ["SteeringError", "SinPath", "SteerPath", "steer_sin", "lemma71_bound",
           "steer_sin_car", "reeds_shepp", "count_cusps"]


class SteeringError(JaxfieldError):
    """A steering problem has no solution with this method (off the chained-form
    domain, a_1 = 0, a missing optional dependency, ...)."""


def _cumsimpson(f, t):
    """Cumulative integral of samples `f (M, ...)` on the uniform grid `t (M,)`, 0 at t[0]."""
    from scipy.integrate import cumulative_simpson

    return cumulative_simpson(f, x=t, axis=0, initial=0.0)


@dataclass(frozen=True)
class SinPath:
    """A sinusoidal steering path in chained form (see the module docstring).

    Attributes:
        z0, z1: start and goal `(n,)`.
        a0, a1: the coefficients of `v_1`; b: `(n-1,)` the coefficients `b_0..b_{n-2}` of `v_2`.
        T: the duration (one period); omega = 2 pi / T.
        t: `(M,)` sample times; z: `(M, n)` the states there; v: `(M, 2)` the inputs.
    """

    z0: np.ndarray
    z1: np.ndarray
    a0: float
    a1: float
    b: np.ndarray
    T: float
    t: np.ndarray
    z: np.ndarray
    v: np.ndarray

    @property
    def omega(self) -> float:
        return 2 * math.pi / self.T


def _default_a1(dz, T):
    """a_1 scaled like the ball-box distance of the displacement (weights 1, 1, 2, ...,
    n - 1), and at most half of |a_0| when z_1 moves (so that v_1 keeps its sign)."""
    n = len(dz)
    d = max([abs(dz[k]) ** (1.0 / (k)) for k in range(2, n)], default=0.0)
    a = 0.5 * max(abs(dz[0]), d, 1e-9)
    return a / T


def steer_sin(z0, z1, *, a1: float | None = None, T: float = 1.0, samples: int = 1025) -> SinPath:
    """Steer the chained form on R^n from `z0` to `z1` with sinusoidal inputs.

    `a1` is the amplitude of `v_1` (default: half the ball-box size of the
    displacement, see `_default_a1`); `T` the duration; `samples` the grid size
    (odd; Simpson sums). Host side (numpy), not jitted.

    **Raises** `SteeringError` for shapes, `n < 2`, `a1 == 0` with n >= 3, or a
    singular system.
    """
    z0 = np.asarray(z0, np.float64).reshape(-1)
    z1 = np.asarray(z1, np.float64).reshape(-1)
    n = z0.shape[0]
    if n < 2 or z1.shape != z0.shape:
        raise SteeringError(f"steer_sin needs two points of R^n, n >= 2; got shapes "
                            f"{z0.shape} and {z1.shape}")
    if not (np.all(np.isfinite(z0)) and np.all(np.isfinite(z1))):
        raise SteeringError("steer_sin: non-finite start or goal")
    T = float(T)
    if not T > 0:
        raise SteeringError(f"T must be > 0, got {T}")
    samples = int(samples) | 1
    dz = z1 - z0
    if a1 is None:
        a1 = _default_a1(dz, T)
    a1 = float(a1)
    if n >= 3 and a1 == 0.0:
        raise SteeringError("a1 = 0: the sinusoidal steering cannot move z_3..z_n")
    w = 2 * math.pi / T
    t = np.linspace(0.0, T, samples)
    a0 = dz[0] / T
    v1 = a0 + a1 * np.sin(w * t)
    zz = np.empty((samples, n))
    zz[:, 0] = z0[0] + a0 * t + a1 * (1 - np.cos(w * t)) / w
    # v_2 = Phi' b, columns 1, cos(k w t); integrals Phi = t, sin(k w t) / (k w)
    ks = np.arange(1, n - 1)
    phi = np.concatenate([np.ones((samples, 1)), np.cos(np.outer(t, ks) * w)], axis=1)
    Phi = np.concatenate([t[:, None], np.sin(np.outer(t, ks) * w) / (ks * w)], axis=1)
    b0 = dz[1] / T
    # z_j = c_j + L_j b (affine in b)
    cs = [None, np.full(samples, z0[1])]
    Ls = [None, Phi]
    for j in range(2, n):
        cs.append(z0[j] + _cumsimpson(cs[j - 1] * v1, t))
        Ls.append(_cumsimpson(Ls[j - 1] * v1[:, None], t))
    b = np.zeros(n - 1)
    b[0] = b0
    if n >= 3:
        M = np.stack([Ls[j][-1, 1:] for j in range(2, n)])
        rhs = np.array([z1[j] - cs[j][-1] - Ls[j][-1, 0] * b0 for j in range(2, n)])
        try:
            b[1:] = np.linalg.solve(M, rhs)
        except np.linalg.LinAlgError:
            raise SteeringError(f"steer_sin: singular system for a1 = {a1}") from None
        if not np.all(np.isfinite(b)):
            raise SteeringError(f"steer_sin: no finite solution for a1 = {a1}")
    for j in range(1, n):
        zz[:, j] = cs[j] + Ls[j] @ b
    v2 = phi @ b
    return SinPath(z0, z1, float(a0), a1, b, T, t, zz, np.stack([v1, v2], axis=1))


def lemma71_bound(path: SinPath) -> np.ndarray:
    """The bounds `A (n,)` of Lemma 7.1: `|z_i(t) - z_i(0)| <= A_i` on [0, T]."""
    n = len(path.z0)
    T = path.T
    A = np.empty(n)
    A[0] = abs(path.a0 * T) + abs(path.a1 * T)
    A[1] = np.sum(np.abs(path.b * T))
    for k in range(2, n):  # A_{k+1} = (A_k + |z_k^0|) A_1, 1-based k >= 2
        A[k] = (A[k - 1] + abs(path.z0[k - 1])) * A[0]
    return A


@dataclass(frozen=True)
class SteerPath:
    """A feasible path of the car `(x, y, theta)` from a steering method.

    Attributes:
        poses: `(M, 3)` samples, the start first and the goal last.
        directions: `(M - 1,)` sign of the speed on each sample interval (+1 forward,
            -1 backward, 0 at rest).
        length: path length of the reference point (m).
        cusps: number of sign changes of the speed.
    """

    poses: np.ndarray
    directions: np.ndarray
    length: float
    cusps: int


def count_cusps(directions) -> int:
    """Sign changes in a sequence of +1 / -1 / 0 (zeros, rest, are skipped)."""
    d = np.asarray(directions)
    d = d[d != 0]
    return int(np.sum(d[1:] != d[:-1])) if len(d) > 1 else 0


def _rot(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def steer_sin_car(q0, q1, *, a1: float | None = None, samples: int = 257) -> SteerPath:
    """Sinusoidal steering of the car `(x, y, theta)` of §1.9 (unicycle kinematics).

    In the frame of `q0` (origin at its position, x axis along its heading) the
    chained coordinates are `z = (x, tan theta, y)`; the goal's heading must be
    within pi/2 of the start's. Host side. **Raises** `SteeringError` off the domain.
    """
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    dth = math.atan2(math.sin(q1[2] - q0[2]), math.cos(q1[2] - q0[2]))
    if abs(dth) >= math.pi / 2 * (1 - 1e-6):
        raise SteeringError(f"steer_sin_car: heading change {dth:.3f} rad is not within "
                            "pi/2 (outside the chained-form domain of the start's frame)")
    R = _rot(q0[2])
    p = R.T @ (q1[:2] - q0[:2])
    path = steer_sin([0.0, 0.0, 0.0], [p[0], math.tan(dth), p[1]], a1=a1, samples=samples)
    z = path.z
    xy = z[:, [0, 2]] @ R.T + q0[:2]
    th = q0[2] + np.arctan(z[:, 1])
    poses = np.concatenate([xy, th[:, None]], axis=1)
    v1 = path.v[:, 0]
    speed = v1 * np.sqrt(1 + z[:, 1] ** 2)  # v = v1 / cos(theta)
    vm = 0.5 * (speed[1:] + speed[:-1])
    directions = np.sign(vm).astype(int)
    directions[np.abs(vm) < 1e-15] = 0
    from scipy.integrate import simpson

    length = float(simpson(np.abs(speed), x=path.t))
    poses[-1] = [q1[0], q1[1], q0[2] + dth]
    return SteerPath(poses, directions, length, count_cusps(np.sign(v1)))


def reeds_shepp(q0, q1, r_min: float, *, step: float | None = None) -> SteerPath:
    """The Reeds–Shepp shortest path from `q0` to `q1` (`(x, y, theta)`) for the
    turning radius `r_min`, from the `rsplan` package, sampled every `step`
    (default `r_min / 20`). Host side.

    **Raises** `SteeringError` if `rsplan` is not installed.
    """
    try:
        from rsplan import planner
    except ImportError:  # pragma: no cover - exercised where rsplan is absent
        raise SteeringError("Reeds-Shepp steering needs the 'rsplan' package: "
                            'pip install "jaxfield[wheeled]"') from None
    r_min = float(r_min)
    if not r_min > 0:
        raise SteeringError(f"r_min must be > 0, got {r_min}")
    step = r_min / 20 if step is None else float(step)
    q0 = [float(v) for v in q0]
    q1 = [float(v) for v in q1]
    p = planner.path(tuple(q0), tuple(q1), r_min, 0.0, step)
    wps = p.waypoints()
    poses = np.array([[w.x, w.y, w.yaw] for w in wps], np.float64)
    dirs = np.array([w.driving_direction for w in wps], int)
    # waypoint i carries the direction of the segment it lies on: use the later end's
    directions = dirs[1:] if len(dirs) > 1 else np.zeros(0, int)
    if np.linalg.norm(poses[-1, :2] - q1[:2]) > 1e-6 * max(1.0, r_min) or len(poses) < 2:
        poses = np.concatenate([poses, [q1]], axis=0)
        directions = np.append(directions, dirs[-1] if len(dirs) else 0)
    poses[-1] = q1
    poses[:, 2] = np.unwrap(poses[:, 2])
    return SteerPath(poses, directions, float(p.total_length), count_cusps(directions))
