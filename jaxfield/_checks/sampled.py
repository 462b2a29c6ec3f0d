"""Sampling checks of a field (host-side driver around the jitted rollout).

`check_field` rolls the field out from many starts and measures what `certify`
cannot state exactly: success, collisions of every saved state and every chord
between saved states, clearance, turning rate, and the continuity defect across
the faces the plan crosses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._field.evaluate import evaluate, locate
from .._field.types import Field
from .._rollout import rollout

__all__ = ["FieldCheck", "check_field", "free_space"]


@dataclass(frozen=True)
class FieldCheck:
    """Sampling checks of `check_field` (beside the exact `certify`).

    Attributes:
        n: number of starts.
        success_rate: fraction of starts that reached the goal within `steps`.
        collisions: trajectories with a saved point outside the free space or a
            segment between saved points leaving it (shapely, exact geometry).
        min_clearance: smallest distance of a saved point to the free space's boundary.
        max_turning_rate: largest turning rate |d theta / dt| (rad per unit time)
            between consecutive steps, outside the goal's decay ball.
        turning_rate_p99: its 99th percentile.
        continuity_defect: largest |V_a - V_b| between the two cells' fields at
            points of the faces the plan crosses (0 for a continuous field).
        not_reached: indices of the starts that did not reach the goal.
    """

    n: int
    success_rate: float
    collisions: int
    min_clearance: float
    max_turning_rate: float
    turning_rate_p99: float
    continuity_defect: float
    not_reached: tuple

    @property
    def ok(self) -> bool:
        return self.success_rate == 1.0 and self.collisions == 0

    def __str__(self) -> str:
        return (f"check_field: {self.n} starts, success {100 * self.success_rate:.1f} %, "
                f"{self.collisions} collisions, min clearance {self.min_clearance:.4g}, "
                f"max turning rate {self.max_turning_rate:.4g} rad/s (p99 {self.turning_rate_p99:.4g}), "
                f"continuity defect {self.continuity_defect:.2e}")


def free_space(field: Field):
    """The free space of a 2-D field (shapely): its environment's, else the union of its cells."""
    import shapely

    env = field.info.environment
    if env is not None and getattr(env, "free", None) is not None:
        return env.free
    return shapely.union_all(field.info.complex.polygons())


def _face_points(cx, c, j, k):
    """k points of face j of cell c: on the segment in 2-D, else the centroid and
    midpoints between it and the face's vertices (all on the face: it is convex)."""
    fv = np.asarray(cx.face_vertices[c][j], dtype=np.float64)
    if fv.shape[1] == 2:
        t = np.linspace(0.1, 0.9, k)
        return (1 - t)[:, None] * fv[0] + t[:, None] * fv[-1]
    m = fv.mean(0)
    pts = [m] + [0.5 * (m + v) for v in fv[: k - 1]]
    return np.asarray(pts)


