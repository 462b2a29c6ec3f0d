"""A slow, obvious NumPy reference of the field (loops over faces), float64.

It re-derives every quantity from the CellComplex and Plan (host data) and
reads from the packed field only the parameter values (attractors and face
vectors, through the face-slot map), so it checks the kernel, the padding and
the goal-cell weighting independently.
"""

import math

import numpy as np


def lam(s):
    return math.exp(-1.0 / s) / s if s > 0 else 0.0


def bump(s):
    if s <= 0:
        return 0.0
    if s >= 1:
        return 1.0
    return lam(s) / (lam(s) + lam(1.0 - s))


def unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.zeros_like(v)


def field_vector(field, x, c):
    """V(x) for x in cell c, the slow way."""
    cx, plan = field.info.complex, field.info.plan
    geom, params = field.geometry, field.params
    if c < 0 or not plan.reachable[c]:
        return np.full(cx.dim, np.nan)
    x = np.asarray(x, dtype=np.float64)
    goal = plan.goal
    is_goal = c == plan.goal_cell
    rho = []
    for j in range(len(cx.offsets[c])):
        d = cx.offsets[c][j] - cx.normals[c][j] @ x
        if is_goal:
            d = d / (cx.offsets[c][j] - cx.normals[c][j] @ goal)
        rho.append(max(d, 0.0))
    i = int(np.argmin(rho))
    prod = 1.0
    for j in range(len(rho)):
        if j == i:
            continue
        den = rho[j] + rho[i]
        prod *= (rho[j] - rho[i]) / den if den > 0 else 0.0
    b = bump(1.0 - prod)
    vf = np.asarray(params.face_vectors, np.float64)[int(geom.face_slot[c, i])]
    target = goal if is_goal else np.asarray(params.attractor, np.float64)[c]
    v = unit((1 - b) * vf + b * unit(target - x))
    if is_goal:
        r = float(geom.goal_radius)
        t = np.linalg.norm(goal - x) / r
        bt = bump(t)
        v = v * (bt + (1 - bt) * 2 * t / math.sqrt(1 + 4 * t * t))
    return v


def locate(field, x):
    """Brute force over every cell: the most interior one within tol; -1 if none."""
    cx = field.info.complex
    tol = float(field.geometry.locate_tol)
    slack = [np.max(cx.normals[c] @ x - cx.offsets[c]) for c in range(cx.n_cells)]
    c = int(np.argmin(slack))
    return c if slack[c] <= tol else -1
