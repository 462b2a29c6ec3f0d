"""Discrete plan over the cell adjacency graph (host side, scipy.sparse.csgraph).

Every cell in the goal's component gets a successor (the next cell towards the
goal) and an exit face (the face shared with the successor). Cells in other
components are unreachable: their successor and exit face are -1.

Methods (`PLAN_METHODS`):

* `"geodesic"` (the default in 2-D, through `"auto"`): each cell exits through
  the face its shortest paths to the goal leave by (the area-weighted majority
  over sample points of the cell, from the exact geodesic distance of
  `jaxfield._geometry.geodesic`), kept a tree towards the goal;
* `"dijkstra"` (the default in other dimensions): Dijkstra over the cells with
  face-midpoint distances;
* `"bfs"`: fewest cells.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from ._geometry.complex import CellComplex
from ._geometry.geodesic import cell_samples, geodesic as _geodesic, path_exit_faces
from ._errors import PlanError

__all__ = ["Plan", "make_plan", "find_cell", "plan_anchors", "PLAN_METHODS"]

PLAN_METHODS = ("auto", "geodesic", "dijkstra", "bfs")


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
        cost: `(C,)` path cost to the goal (inf where unreachable): the path
            length through face midpoints ("dijkstra"), the number of cells
            ("bfs"), the largest geodesic distance among the cell's sample
            points ("geodesic").
        method: "geodesic", "dijkstra" or "bfs".
        geodesic: the `jaxfield.Geodesic` the plan was made from ("geodesic"),
            else None.
        anchor: `(C,)` ("geodesic") node of `geodesic` that the cell's shortest
            paths through its exit face head for (area-weighted majority; 0 =
            the goal), -1 where none; else None.
        exit_share: `(C,)` ("geodesic") the area share of the cell whose shortest
            paths leave through its exit face; else None.
    """

    goal: np.ndarray
    goal_cell: int
    successor: np.ndarray
    exit_face: np.ndarray
    reachable: np.ndarray
    cost: np.ndarray
    method: str
    geodesic: Any = None
    anchor: np.ndarray | None = None
    exit_share: np.ndarray | None = None

    @property
    def n_unreachable(self) -> int:
        return int((~self.reachable).sum())


def find_cell(cx: CellComplex, point: np.ndarray, tol: float = 0.0) -> int:
    """Index of the cell whose interior margin at `point` is largest, or -1 (host side)."""
    slack = cx.slack(np.asarray(point, dtype=np.float64).reshape(1, -1))[0]
    c = int(np.argmin(slack))
    return c if slack[c] <= tol else -1


def _face_graph(cx: CellComplex, goal, g: int, unit_weights: bool):
    n_cells = cx.n_cells
    centres = cx.centroids.copy()
    centres[g] = goal
    a, fa, b, fb = cx.interior_faces()
    mid = cx.face_centroids[cx.face_start[a] + fa]
    w = np.linalg.norm(centres[a] - mid, axis=1) + np.linalg.norm(mid - centres[b], axis=1)
    w = np.maximum(w, 1e-300)  # csgraph drops explicit zeros
    if unit_weights:
        w = np.ones_like(w)
    rows, cols, weights = np.concatenate([a, b]), np.concatenate([b, a]), np.concatenate([w, w])
    return sp.csr_matrix((weights, (rows, cols)), shape=(n_cells, n_cells))


def _exit_faces(cx: CellComplex, successor: np.ndarray) -> np.ndarray:
    exit_face = np.full(cx.n_cells, -1, dtype=np.int64)
    fc = cx.face_cell
    crossing = (successor[fc] >= 0) & (cx.face_neighbor == successor[fc])
    exit_face[fc[crossing]] = cx.face_local[crossing]
    return exit_face


