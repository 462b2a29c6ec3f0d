"""Discrete plan over the cell adjacency graph (host side, scipy.sparse.csgraph).

Every cell in the goal's component gets a successor (the next cell towards the
goal) and an exit face (the face shared with the successor). Cells in other
components are unreachable: their successor and exit face are -1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from ._geometry.complex import CellComplex
from ._errors import PlanError

__all__ = ["Plan", "make_plan", "find_cell"]

PLAN_METHODS = ("dijkstra", "bfs")


@dataclass(frozen=True, eq=False)
class Plan:
    """The discrete plan (host side).

    Attributes:
        goal: `(d,)` goal point.
        goal_cell: index of the cell that strictly contains the goal.
        successor: `(C,)` next cell towards the goal; -1 for the goal cell and
            for unreachable cells.
        exit_face: `(C,)` index (in the cell's own face list) of the face shared
            with the successor; -1 for the goal cell and unreachable cells.
        reachable: `(C,)` bool, the cell is connected to the goal cell.
        cost: `(C,)` path cost to the goal (inf where unreachable).
        method: "dijkstra" or "bfs".
    """

    goal: np.ndarray
    goal_cell: int
    successor: np.ndarray
    exit_face: np.ndarray
    reachable: np.ndarray
    cost: np.ndarray
    method: str

    @property
    def n_unreachable(self) -> int:
        return int((~self.reachable).sum())


def find_cell(cx: CellComplex, point: np.ndarray, tol: float = 0.0) -> int:
    """Index of the cell whose interior margin at `point` is largest, or -1 (host side)."""
    slack = cx.slack(np.asarray(point, dtype=np.float64).reshape(1, -1))[0]
    c = int(np.argmin(slack))
    return c if slack[c] <= tol else -1


def make_plan(cx: CellComplex, goal, method: str = "dijkstra") -> Plan:
    """Successors and exit faces for every cell connected to the goal's cell.

    `method="dijkstra"` weighs the step from cell a to its neighbour b through
    their shared face f as |centre(a) - mid(f)| + |mid(f) - centre(b)| (the goal
    stands in for the goal cell's centre), so the cell path follows short
    routes through face midpoints. `method="bfs"` minimises the number of cells.
    """
    if method not in PLAN_METHODS:
        raise ValueError(f"plan method must be one of {PLAN_METHODS}, got {method!r}")
    goal = np.asarray(goal, dtype=np.float64).reshape(-1)
    if goal.shape != (cx.dim,) or not np.all(np.isfinite(goal)):
        raise PlanError(f"goal must be a finite point of dimension {cx.dim}, got {goal.tolist()}")
    g = find_cell(cx, goal)
    if g < 0:
        raise PlanError(f"the goal {goal.tolist()} lies in no cell of the complex")
    n_cells = cx.n_cells
    centres = cx.centroids.copy()
    centres[g] = goal
    a, fa, b, fb = cx.interior_faces()
    mid = cx.face_centroids[cx.face_start[a] + fa]
    w = np.linalg.norm(centres[a] - mid, axis=1) + np.linalg.norm(mid - centres[b], axis=1)
    w = np.maximum(w, 1e-300)  # csgraph drops explicit zeros
    rows, cols, weights = np.concatenate([a, b]), np.concatenate([b, a]), np.concatenate([w, w])
    if method == "bfs":
        weights = np.ones_like(weights)
    graph = sp.csr_matrix((weights, (rows, cols)), shape=(n_cells, n_cells))
    if method == "bfs":
        order, pred = csgraph.breadth_first_order(
            graph, g, directed=False, return_predecessors=True
        )
        cost = np.full(n_cells, np.inf)
        cost[g] = 0.0
        for c in order[1:]:  # BFS order: a predecessor is always costed first
            cost[c] = cost[pred[c]] + 1.0
    else:
        cost, pred = csgraph.dijkstra(graph, directed=False, indices=g, return_predecessors=True)
    successor = np.where(pred >= 0, pred, -1).astype(np.int64)
    successor[g] = -1
    reachable = np.isfinite(cost)
    exit_face = np.full(n_cells, -1, dtype=np.int64)
    fc = cx.face_cell
    crossing = (successor[fc] >= 0) & (cx.face_neighbor == successor[fc])
    exit_face[fc[crossing]] = cx.face_local[crossing]
    return Plan(
        goal=goal,
        goal_cell=g,
        successor=successor,
        exit_face=exit_face,
        reachable=reachable,
        cost=cost,
        method=method,
    )