def check_field(field: Field, n: int = 500, *, seed: int = 0, starts=None, dt: float = 0.02,
                steps: int = 4000, face_points: int = 5, is_free=None) -> FieldCheck:
    """Sampling checks: roll out from `n` random starts in the free space (or
    the given `starts`) and report success, collisions, clearance, turning rate
    and continuity defects across the crossed faces.

    Collisions: in 2-D by shapely against the environment's free space (exact
    geometry: every saved point and every segment between saved points). In
    d > 2 by `is_free(points (M, d)) -> (M,) bool` when given (the user's exact
    checker), else by the complex itself (exact for box worlds and
    arrangements: a point is free iff some cell holds it); every saved point and
    every chord midpoint is tested (cell membership by exact face tests of the
    bucket grid's candidate cells). `min_clearance` is exact in 2-D (distance to
    the free space's boundary); in d > 2 it is NaN (no exact distance to a
    polytope union is computed). Host-side driver around the jitted `rollout`
    and `evaluate`.
    """
    d = field.dim
    cx = field.info.complex
    rng = np.random.default_rng(seed)
    if d == 2:
        import shapely

        free = free_space(field)
        shapely.prepare(free)

        def free_points(q):
            return shapely.intersects_xy(free, q[:, 0], q[:, 1])
        lo, hi = np.asarray(shapely.bounds(free)).reshape(2, 2)
    else:
        if cx is None:
            raise ValueError("check_field needs the field's cell complex (field.info.complex)")

        def in_cells(q):  # exact slack tests of the grid's candidate cells
            return np.asarray(locate(field, q.astype(field.dtype)))

        def free_points(q):
            if is_free is not None:
                return np.asarray(is_free(q), bool)
            return in_cells(q) >= 0
        lo, hi = cx.bounds
    if starts is None:
        pts = []
        while sum(len(p) for p in pts) < n:
            q = lo + (hi - lo) * rng.random((4 * n, d))
            if d > 2:  # starts must lie in a cell connected to the goal (one location)
                c = in_cells(q)
                keep = (c >= 0) & field.info.plan.reachable[np.maximum(c, 0)]
                if is_free is not None:
                    keep &= np.asarray(is_free(q), bool)
            else:
                keep = free_points(q)
            pts.append(q[keep])
        starts = np.concatenate(pts)[:n]
    starts = np.asarray(starts, dtype=np.float64)
    r = rollout(field, starts, dt=dt, steps=steps)
    P = np.asarray(r.positions, dtype=np.float64)
    reached = np.asarray(r.reached)
    finite = np.all(np.isfinite(P), axis=(1, 2))
    Pf = np.where(np.isfinite(P), P, 0.0)
    flat = Pf[finite].reshape(-1, d)
    inside = free_points(Pf.reshape(-1, d)).reshape(P.shape[:2]).all(axis=1)
    if d == 2:
        covered = shapely.covered_by(shapely.linestrings(Pf), free)
        clearance = (float(np.min(shapely.distance(free.boundary, shapely.points(flat))))
                     if len(flat) else np.nan)
    else:
        mid = 0.5 * (Pf[:, 1:] + Pf[:, :-1])
        covered = free_points(mid.reshape(-1, d)).reshape(mid.shape[:2]).all(axis=1)
        clearance = np.nan
    collisions = int(np.sum(~(finite & inside & covered)))
    # turning rate from consecutive steps, away from the goal's decay ball
    V = np.diff(Pf, axis=1) / dt
    speed = np.linalg.norm(V, axis=-1)
    far = np.linalg.norm(Pf[:, :-1] - np.asarray(field.goal), axis=-1) > float(field.geometry.goal_radius)
    use = (speed[:, :-1] > 0.5) & (speed[:, 1:] > 0.5) & far[:, 1:]
    cosang = np.einsum("ntd,ntd->nt", V[:, :-1], V[:, 1:]) / np.maximum(speed[:, :-1] * speed[:, 1:], 1e-300)
    rate = np.arccos(np.clip(cosang, -1, 1))[use] / dt
    # continuity across the crossed faces
    plan = field.info.plan
    c = np.flatnonzero(plan.exit_face >= 0)
    defect = 0.0
    if len(c):
        parts = [_face_points(cx, k, plan.exit_face[k], face_points) for k in c]
        pts = np.concatenate(parts)
        ca = np.repeat(c, [len(p) for p in parts])
        cb = plan.successor[ca]
        va = np.asarray(evaluate(field, pts, cells=ca))
        vb = np.asarray(evaluate(field, pts, cells=cb))
        defect = float(np.nanmax(np.linalg.norm(va - vb, axis=1)))
    return FieldCheck(
        n=len(starts),
        success_rate=float(reached.mean()),
        collisions=collisions,
        min_clearance=clearance,
        max_turning_rate=float(rate.max()) if rate.size else 0.0,
        turning_rate_p99=float(np.percentile(rate, 99)) if rate.size else 0.0,
        continuity_defect=defect,
        not_reached=tuple(int(i) for i in np.flatnonzero(~reached)),
    )
