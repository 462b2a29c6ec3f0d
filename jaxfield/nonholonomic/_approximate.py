"""Approximation of a collision-free holonomic path by feasible pieces (§5.3 / §1.9).

The holonomic path is a path in configuration space `(x, y, theta)` that ignores
the nonholonomic constraint: a turn in place from the start heading to the
field's heading, the integral curve of the smooth field (`jaxfield.rollout`) with
`theta` along its tangent, and a turn in place to the goal heading. (Or any path
given as poses, see [`approximate_holonomic`][].)

It is approximated by recursive subdivision: steer between the ends of a piece
(Reeds–Shepp or sinusoidal); if that path leaves the free space, or is off the
steering method's domain, split the piece at its middle and recurse. For a
small-time controllable system with a steering method that has the topological
property (paths between closer configurations stay closer: Lemma 7.1 for
`Steer_sin`, `d_RS(O, X) <= C (|x| + |y|^(1/2) + |theta|)` for Reeds–Shepp),
this terminates whenever the holonomic path has positive clearance. A recursion
depth limit turns a path without clearance into an `ApproximationError`.

The collision check is exact for the sampled polyline (shapely: the polyline is
inside the free space and its distance to the boundary is at least the robot's
radius); the samples are `step` apart, so the chord error is below
`step^2 / (8 r_min)`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field as dc_field
from typing import NamedTuple

import numpy as np
import shapely

from .._errors import JaxfieldError
from ._steering import SteeringError, SteerPath, count_cusps, reeds_shepp, steer_sin_car

__all__ = ["ApproximationError", "FeasiblePath", "holonomic_path", "approximate_holonomic",
           "approximate_path", "check_feasible", "Feasibility", "metric_complexity"]


class ApproximationError(JaxfieldError):
    """No feasible collision-free approximation was found (no clearance, bad input)."""


@dataclass(frozen=True)
class FeasiblePath:
    """A feasible, collision-free path of the car `(x, y, theta)`.

    Attributes:
        poses: `(M, 3)` samples (start first, goal last).
        directions: `(M - 1,)` sign of the speed on each sample interval.
        maneuvers: number of cusps (sign changes of the speed), joints included.
        length: length travelled by the reference point (m).
        pieces: number of steering pieces.
        holonomic: `(K, 3)` the holonomic path it approximates.
        seconds: wall time of the approximation (s).
        clearance: smallest distance of the sampled path to the obstacles (m).
    """

    poses: np.ndarray
    directions: np.ndarray
    maneuvers: int
    length: float
    pieces: int
    holonomic: np.ndarray
    seconds: float = 0.0
    clearance: float = math.inf
    info: dict = dc_field(default_factory=dict, compare=False)


class _Holonomic:
    """Piecewise-linear interpolation of poses `(K, 3)` by a parameter `s` in [0, 1]
    proportional to `|dx| + w |dtheta|` (theta unwrapped)."""

    def __init__(self, poses, w):
        p = np.asarray(poses, np.float64).copy()
        p[:, 2] = np.unwrap(p[:, 2])
        d = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) + w * np.abs(np.diff(p[:, 2]))
        keep = np.concatenate([[True], d > 0])
        p = p[keep]
        d = d[d > 0]
        if len(p) < 2:
            p = np.concatenate([p, p])
            d = np.array([1.0])
        self.poses = p
        s = np.concatenate([[0.0], np.cumsum(d)])
        self.s = s / s[-1]

    def __call__(self, s):
        return np.array([np.interp(s, self.s, self.poses[:, k]) for k in range(3)])


def holonomic_path(field, start_pose, goal_pose, *, dt: float = 0.02, steps: int = 20000,
                   save_every: int = 4, resample: float | None = None):
    """The holonomic path `(K, 3)`: turn in place at the start, the field's integral
    curve from the start's position to the goal (headings along its tangent), turn in
    place to the goal heading. **Raises** `ApproximationError` if the integral curve
    does not reach the goal within `steps`."""
    import jaxfield as jf

    start = np.asarray(start_pose, np.float64).reshape(3)
    goal = np.asarray(goal_pose, np.float64).reshape(3)
    g = np.asarray(field.goal, np.float64)
    if np.linalg.norm(goal[:2] - g) > 1e-6 * max(1.0, float(np.linalg.norm(g))):
        raise ApproximationError(f"goal pose position {goal[:2].tolist()} is not the field's "
                                 f"goal {g.tolist()}")
    for h in (dt, dt / 4):  # a trajectory can stall in a cell thinner than dt / 512
        r = jf.rollout(field, start[None, :2], dt=h, steps=steps, save_every=save_every,
                       goal_tol=0.02 * float(field.geometry.goal_radius))
        if bool(r.reached[0]):
            break
    xy = np.asarray(r.positions[0], np.float64)
    if not bool(r.reached[0]):
        raise ApproximationError(f"the field's integral curve from {start[:2].tolist()} did "
                                 f"not reach the goal in {steps} steps of {dt} (nor of {dt / 4})")
    k = int(r.steps_to_goal[0]) // save_every + 1
    xy = np.concatenate([xy[: k + 1], g[None]])
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    xy = xy[np.concatenate([[True], seg > 1e-12])]
    if resample is not None and len(xy) > 2:
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        m = max(2, int(cum[-1] / resample) + 1)
        u = np.linspace(0, cum[-1], m)
        xy = np.stack([np.interp(u, cum, xy[:, 0]), np.interp(u, cum, xy[:, 1])], 1)
    if len(xy) < 2:
        return np.stack([start, goal])
    d = np.diff(xy, axis=0)
    th = np.arctan2(d[:, 1], d[:, 0])
    th = np.concatenate([th, th[-1:]])
    th = np.unwrap(np.concatenate([[start[2]], th, [goal[2]]]))
    poses = np.concatenate([[start[:2]], xy, [goal[:2]]])
    return np.concatenate([poses, th[:, None]], axis=1)


class _Checker:
    """Exact check of sampled polylines against the free space (shapely, prepared)."""

    def __init__(self, env, radius):
        free = getattr(env, "free", env)
        self.free = free
        self.boundary = free.boundary
        shapely.prepare(self.free)
        shapely.prepare(self.boundary)
        self.radius = float(radius)

    def clearance(self, xy):
        line = shapely.LineString(xy) if len(xy) > 1 else shapely.Point(xy[0])
        if not self.free.contains(line) and not self.free.covers(line):
            return -1.0
        return float(shapely.distance(line, self.boundary))

    def ok(self, xy):
        line = shapely.LineString(xy) if len(xy) > 1 else shapely.Point(xy[0])
        if not self.free.covers(line):
            return False
        if self.radius <= 0:
            return True
        return not bool(shapely.dwithin(line, self.boundary, self.radius))


def _steer(method, q0, q1, r_min, step):
    if method == "reeds-shepp":
        return reeds_shepp(q0, q1, r_min, step=step)
    dist = float(np.linalg.norm(np.asarray(q1[:2]) - np.asarray(q0[:2])))
    samples = int(min(4097, max(129, 4 * dist / step))) | 1
    return steer_sin_car(q0, q1, samples=samples)


def approximate_holonomic(holonomic, env, *, steering: str = "reeds-shepp", r_min: float = 1.0,
                          radius: float = 0.0, step: float | None = None,
                          max_depth: int = 24, strategy: str = "bisect",
                          max_pieces: int = 200000) -> FeasiblePath:
    """Approximate the holonomic path `holonomic (K, 3)` by feasible pieces.

    `env`: an `Environment` or shapely polygon, the free space of the robot's
    *reference point* shrunk by nothing: the disc of `radius` must not touch its
    obstacles. `steering`: "reeds-shepp" (turning radius `r_min`) or "sinusoidal"
    (the car of §1.9, chained form in the frame of each piece's start). `strategy`:
    "bisect" (recursive subdivision at the middle, the scheme of §5.3) or "greedy"
    (from each configuration, the farthest point of the holonomic path reachable
    collision-free, by bisection on the path parameter: fewer pieces).
    Host side. **Raises** `ApproximationError` when a piece still collides at
    `max_depth` or more than `max_pieces` pieces are needed.
    """
    t0 = time.perf_counter()
    if steering not in ("reeds-shepp", "sinusoidal"):
        raise ApproximationError(f"steering must be 'reeds-shepp' or 'sinusoidal', got "
                                 f"{steering!r}")
    if strategy not in ("bisect", "greedy"):
        raise ApproximationError(f"strategy must be 'bisect' or 'greedy', got {strategy!r}")
    H = np.asarray(holonomic, np.float64)
    if H.ndim != 2 or H.shape[1] != 3 or len(H) < 2 or not np.all(np.isfinite(H)):
        raise ApproximationError(f"holonomic path must be finite poses (K >= 2, 3), got "
                                 f"{H.shape}")
    r_min = float(r_min)
    step = (r_min / 20 if steering == "reeds-shepp" else 0.02) if step is None else float(step)
    chk = _Checker(env, radius)
    if not chk.ok(H[:, :2]):
        raise ApproximationError("the holonomic path itself is not collision-free for a disc "
                                 f"of radius {radius}")
    path = _Holonomic(H, r_min if steering == "reeds-shepp" else 1.0)

    def attempt(sa, sb):
        try:
            sp = _steer(steering, path(sa), path(sb), r_min, step)
        except SteeringError:
            return None
        return sp if chk.ok(sp.poses[:, :2]) else None

    pieces: list[SteerPath] = []
    if strategy == "bisect":
        stack = [(0.0, 1.0, 0)]
        while stack:  # depth first, left to right
            sa, sb, depth = stack.pop()
            sp = attempt(sa, sb)
            if sp is not None:
                pieces.append(sp)
            elif depth >= max_depth:
                raise ApproximationError(
                    f"piece s in [{sa:.6g}, {sb:.6g}] still collides at depth {depth}: the "
                    "holonomic path has (almost) no clearance there")
            else:
                sm = 0.5 * (sa + sb)
                stack.append((sm, sb, depth + 1))
                stack.append((sa, sm, depth + 1))
            if len(pieces) > max_pieces:
                raise ApproximationError(f"more than {max_pieces} pieces needed")
    else:
        sa = 0.0
        min_ds = 2.0 ** -max_depth
        while sa < 1.0:
            sp = attempt(sa, 1.0)
            if sp is not None:
                pieces.append(sp)
                break
            lo, hi, best = sa, 1.0, None
            while hi - lo > max(min_ds, 1e-3 * (hi - sa)):
                mid = 0.5 * (lo + hi)
                cand = attempt(sa, mid)
                if cand is not None:
                    lo, best = mid, cand
                else:
                    hi = mid
            if best is None:
                raise ApproximationError(f"no collision-free piece from s = {sa:.6g}: the "
                                         "holonomic path has (almost) no clearance there")
            pieces.append(best)
            sa = lo
            if len(pieces) > max_pieces:
                raise ApproximationError(f"more than {max_pieces} pieces needed")
    poses = [pieces[0].poses]
    dirs = [pieces[0].directions]
    for p in pieces[1:]:
        q = p.poses.copy()
        # headings continue the previous piece's branch
        q[:, 2] += 2 * np.pi * np.round((poses[-1][-1, 2] - q[0, 2]) / (2 * np.pi))
        poses.append(q[1:])
        dirs.append(p.directions)
    poses = np.concatenate(poses)
    directions = np.concatenate(dirs)
    out = FeasiblePath(poses, directions, count_cusps(directions),
                       float(sum(p.length for p in pieces)), len(pieces), H,
                       time.perf_counter() - t0, chk.clearance(poses[:, :2]),
                       {"steering": steering, "r_min": r_min, "radius": float(radius),
                        "strategy": strategy})
    return out


def approximate_path(field, start_pose, goal_pose, *, steering: str = "reeds-shepp", env=None,
                     r_min: float = 1.0, radius: float = 0.0, step: float | None = None,
                     max_depth: int = 24, strategy: str = "bisect",
                     dt: float = 0.02) -> FeasiblePath:
    """A feasible collision-free path of the car from `start_pose` to `goal_pose`
    (`(x, y, theta)`; the goal's position is the field's goal) approximating the
    field's integral curve (see [`holonomic_path`][] and [`approximate_holonomic`][]).

    `env`: the map the robot's disc (radius `radius`) must not touch (default: the
    environment the field was built on). Build the field on the map inflated by
    more than `radius`, so the holonomic path has clearance.
    """
    if env is None:
        env = getattr(getattr(field, "info", None), "environment", None)
        if env is None:
            raise ApproximationError("pass env=: the field does not carry its environment")
    H = holonomic_path(field, start_pose, goal_pose, dt=dt)
    out = approximate_holonomic(H, env, steering=steering, r_min=r_min, radius=radius,
                                step=step, max_depth=max_depth, strategy=strategy)
    return out


class Feasibility(NamedTuple):
    """Result of [`check_feasible`][]."""

    lateral: float    #: largest |dx sin(theta) - dy cos(theta)| over sample intervals (m)
    slip: float       #: the same relative to the interval's length (a sine)
    curvature: float  #: largest |dtheta| / |dx| (inf for a turn in place)


def check_feasible(poses) -> Feasibility:
    """Check the nonholonomic constraint `x' sin(theta) - y' cos(theta) = 0` along
    sampled poses `(M, 3)`, theta taken at each interval's middle: `lateral` is the
    largest sideways displacement over a sample interval (0 for a feasible path up to
    the sampling error, O(h^3) for intervals of length h), `curvature` the largest
    `|dtheta| / |dx|` (at most `1 / r_min` for a car of turning radius `r_min`)."""
    P = np.asarray(poses, np.float64)
    d = np.diff(P[:, :2], axis=0)
    th = np.unwrap(P[:, 2])
    thm = 0.5 * (th[1:] + th[:-1])
    ds = np.linalg.norm(d, axis=1)
    moving = ds > 1e-12
    lat = np.abs(d[:, 0] * np.sin(thm) - d[:, 1] * np.cos(thm))
    slip = float(np.max(lat[moving] / ds[moving])) if moving.any() else 0.0
    dth = np.abs(np.diff(th))
    curv = np.where(moving, dth / np.where(moving, ds, 1.0), np.where(dth > 1e-12, np.inf, 0.0))
    return Feasibility(float(np.max(lat)) if len(lat) else 0.0, slip,
                       float(np.max(curv)) if len(curv) else 0.0)


def metric_complexity(holonomic, eps: float) -> float:
    """The metric complexity estimate of §1.9 for the car `X_1 = (cos, sin, 0)`,
    `X_2 = d/dtheta`: `eps^-2 int |det(X_1, X_2, T)| ds` along the holonomic path
    `(K, 3)` (T its unit tangent in `(x, y, theta)`, s its arc length there)."""
    H = np.asarray(holonomic, np.float64)
    d = np.diff(H, axis=0)
    d[:, 2] = np.diff(np.unwrap(H[:, 2]))
    thm = np.unwrap(H[:, 2])
    thm = 0.5 * (thm[1:] + thm[:-1])
    # det(X1, X2, dq) = cos(theta) dy - sin(theta) dx: the motion along the wheel axis
    det = np.cos(thm) * d[:, 1] - np.sin(thm) * d[:, 0]
    return float(np.sum(np.abs(det)) / eps ** 2)