def make_plan(cx: CellComplex, goal, method: str = "auto", *, geodesic=None) -> Plan:
    """Successors and exit faces for every cell connected to the goal's cell.

    `method="geodesic"` (what `"auto"` picks in 2-D): every cell exits through
    the face that its shortest paths to the goal leave by - for area-weighted
    sample points of the cell the shortest path heads straight for its anchor
    (the next bend, or the goal), and the face that segment leaves the cell
    through (around the anchor where the anchor is a corner of the cell) gets
    the point's weight; the face with the most weight wins. Cells whose winners
    would form a cycle (possible where a cell's paths split between faces) are
    re-attached to the neighbour already in the tree that carries the most of
    their weight, so the successors always form a tree towards the goal.
    `geodesic` may pass a ready `jaxfield.Geodesic` for this goal (any
    dimension; "face-points" in d > 2).

    `method="dijkstra"` (what `"auto"` picks in d > 2) weighs the step from
    cell a to its neighbour b through their shared face f as
    |centre(a) - mid(f)| + |mid(f) - centre(b)| (the goal stands in for the goal
    cell's centre), so the cell path follows short routes through face
    midpoints. `method="bfs"` minimises the number of cells.
    """
    if method not in PLAN_METHODS:
        raise ValueError(f"plan method must be one of {PLAN_METHODS}, got {method!r}")
    goal = np.asarray(goal, dtype=np.float64).reshape(-1)
    if goal.shape != (cx.dim,) or not np.all(np.isfinite(goal)):
        raise PlanError(f"goal must be a finite point of dimension {cx.dim}, got {goal.tolist()}")
    g = find_cell(cx, goal)
    if g < 0:
        raise PlanError(f"the goal {goal.tolist()} lies in no cell of the complex")
    if method == "auto":
        method = "geodesic" if cx.dim == 2 else "dijkstra"
    n_cells = cx.n_cells
    graph = _face_graph(cx, goal, g, unit_weights=method == "bfs")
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
    if method != "geodesic":
        return Plan(goal=goal, goal_cell=g, successor=successor, exit_face=_exit_faces(cx, successor),
                    reachable=reachable, cost=cost, method=method)
    geo = geodesic if geodesic is not None else _geodesic(cx, goal)
    if not np.allclose(geo.goal, goal) or geo.complex.n_cells != n_cells:
        raise PlanError("the geodesic passed to make_plan was built for another goal or complex")
    successor, anchor, share, gcost = _geodesic_tree(cx, geo, g, reachable, fallback=successor)
    return Plan(goal=goal, goal_cell=g, successor=successor, exit_face=_exit_faces(cx, successor),
                reachable=reachable, cost=np.where(reachable, gcost, np.inf), method="geodesic",
                geodesic=geo, anchor=anchor, exit_share=share)


def _geodesic_tree(cx: CellComplex, geo, g: int, reachable: np.ndarray, fallback: np.ndarray):
    """Successors from the shortest paths' exit faces (majority, kept a tree)."""
    C = cx.n_cells
    pts, cell, w = cell_samples(cx)
    dist, anc = geo.query(pts, cell)
    face = path_exit_faces(geo, pts, cell, anc)
    cost = np.zeros(C)
    np.maximum.at(cost, cell, np.where(np.isfinite(dist), dist, 0.0))
    rows = cx.face_start[cell] + np.maximum(face, 0)
    good = (face >= 0) & (cell != g) & (cx.face_neighbor[rows] >= 0)
    good &= reachable[np.maximum(cx.face_neighbor[rows], 0)]
    E = len(cx.face_offset)
    votes = np.bincount(rows[good], w[good], minlength=E)
    # the best-voted face of each cell (face rows are grouped by cell)
    best_vote = np.maximum.reduceat(votes, cx.face_start[:-1])
    is_best = (votes == best_vote[cx.face_cell]) & (votes > 0)
    best_row = np.full(C, -1, dtype=np.int64)
    hit = np.flatnonzero(is_best)
    best_row[cx.face_cell[hit[::-1]]] = hit[::-1]  # the first best row of each cell
    pref = np.where(best_row >= 0, cx.face_neighbor[np.maximum(best_row, 0)], fallback)
    pref[g] = -1
    pref[~reachable] = -1
    succ = _tree(cx, pref, votes, g, reachable)
    exit_face = _exit_faces(cx, succ)
    anchor, share = _majority_anchors(cx, exit_face, g, cell, w, face, anc, len(geo.nodes),
                                      _anchor_ends_exit(cx, geo, exit_face, cell, anc))
    return succ, anchor, share, cost


def _anchor_ends_exit(cx, geo, exit_face, cell, anc):
    """`(M,)` whether each sample's anchor is an end of its cell's exit face (2-D):
    its shortest path then touches the exit face, whichever face at that corner
    `path_exit_faces` labels it with (in a fan of thin cells around a corner the
    label follows the turn, not the tree, and the repaired cells had no anchor)."""
    out = np.zeros(len(cell), bool)
    if cx.dim != 2 or not getattr(geo, "exact", False):
        return out
    e = exit_face[cell]
    ok = (e >= 0) & (anc >= 0)
    r = cx.face_start[cell[ok]] + e[ok]
    A = geo.nodes[anc[ok]]
    tol = 1e-9 * (float(np.ptp(cx.vertex, axis=0).max()) or 1.0)
    near = lambda y: np.max(np.abs(A - y), axis=1) <= tol  # noqa: E731
    out[ok] = near(cx.vertex[r]) | near(cx.vertex[cx._next_vertex[r]])
    return out


def _majority_anchors(cx, exit_face, g, cell, w, face, anc, n_nodes, ends):
    """Each cell's anchor: the weighted majority among its samples whose shortest
    paths leave by its exit face, or whose anchor is an end of it (`ends`, from
    `_anchor_ends_exit`); -1 where none does; and their area share."""
    C = cx.n_cells
    exits = ((face == exit_face[cell]) & (face >= 0) & (anc >= 0)) | ends
    key = cell[exits].astype(np.int64) * (n_nodes + 1) + anc[exits]
    uk, inv = np.unique(key, return_inverse=True)
    wk = np.bincount(inv, w[exits])
    kc, ka = uk // (n_nodes + 1), uk % (n_nodes + 1)
    order = np.lexsort((-wk, kc))
    first = order[np.r_[True, kc[order][1:] != kc[order][:-1]]] if len(order) else order
    anchor = np.full(C, -1, dtype=np.int64)
    anchor[kc[first]] = ka[first]
    anchor[g] = 0
    total = np.bincount(cell, w, minlength=C)
    share = np.bincount(cell[exits], w[exits], minlength=C) / np.maximum(total, 1e-300)
    share[g] = 1.0
    return anchor, share


def plan_anchors(cx: CellComplex, plan: Plan):
    """`(geodesic, anchor (C,))` for any plan (host side): the geodesic plan's own,
    or, for a "dijkstra"/"bfs" plan (or one loaded from a file), a geodesic built
    for its goal and each cell's majority anchor among the sample points whose
    shortest paths leave by the plan's exit face (-1 where none does)."""
    if plan.geodesic is not None and plan.anchor is not None:
        return plan.geodesic, plan.anchor
    geo = _geodesic(cx, plan.goal)
    pts, cell, w = cell_samples(cx)
    _, anc = geo.query(pts, cell)
    face = path_exit_faces(geo, pts, cell, anc)
    anchor, _ = _majority_anchors(cx, plan.exit_face, plan.goal_cell, cell, w, face, anc, len(geo.nodes),
                                  _anchor_ends_exit(cx, geo, plan.exit_face, cell, anc))
    anchor[~plan.reachable] = -1
    return geo, anchor


def _tree(cx: CellComplex, pref: np.ndarray, votes: np.ndarray, g: int, reachable: np.ndarray):
    """Successors from the preferred ones, made a tree rooted at the goal cell.

    Cells whose preference chain reaches the goal keep it. The others (their
    chains enter a cycle) are re-attached one at a time: the cell adjacent to
    the tree that loses the least vote weight by exiting into its best tree
    neighbour is re-attached there, then every cell whose preference now reaches
    the tree follows.
    """
    C = cx.n_cells
    succ = pref.copy()
    in_tree = np.zeros(C, bool)
    in_tree[g] = True
    fc, nb = cx.face_cell, cx.face_neighbor
    own_vote = np.zeros(C)
    has = succ >= 0
    # vote weight of each cell's preferred face
    prow = np.flatnonzero((nb >= 0) & has[fc] & (nb == succ[fc]))
    own_vote[fc[prow]] = votes[prow]
    while True:
        # attach every cell whose preference chain reaches the tree
        while True:
            new = ~in_tree & reachable & (succ >= 0)
            new &= in_tree[np.maximum(succ, 0)]
            if not new.any():
                break
            in_tree |= new
        left = reachable & ~in_tree
        if not left.any():
            return np.where(reachable, succ, -1)
        # re-attach the cheapest cell next to the tree
        cand = left[fc] & (nb >= 0)
        cand &= in_tree[np.maximum(nb, 0)]
        rows = np.flatnonzero(cand)
        if len(rows) == 0:  # pragma: no cover - reachable cells always touch the tree
            raise PlanError("the geodesic plan could not connect every reachable cell")
        loss = own_vote[fc[rows]] - votes[rows]
        k = rows[int(np.argmin(loss))]
        c = fc[k]
        # take the best of this cell's tree neighbours
        mine = rows[fc[rows] == c]
        k = mine[int(np.argmax(votes[mine]))]
        succ[c] = nb[k]
        own_vote[c] = votes[k]
