"""Geodesic (shortest-path) distance to one goal over a cell complex (host side).

Host side (numpy, scipy, shapely), nothing here is jitted. Build a `Geodesic`
once per goal with `geodesic(...)`; it answers `distance`, `anchor` and `path`
queries for many points.

**2-D: exact.** A shortest path among polygonal obstacles is a polyline that
bends only at reflex vertices of the free space (corners where the free angle
exceeds pi). The *nodes* are the goal and the reflex vertices of the complex
(a vertex of the complex, taken once per fan of cells around it: two obstacles
touching at a corner give two fans, neither reflex, so no path passes through
the touch point). A point's distance is `min_v d(v) + |x - v|` over the nodes v
that see it, and the minimising v is its **anchor** (the next bend of its
shortest path, or the goal).

Visibility is computed on the complex itself, by *triangular expansion*
(Bungiu et al. 2014) generalised to convex cells: a root r sends an angular
interval of rays through a face into the next cell; in a convex cell the rays
of the interval that leave through another face form a sub-interval, so each
(root, cell, interval) item yields one child per face it crosses, and every
vertex of the cell inside the interval is visible. Rays stop at the free-space
boundary. No shapely predicate is evaluated; each item costs O(faces of its
cell), vectorised over all items of a step.

A root only expands where a path can continue after bending at it: the
**shadow wedge** between the extension of the segment from its parent (the
last visibility segment) and the obstacle edge behind it (for the goal:
everywhere). A taut path through r leaves r inside that wedge, so every edge
of the shortest-path tree and every point's anchor is found. The wedge depends
on the parent, so the search runs as a continuous Dijkstra (label-correcting,
in sweeps): items are processed in order of a lower bound of the distance they
carry (`d(r)` plus the distance from r to the item's entry face), in batches
`sweep` wide, a node whose distance improves re-expands with its new wedge and
its stale items are dropped. What remains per cell is a table of
(root, interval) entries; a query scans its cell's entries.

**Any dimension: an approximation.** Nodes are points on every interior face
(the convex combinations of the face's vertices with weights in multiples of
`1 / refine`, so vertices, edge points and interior points), joined when they
lie on faces of one convex cell (the straight segment between them stays in
the cell); Dijkstra from the goal (scipy.sparse.csgraph). A point's distance
is `min d(v) + |x - v|` over the nodes on its cell's faces (and `|x - goal|` in
the goal cell). Every value is the length of a real path, so it is an upper
bound. Measured (`tests/test_geodesic.py`, `docs/field.md`), for points farther
than one median cell diameter from the goal, with `refine=4`: on the 2-D test
maps against the exact answer, relative error median <= 2 %, 95th percentile
<= 6 %; in 3-D prism worlds (boxes spanning the height, where the exact
distance is known from the 2-D one), median 10-13 %, 95th percentile <= 20 %
(the crossing points are a grid on each face; `refine=8` halves the error at
~10x the cost: edges grow as (faces x refine^(d-1))^2 per cell).
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field as dc_field
from itertools import combinations_with_replacement

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from .._errors import GoalError
from .complex import CellComplex, padded_faces

__all__ = ["Geodesic", "geodesic", "geodesic_distance", "GEODESIC_METHODS", "cell_samples",
           "path_exit_faces"]

GEODESIC_METHODS = ("auto", "exact", "face-points")

_TOL = 1e-12  # angular tolerance (cross products of unit vectors)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _ccw_angle(a, b):
    """`(M,)` the counter-clockwise angle in [0, 2 pi) from each row of a to b (2-D)."""
    return np.mod(np.arctan2(_cross(a, b), np.einsum("ij,ij->i", a, b)), 2 * np.pi)


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)


@dataclass(frozen=True, eq=False)
class Geodesic:
    """Shortest-path distances to one goal over a cell complex (host side, not jitted).

    Build it with [`geodesic`][jaxfield.geodesic]. Nodes are the goal (node 0)
    and the points where shortest paths may bend (2-D: the reflex vertices of
    the free space; any dimension: points on the faces).

    Attributes:
        complex: the `CellComplex` the distances are measured in.
        goal: `(d,)` the goal.
        goal_cell: the cell that contains the goal.
        nodes: `(R, d)` node 0 is the goal, then the bend points.
        node_distance: `(R,)` shortest-path length from each node to the goal
            (inf where unreachable).
        node_parent: `(R,)` the next node towards the goal (-1 for the goal and
            unreachable nodes).
        exact: True for the exact 2-D method.
        method: "exact" (2-D visibility on the complex) or "face-points".
        seconds: build time per stage.
        stats: sizes of the search (items expanded, entries kept, ...).
    """

    complex: CellComplex
    goal: np.ndarray
    goal_cell: int
    nodes: np.ndarray
    node_distance: np.ndarray
    node_parent: np.ndarray
    exact: bool
    method: str
    seconds: dict = dc_field(default_factory=dict)
    stats: dict = dc_field(default_factory=dict)
    # query tables, CSR by cell (exact: interval entries; face-points: node lists)
    _start: np.ndarray = dc_field(default=None, repr=False)
    _node: np.ndarray = dc_field(default=None, repr=False)
    _R: np.ndarray = dc_field(default=None, repr=False)
    _L: np.ndarray = dc_field(default=None, repr=False)
    _cache: dict = dc_field(default_factory=dict, repr=False)

    @property
    def dim(self) -> int:
        return int(self.complex.dim)

    @property
    def node_bisector(self) -> np.ndarray:
        """`(R, d)` unit direction into the free space halving each bend's free
        angle (2-D exact method; zero for the goal and for face points)."""
        b = self._cache.get("bisector")
        return np.zeros_like(self.nodes) if b is None else b

    # ---------------------------------------------------------------- location
    def locate(self, points) -> np.ndarray:
        """`(N,)` a cell containing each point (closed cells), -1 outside (host side)."""
        x = _as_points(points, self.dim)
        cx = self.complex
        out = np.full(len(x), -1, dtype=np.int64)
        finite = np.all(np.isfinite(x), axis=1)
        if cx.dim == 2:
            import shapely

            tree = self._cache.get("tree")
            if tree is None:
                tree = self._cache["tree"] = shapely.STRtree(cx.polygons())
            idx = np.flatnonzero(finite)
            pi, ci = tree.query(shapely.points(x[idx]), predicate="intersects")
            # keep the first (lowest) cell per point
            order = np.lexsort((ci, pi))
            pi, ci = pi[order], ci[order]
            first = np.r_[True, pi[1:] != pi[:-1]] if len(pi) else np.zeros(0, bool)
            out[idx[pi[first]]] = ci[first]
            return out
        scale = float(np.ptp(cx.vertex, axis=0).max()) or 1.0
        for lo in range(0, len(x), 4096):
            sl = slice(lo, lo + 4096)
            s = cx.slack(np.where(finite[sl, None], x[sl], 0.0))
            c = np.argmin(s, axis=1)
            ok = (s[np.arange(len(c)), c] <= 1e-9 * scale) & finite[sl]
            out[sl] = np.where(ok, c, -1)
        return out

    # ------------------------------------------------------------------ queries
    def query(self, points, cells=None):
        """`(distance (N,), anchor (N,))` for `points (N, d)` (host side).

        `anchor` is a node index (0 = the goal): the next bend of the point's
        shortest path (2-D), or the next face point (face-points method).
        Outside the complex: distance NaN, anchor -1; in a cell not connected
        to the goal: inf, -1. `cells` (optional) are the points' cells.
        """
        x = _as_points(points, self.dim)
        c = self.locate(x) if cells is None else np.asarray(cells, dtype=np.int64).reshape(-1)
        if c.shape != (len(x),):
            raise ValueError(f"cells must have shape ({len(x)},), got {c.shape}")
        dist = np.full(len(x), np.nan)
        anchor = np.full(len(x), -1, dtype=np.int64)
        inside = c >= 0
        dist[inside] = np.inf
        # the goal cell: the goal is visible from every point of it
        g = inside & (c == self.goal_cell)
        dist[g] = np.linalg.norm(x[g] - self.goal, axis=1)
        anchor[g] = 0
        rest = np.flatnonzero(inside & ~g)
        chunk = 4096
        for lo in range(0, len(rest), chunk):
            idx = rest[lo:lo + chunk]
            d, a = self._scan(x[idx], c[idx])
            dist[idx], anchor[idx] = d, a
        return dist, anchor

    def _scan(self, x, c):
        start, node = self._start, self._node
        counts = start[c + 1] - start[c]
        n = len(x)
        out_d = np.full(n, np.inf)
        out_a = np.full(n, -1, dtype=np.int64)
        some = np.flatnonzero(counts > 0)
        if len(some) == 0:
            return out_d, out_a
        x, c, counts = x[some], c[some], counts[some]
        m = len(some)
        gstart = np.cumsum(counts) - counts
        pt = np.repeat(np.arange(m), counts)
        e = np.arange(len(pt)) - np.repeat(gstart - start[c], counts)
        v = node[e]
        q = self.nodes[v]
        ux = x[pt, 0] - q[:, 0]
        if self.dim == 2:
            uy = x[pt, 1] - q[:, 1]
            nu = np.sqrt(ux * ux + uy * uy)
        else:
            nu = np.linalg.norm(x[pt] - q, axis=1)
        cand = self.node_distance[v] + nu
        if self.exact:
            R, L = self._R[e], self._L[e]
            ok = ((R[:, 0] * uy - R[:, 1] * ux >= -_TOL * nu)
                  & (ux * L[:, 1] - uy * L[:, 0] >= -_TOL * nu))
            cand = np.where(ok, cand, np.inf)
        best = np.minimum.reduceat(cand, gstart)
        # among the (near-)minimisers prefer the farthest node: on a collinear
        # run of nodes the real bend is the far one
        bp = best[pt]
        near = np.isfinite(cand) & (cand <= bp + 1e-12 * (1.0 + bp))
        score = np.where(near, nu, -1.0)
        smax = np.maximum.reduceat(score, gstart)
        hit = np.flatnonzero(near & (score == smax[pt]))
        first = hit[np.r_[True, pt[hit][1:] != pt[hit][:-1]]] if len(hit) else hit
        out_d[some[pt[first]]] = best[pt[first]]
        out_a[some[pt[first]]] = v[first]
        return out_d, out_a

    def distance(self, points, cells=None) -> np.ndarray:
        """`(N,)` shortest-path length from each point to the goal (NaN outside,
        inf where not connected to the goal)."""
        return self.query(points, cells)[0]

    def anchor_index(self, points, cells=None) -> np.ndarray:
        """`(N,)` node index of each point's anchor (0 = goal, -1 = none)."""
        return self.query(points, cells)[1]

    def anchor(self, points, cells=None) -> np.ndarray:
        """`(N, d)` each point's anchor: the next bend of its shortest path, or
        the goal where it sees the goal (NaN rows where there is none)."""
        a = self.query(points, cells)[1]
        out = np.full((len(a), self.dim), np.nan)
        out[a >= 0] = self.nodes[a[a >= 0]]
        return out

    def direction(self, points, cells=None) -> np.ndarray:
        """`(N, d)` unit direction of the shortest path at each point (towards
        its anchor; 0 at the goal, NaN where there is no path)."""
        x = _as_points(points, self.dim)
        a = self.anchor(x, cells)
        return _unit(a - x)

    def node_path(self, node: int) -> np.ndarray:
        """Node indices from `node` to the goal (node 0), following `node_parent`."""
        out = [int(node)]
        while out[-1] > 0:
            nxt = int(self.node_parent[out[-1]])
            if nxt < 0 or len(out) > len(self.nodes):
                return np.zeros(0, dtype=np.int64)
            out.append(nxt)
        return np.asarray(out, dtype=np.int64)

    def path(self, start) -> np.ndarray:
        """The shortest path from `start` to the goal as a `(k, d)` polyline
        (start, bends..., goal); `(0, d)` when there is none."""
        s = np.asarray(start, dtype=np.float64).reshape(1, -1)
        d, a = self.query(s)
        if a[0] < 0:
            return np.zeros((0, self.dim))
        chain = self.node_path(int(a[0]))
        if len(chain) == 0:
            return np.zeros((0, self.dim))
        pts = np.concatenate([s, self.nodes[chain]])
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 0]
        return pts[keep]


def _as_points(points, d):
    x = np.asarray(points, dtype=np.float64)
    if x.ndim == 1 and x.shape[0] == d:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != d:
        raise ValueError(f"points must have shape (N, {d}), got {x.shape}")
    return x


# ------------------------------------------------------------------ building


def _source(obj, goal):
    """(complex, goal) from a Field, an Environment, a shapely polygon or a CellComplex."""
    info = getattr(obj, "info", None)
    if info is not None and getattr(info, "complex", None) is not None:  # a Field
        cx = info.complex
        if goal is None:
            plan = getattr(info, "plan", None)
            goal = plan.goal if plan is not None else np.asarray(obj.goal)
        return cx, goal
    if isinstance(obj, CellComplex):
        if goal is None:
            raise GoalError("no goal: pass goal=... with a CellComplex")
        return obj, goal
    if hasattr(obj, "geom_type"):  # a shapely (Multi)Polygon
        from .env import Environment

        if goal is None:
            raise GoalError("no goal: pass goal=(x, y) with a bare polygon")
        obj = Environment(free=obj)
    if hasattr(obj, "free"):  # an Environment
        from .decompose import decompose_polygons

        if goal is None:
            goal = obj.goal
        if goal is None:
            raise GoalError("no goal: pass goal=(x, y) or give the environment a goal")
        env = obj if (obj.goal is not None and np.array_equal(obj.goal, goal)) else obj.with_goal(goal)
        cells = decompose_polygons(env.free, "convex", goal=env.goal)
        return CellComplex.from_polygons(cells, method="convex"), env.goal
    raise TypeError(f"expected a Field, an Environment, a shapely polygon or a CellComplex, "
                    f"got {type(obj).__name__}")


def geodesic(source, goal=None, *, method: str = "auto", refine: int = 4,
             sweep: float | None = None) -> Geodesic:
    """Build the shortest-path distance to `goal` over the free space (host side).

    `source`: a `Field` (its complex and goal), an `Environment` (decomposed
    "convex"; its goal unless `goal` is given), a shapely polygon (with `goal`)
    or a `CellComplex` (with `goal`). `method`: "exact" (2-D only: visibility on
    the complex, exact up to rounding), "face-points" (any dimension: Dijkstra
    over points on the faces, an upper bound; `refine` points per face edge)
    or "auto" (exact in 2-D, face points otherwise). `sweep`: width of a batch
    of the continuous Dijkstra (default: four median cell diameters; a knob
    for speed only, the result is exact for any value).

    Returns a `Geodesic` with `.distance(points)`, `.anchor(points)`,
    `.path(start)`.
    """
    if method not in GEODESIC_METHODS:
        raise ValueError(f"method must be one of {GEODESIC_METHODS}, got {method!r}")
    cx, goal = _source(source, goal)
    goal = np.asarray(goal, dtype=np.float64).reshape(-1)
    if goal.shape != (cx.dim,) or not np.all(np.isfinite(goal)):
        raise GoalError(f"goal must be a finite point of dimension {cx.dim}, got {goal.tolist()}")
    slack = cx.slack(goal[None])[0]
    g = int(np.argmin(slack))
    if slack[g] > 0:
        raise GoalError(f"the goal {goal.tolist()} lies in no cell of the complex")
    if method == "auto":
        method = "exact" if cx.dim == 2 else "face-points"
    if method == "exact":
        if cx.dim != 2:
            raise ValueError(f"the exact geodesic needs a 2-D complex, this one is {cx.dim}-D; "
                             "use method='face-points'")
        return _exact_2d(cx, goal, g, sweep)
    if int(refine) < 1:
        raise ValueError(f"refine must be >= 1, got {refine}")
    return _face_points(cx, goal, g, int(refine))


def geodesic_distance(source, points, goal=None, **kwargs) -> np.ndarray:
    """`(N,)` shortest-path length from each of `points (N, d)` to the goal
    (host side; NaN outside the free space, inf where not connected).

    `source` is a `Field`, an `Environment`, a shapely polygon (with `goal`)
    or a `CellComplex` (with `goal`); `kwargs` go to `geodesic`. To query many
    times, build the `Geodesic` once with `geodesic(...)`.
    """
    return geodesic(source, goal, **kwargs).distance(points)


# ----------------------------------------------------------- exact, 2-D


def _padded(cx: CellComplex):
    """Per-cell padded arrays of a 2-D complex: face start/end points, normals,
    offsets, neighbours, mask; face k of cell c runs from vertex k to k+1."""
    rows, valid, _, O = padded_faces(cx)
    P0 = cx.vertex[rows]
    P1 = cx.vertex[cx._next_vertex[rows]]
    N = cx.face_normal[rows]   # padded rows repeat a real normal (not zero)
    NB = np.where(valid, cx.face_neighbor[rows], -1)
    return dict(P0=P0, P1=P1, N=N, O=O, NB=NB, mask=valid, rows=rows)


def _fans(cx: CellComplex):
    """The fans of cells around each vertex of a 2-D complex.

    Returns per vertex row (one row per cell corner): fan label, the corner's
    angle, and per fan: angle sum, `e1` (direction of the outgoing boundary
    edge) and `e2` (of the incoming one, reversed), whether it has them.
    """
    V = cx.vertex
    E = len(V)
    cell = cx.face_cell
    cnt = cx.face_counts[cell]
    nxt = cx._next_vertex
    prv = cx.vertex_start[cell] + (cx.face_local - 1) % cnt
    a = V[nxt] - V
    b = V[prv] - V
    angle = np.arctan2(_cross(a, b), np.einsum("ij,ij->i", a, b))
    r = np.flatnonzero(cx.face_neighbor >= 0)
    row_m = cx.face_start[cx.face_neighbor[r]] + cx.face_neighbor_face[r]
    i = np.concatenate([r, nxt[r]])
    j = np.concatenate([nxt[row_m], row_m])
    graph = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(E, E)).tocsr()
    n_fans, label = csgraph.connected_components(graph, directed=False)
    total = np.bincount(label, angle, minlength=n_fans)
    e1 = np.zeros((n_fans, 2))
    e2 = np.zeros((n_fans, 2))
    n_out = np.bincount(label, cx.face_neighbor < 0, minlength=n_fans)
    n_in = np.bincount(label, cx.face_neighbor[prv] < 0, minlength=n_fans)
    out = cx.face_neighbor < 0
    e1[label[out]] = _unit(a[out])
    inn = cx.face_neighbor[prv] < 0
    e2[label[inn]] = _unit(b[inn])
    return dict(label=label, angle=angle, total=total, e1=e1, e2=e2,
                boundary=(n_out == 1) & (n_in == 1), a=a, b=b)


def _angle_from(e1, u, beta):
    """CCW angle from e1 to u in [0, 2 pi), small negative rounding mapped to 0."""
    th = np.arctan2(_cross(e1, u), np.einsum("...i,...i->...", e1, u))
    th = np.where(th < 0, th + 2 * np.pi, th)
    # directions a rounding error clockwise of e1 land just below 2 pi: fold them back
    wrap = th > 0.5 * (beta + 2 * np.pi)
    return np.where(wrap, th - 2 * np.pi, th)


def _rot(e1, th):
    c, s = np.cos(th), np.sin(th)
    return np.stack([c * e1[..., 0] - s * e1[..., 1], s * e1[..., 0] + c * e1[..., 1]], axis=-1)


#: the goal-independent tables of the exact search, per complex (`_exact_setup`)
_SETUP: "weakref.WeakKeyDictionary[CellComplex, dict]" = weakref.WeakKeyDictionary()


def _exact_setup(cx: CellComplex) -> dict:
    """What the exact search needs of the complex alone (the reflex fans, their
    corners' angular ranges, the cells' farthest corners), computed once per
    complex: a field re-goaled many times (`Field.with_goal`) searches the same
    cells again."""
    got = _SETUP.get(cx)
    if got is not None:
        return got
    P = _padded(cx)
    P0, mask = P["P0"], P["mask"]
    fans = _fans(cx)
    label = fans["label"]
    reflex = fans["boundary"] & (fans["total"] > np.pi + 1e-9)
    fan_ids = np.flatnonzero(reflex)
    n_nodes = 1 + len(fan_ids)
    fan_node = np.full(len(fans["total"]), -1, dtype=np.int64)
    fan_node[fan_ids] = 1 + np.arange(len(fan_ids))
    inc_node = fan_node[label]  # node at each corner row (-1: not a bend)
    first_row = np.full(len(fans["total"]), -1, dtype=np.int64)
    first_row[label[::-1]] = np.arange(len(label))[::-1]
    # node 0 (the goal) is filled in per search
    pos = np.concatenate([np.zeros((1, 2)), cx.vertex[first_row[fan_ids]]])
    e1 = np.concatenate([np.zeros((1, 2)), fans["e1"][fan_ids]])
    beta = np.concatenate([[2 * np.pi], fans["total"][fan_ids]])
    # corners of each node (CSR by node) with their angular range from e1
    rows = np.flatnonzero(inc_node >= 0)
    rows = rows[np.argsort(inc_node[rows], kind="stable")]
    inc_start = np.searchsorted(inc_node[rows], np.arange(n_nodes + 1))
    rn = inc_node[rows]
    th_r = _angle_from(e1[rn], fans["a"][rows], beta[rn])
    th_l = _angle_from(e1[rn], fans["b"][rows], beta[rn])
    # the farthest vertex of the cell from each corner (upper bounds: a corner sees its cell)
    Dv = np.linalg.norm(P0[:, :, None, :] - P0[:, None, :, :], axis=-1)
    Dv = np.where(mask[:, None, :], Dv, 0.0).max(axis=2)
    far_row = np.zeros(len(cx.vertex))
    far_row[P["rows"][mask]] = Dv[mask]
    out = dict(n_nodes=n_nodes, inc_node=inc_node, pos=pos, e1=e1, beta=beta, rows=rows,
               inc_start=inc_start, th_r=th_r, th_l=th_l, far_row=far_row,
               median_extent=float(np.median(np.linalg.norm(_cell_extent(P0, mask), axis=1))))
    for a in out.values():  # shared by every search on this complex
        if isinstance(a, np.ndarray):
            a.setflags(write=False)
    _SETUP[cx] = out
    return out


def _exact_2d(cx: CellComplex, goal, g: int, sweep) -> Geodesic:
    t_start = time.perf_counter()
    S = _exact_setup(cx)
    C = cx.n_cells
    n_nodes, inc_node, e1, beta = S["n_nodes"], S["inc_node"], S["e1"], S["beta"]
    rows, inc_start, th_r, th_l, far_row = (S[k] for k in ("rows", "inc_start", "th_r", "th_l",
                                                           "far_row"))
    pos = S["pos"].copy()
    pos[0] = goal
    # flat face rows: face k of a cell runs from its vertex k to k+1
    V0 = cx.vertex
    V1 = cx.vertex[cx._next_vertex]
    FN, FO, FNB = cx.face_normal, cx.face_offset, cx.face_neighbor
    fstart, fcount = cx.face_start, cx.face_counts
    scale = float(np.ptp(cx.vertex, axis=0).max()) or 1.0
    eps = 1e-12 * scale
    if sweep is None:
        sweep = 4.0 * S["median_extent"]
    sweep = float(sweep)
    t_setup = time.perf_counter()

    dist = np.full(n_nodes, np.inf)
    parent = np.full(n_nodes, -1, dtype=np.int64)
    version = np.zeros(n_nodes, dtype=np.int64)
    dist[0] = 0.0
    ub = np.full(C, np.inf)  # upper bound of the distance over each cell
    ub[g] = float(np.max(np.linalg.norm(cx.vertices[g] - goal, axis=1)))

    # active items: root, version, cell, R, L, key (a lower bound of what they carry)
    items = [np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
             np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)]
    entries = []  # (root, version, cell, R, L, lower bound)
    counters = dict(items=0, pruned=0, spawned=0, steps=0)

    def push(new):
        for k in range(6):
            items[k] = np.concatenate([items[k], new[k]])

    def spawn(w):
        """Initial items of nodes `w` (> 0) in their fans, inside their shadow wedges."""
        t = _unit(pos[w] - pos[parent[w]])
        th = _angle_from(e1[w], t, beta[w])
        b = beta[w]
        in1 = (th >= -1e-9) & (th <= b - np.pi + 1e-9)
        in2 = (th >= np.pi - 1e-9) & (th <= b + 1e-9)
        lo = np.where(in1, 0.0, th)
        hi = np.where(in1, th, b)
        ok = in1 | in2
        w, lo, hi = w[ok], lo[ok], hi[ok]
        if len(w) == 0:
            return
        counters["spawned"] += len(w)
        cnt = inc_start[w + 1] - inc_start[w]
        owner = np.repeat(np.arange(len(w)), cnt)
        k = np.repeat(inc_start[w] - (np.cumsum(cnt) - cnt), cnt) + np.arange(owner.size)
        lo2 = np.maximum(lo[owner], th_r[k])
        hi2 = np.minimum(hi[owner], th_l[k])
        keep = hi2 - lo2 >= -1e-12
        k, owner, lo2, hi2 = k[keep], owner[keep], lo2[keep], hi2[keep]
        ww = w[owner]
        R = _rot(e1[ww], lo2)
        L = _rot(e1[ww], np.maximum(hi2, lo2))
        push([ww, version[ww], cx.face_cell[rows[k]], R, L, dist[ww]])

    def relax(wn, D, root):
        if len(wn) == 0:
            return
        order = np.lexsort((D, wn))
        wn, D, root = wn[order], D[order], root[order]
        first = np.r_[True, wn[1:] != wn[:-1]]
        wn, D, root = wn[first], D[first], root[first]
        better = D < dist[wn] * (1 - 1e-13)
        wn, D, root = wn[better], D[better], root[better]
        if len(wn) == 0:
            return
        dist[wn] = D
        parent[wn] = root
        version[wn] += 1
        # a corner sees its whole cell: d(w) + the farthest vertex bounds the cell
        cnt = inc_start[wn + 1] - inc_start[wn]
        k = np.repeat(inc_start[wn] - (np.cumsum(cnt) - cnt), cnt) + np.arange(int(cnt.sum()))
        np.minimum.at(ub, cx.face_cell[rows[k]], np.repeat(D, cnt) + far_row[rows[k]])
        spawn(wn)

    # the goal sees its whole cell: children through every face, its corners' nodes
    fg = np.arange(fstart[g], fstart[g + 1])
    fg = fg[FNB[fg] >= 0]
    seg = _seg_dist(goal[None], V0[fg], V1[fg])
    push([np.zeros(len(fg), np.int64), np.zeros(len(fg), np.int64), FNB[fg],
          _unit(V0[fg] - goal), _unit(V1[fg] - goal), seg])
    rg = np.arange(fstart[g], fstart[g + 1])
    wg = inc_node[rg][inc_node[rg] >= 0]
    relax(wg, np.linalg.norm(pos[wg] - goal, axis=1), np.zeros(len(wg), np.int64))
    while len(items[0]):
        root, ver, cell, R, L, key = items
        live = ver == version[root]
        if not live.all():
            items[:] = [a[live] for a in items]
            root, ver, cell, R, L, key = items
            if len(root) == 0:
                break
        T = key.min() + sweep
        take = key <= T
        rest = ~take
        root_t, ver_t, cell_t, R_t, L_t = root[take], ver[take], cell[take], R[take], L[take]
        items[:] = [root[rest], ver[rest], cell[rest], R[rest], L[rest], key[rest]]
        counters["steps"] += 1
        m = len(root_t)
        counters["items"] += m
        # (item, face) pairs over the real faces of each item's cell
        cnt = fcount[cell_t]
        gs = np.cumsum(cnt) - cnt
        ii = np.repeat(np.arange(m), cnt)
        fr = np.repeat(fstart[cell_t] - gs, cnt) + np.arange(ii.size)
        d_r = dist[root_t]
        rx, ry = pos[root_t, 0][ii], pos[root_t, 1][ii]
        ax, ay = V0[fr, 0] - rx, V0[fr, 1] - ry
        bx, by = V1[fr, 0] - rx, V1[fr, 1] - ry
        na = np.sqrt(ax * ax + ay * ay)
        Rx, Ry, Lx, Ly = R_t[ii, 0], R_t[ii, 1], L_t[ii, 0], L_t[ii, 1]
        # vertex k (the face's start) inside the interval: visible
        va = (Rx * ay - Ry * ax >= -_TOL * na) & (ax * Ly - ay * Lx >= -_TOL * na)
        # distance from the root to each face segment; the cell's is their minimum
        ex, ey = bx - ax, by - ay
        ee = np.maximum(ex * ex + ey * ey, 1e-300)
        t = np.clip(-(ax * ex + ay * ey) / ee, 0.0, 1.0)
        sx, sy = ax + t * ex, ay + t * ey
        sd = np.sqrt(sx * sx + sy * sy)
        lb = d_r + np.minimum.reduceat(sd, gs)
        # an item whose every point is farther via its root than the cell's upper
        # bound is dominated there and beyond (its rays continue from this cell)
        alive = lb <= ub[cell_t] * (1 + 1e-12) + eps
        counters["pruned"] += int(m - alive.sum())
        inw = va | (na <= eps)
        full = np.minimum.reduceat(inw, gs) & alive
        if full.any():
            far = np.maximum.reduceat(na, gs)
            np.minimum.at(ub, cell_t[full], (d_r + far)[full])
        entries.append((root_t[alive], ver_t[alive], cell_t[alive], R_t[alive], L_t[alive],
                        lb[alive]))
        pa = alive[ii]
        wn = inc_node[fr]
        sel = np.flatnonzero(va & pa & (wn >= 0) & (na > eps))
        cand_w, cand_d, cand_r = wn[sel], d_r[ii[sel]] + na[sel], root_t[ii[sel]]
        # children through the faces the rays leave by
        nbr = FNB[fr]
        depth = FO[fr] - (FN[fr, 0] * rx + FN[fr, 1] * ry)
        kid = np.flatnonzero(pa & (nbr >= 0) & (depth > eps))
        if len(kid):
            ik = ii[kid]
            nb_ = np.sqrt(bx[kid] ** 2 + by[kid] ** 2)
            # a face end at the root itself (zero length) gives NaN: both tests
            # below are then False and the ray keeps its own bound
            with np.errstate(invalid="ignore", divide="ignore"):
                Ax, Ay = ax[kid] / na[kid], ay[kid] / na[kid]
                Bx, By = bx[kid] / nb_, by[kid] / nb_
            rx_, ry_, lx_, ly_ = Rx[kid], Ry[kid], Lx[kid], Ly[kid]
            useA = rx_ * Ay - ry_ * Ax > 0
            nRx, nRy = np.where(useA, Ax, rx_), np.where(useA, Ay, ry_)
            useB = Bx * ly_ - By * lx_ > 0
            nLx, nLy = np.where(useB, Bx, lx_), np.where(useB, By, ly_)
            wid = nRx * nLy - nRy * nLx
            ok = wid >= -_TOL
            kid, ik = kid[ok], ik[ok]
            ch = [root_t[ik], ver_t[ik], nbr[kid], np.stack([nRx[ok], nRy[ok]], 1),
                  np.stack([nLx[ok], nLy[ok]], 1), d_r[ik] + sd[kid]]
            # a ray through a vertex reaches the cells around it along zero-width
            # intervals; keep one copy of each
            thin = np.flatnonzero(wid[ok] <= 1e-9)
            if len(thin) > 1:
                kq = np.stack([ch[0][thin], ch[2][thin],
                               np.round(np.arctan2(ch[3][thin, 1], ch[3][thin, 0]) * 1e10).astype(np.int64),
                               np.round(np.arctan2(ch[4][thin, 1], ch[4][thin, 0]) * 1e10).astype(np.int64)], 1)
                _, uq = np.unique(kq, axis=0, return_index=True)
                keep = np.ones(len(kid), bool)
                keep[thin] = False
                keep[thin[uq]] = True
                ch = [a[keep] for a in ch]
            push(ch)
        relax(cand_w, cand_d, cand_r)
    t_search = time.perf_counter()

    # the query table: each root's entries from its last (final) expansion that
    # the final upper bounds do not dominate
    if entries:
        root_e, ver_e, cell_e, R_e, L_e, lb_e = (np.concatenate(z) for z in zip(*entries))
    else:
        root_e = ver_e = cell_e = np.zeros(0, np.int64)
        R_e = L_e = np.zeros((0, 2))
        lb_e = np.zeros(0)
    keep = ((ver_e == version[root_e]) & (_cross(R_e, L_e) > 1e-15) & np.isfinite(dist[root_e])
            & (lb_e <= ub[cell_e] * (1 + 1e-12) + eps))
    root_e, cell_e, R_e, L_e = root_e[keep], cell_e[keep], R_e[keep], L_e[keep]
    order = np.argsort(cell_e, kind="stable")
    root_e, cell_e, R_e, L_e = root_e[order], cell_e[order], R_e[order], L_e[order]
    start = np.searchsorted(cell_e, np.arange(C + 1))
    t_end = time.perf_counter()
    return Geodesic(
        complex=cx, goal=goal, goal_cell=g, nodes=pos, node_distance=dist, node_parent=parent,
        exact=True, method="exact",
        seconds=dict(setup=t_setup - t_start, search=t_search - t_setup, table=t_end - t_search,
                     total=t_end - t_start),
        stats=dict(nodes=int(n_nodes), entries=int(len(root_e)), sweep=sweep, **counters),
        _start=start, _node=root_e, _R=R_e, _L=L_e,
        _cache=dict(bisector=_rot(e1, 0.5 * beta) * (np.arange(n_nodes) > 0)[:, None]),
    )


def _seg_dist(p, a, b):
    """Distance from points p to segments [a, b] (broadcast)."""
    ab = b - a
    t = np.einsum("...i,...i->...", p - a, ab) / np.maximum(np.einsum("...i,...i->...", ab, ab), 1e-300)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)


def _cell_extent(P0, mask):
    big = np.where(mask[..., None], P0, np.nan)
    return np.nanmax(big, axis=1) - np.nanmin(big, axis=1)


# ------------------------------------------------------ face points, any d


def _face_points(cx: CellComplex, goal, g: int, refine: int) -> Geodesic:
    t0 = time.perf_counter()
    d = cx.dim
    a, fa, b, fb = cx.interior_faces()
    pts, owner = [], []
    weights = {}
    for face_id, (c, j) in enumerate(zip(a, fa)):
        fv = np.asarray(cx.face_vertices[c][j], dtype=np.float64)
        m = len(fv)
        W = weights.get(m)
        if W is None:
            combos = np.array(list(combinations_with_replacement(range(m), refine)))
            W = np.zeros((len(combos), m))
            np.add.at(W, (np.repeat(np.arange(len(combos)), refine), combos.ravel()), 1.0 / refine)
            weights[m] = W
        q = W @ fv
        q = np.unique(np.round(q, 12), axis=0)
        pts.append(q)
        owner.append(np.full(len(q), face_id))
    if pts:
        pts = np.concatenate(pts)
        owner = np.concatenate(owner)
    else:
        pts = np.zeros((0, d))
        owner = np.zeros(0, np.int64)
    n_nodes = 1 + len(pts)
    nodes = np.concatenate([goal[None], pts])
    node_face = np.concatenate([[-1], owner])
    # nodes of each cell: those on its interior faces (+ the goal in the goal cell)
    cells_of_face = np.stack([a, b], 1)  # (n_faces, 2)
    cn_cell = np.concatenate([cells_of_face[owner, 0], cells_of_face[owner, 1], [g]])
    cn_node = np.concatenate([np.arange(1, n_nodes), np.arange(1, n_nodes), [0]])
    order = np.lexsort((cn_node, cn_cell))
    cn_cell, cn_node = cn_cell[order], cn_node[order]
    start = np.searchsorted(cn_cell, np.arange(cx.n_cells + 1))
    # edges: every pair of nodes of one cell
    rows, cols = [], []
    for c in range(cx.n_cells):
        nn = cn_node[start[c]:start[c + 1]]
        if len(nn) > 1:
            i, j = np.triu_indices(len(nn), 1)
            rows.append(nn[i])
            cols.append(nn[j])
    if rows:
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        pair = np.unique(np.stack([rows, cols], 1), axis=0)
        rows, cols = pair[:, 0], pair[:, 1]
    else:
        rows = cols = np.zeros(0, np.int64)
    w = np.maximum(np.linalg.norm(nodes[rows] - nodes[cols], axis=1), 1e-300)
    graph = sp.csr_matrix((np.r_[w, w], (np.r_[rows, cols], np.r_[cols, rows])), shape=(n_nodes, n_nodes))
    t1 = time.perf_counter()
    dist, pred = csgraph.dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    parent = np.where(pred >= 0, pred, -1).astype(np.int64)
    parent[0] = -1
    t2 = time.perf_counter()
    return Geodesic(
        complex=cx, goal=goal, goal_cell=g, nodes=nodes, node_distance=dist, node_parent=parent,
        exact=False, method="face-points",
        seconds=dict(setup=t1 - t0, search=t2 - t1, total=t2 - t0),
        stats=dict(nodes=int(n_nodes), edges=int(len(rows)), refine=refine),
        _start=start, _node=cn_node, _cache=dict(node_face=node_face, faces=(a, fa, b, fb)),
    )


# -------------------------------------------------- what plans and fields read


def cell_samples(cx: CellComplex):
    """Area-weighted sample points of every cell (host side).

    2-D: three points in each triangle of a fan from the cell's first vertex, at
    barycentric (2/3, 1/6, 1/6) and its permutations, each weighing a third of
    the triangle's area. Other dimensions: the centroid and the midpoints
    between it and each vertex, equal weights. Returns `(points (M, d), cell
    (M,), weight (M,))`.
    """
    if cx.dim == 2:
        counts = np.diff(cx.vertex_start)
        nt = counts - 2
        cell = np.repeat(np.arange(cx.n_cells), nt)
        i = np.arange(nt.sum()) - np.repeat(np.cumsum(nt) - nt, nt) + 1
        v0 = cx.vertex[cx.vertex_start[cell]]
        v1 = cx.vertex[cx.vertex_start[cell] + i]
        v2 = cx.vertex[cx.vertex_start[cell] + i + 1]
        area = 0.5 * np.abs(_cross(v1 - v0, v2 - v0))
        bary = np.array([[4.0, 1.0, 1.0], [1.0, 4.0, 1.0], [1.0, 1.0, 4.0]]) / 6.0
        pts = np.einsum("kj,tjd->tkd", bary, np.stack([v0, v1, v2], 1)).reshape(-1, 2)
        return pts, np.repeat(cell, 3), np.repeat(area / 3.0, 3)
    counts = np.diff(cx.vertex_start)
    owner = np.repeat(np.arange(cx.n_cells), counts)
    cen = cx.centroids
    pts = np.concatenate([cen, 0.5 * (cx.vertex + cen[owner])])
    cell = np.concatenate([np.arange(cx.n_cells), owner])
    return pts, cell, np.ones(len(cell))


def path_exit_faces(geo: Geodesic, points, cells, anchors) -> np.ndarray:
    """`(M,)` the local face of its cell through which each point's shortest path
    leaves the cell, -1 where it has none (no anchor, or the goal's cell).

    2-D: the face the segment to the anchor crosses; where the anchor is a
    corner of the cell, the face at that corner on the side the path turns
    towards (away from the obstacle at the corner; ties: the outward normal that
    best matches the direction from the anchor to its parent). Face points: the
    face that holds the anchor.
    """
    cx = geo.complex
    x = np.asarray(points, dtype=np.float64)
    cells = np.asarray(cells, dtype=np.int64)
    anchors = np.asarray(anchors, dtype=np.int64)
    out = np.full(len(x), -1, dtype=np.int64)
    ok = np.flatnonzero((anchors >= 0) & (cells >= 0) & (cells != geo.goal_cell))
    if len(ok) == 0:
        return out
    if not geo.exact:
        nf = geo._cache["node_face"][anchors[ok]]
        a, fa, b, fb = geo._cache["faces"]
        c = cells[ok]
        good = nf >= 0
        local = np.where(c == a[np.maximum(nf, 0)], fa[np.maximum(nf, 0)], fb[np.maximum(nf, 0)])
        out[ok[good]] = local[good]
        return out
    c = cells[ok]
    xa = x[ok]
    A = geo.nodes[anchors[ok]]
    par = geo.node_parent[anchors[ok]]
    q = np.where((par >= 0)[:, None], geo.nodes[np.maximum(par, 0)] - A, 0.0)
    cnt = cx.face_counts[c]
    gs = np.cumsum(cnt) - cnt
    ii = np.repeat(np.arange(len(c)), cnt)
    fr = np.repeat(cx.face_start[c] - gs, cnt) + np.arange(ii.size)
    # offsets from each face's first vertex (a 2-D face row is its first
    # vertex's row), not `face_offset - n . x`: far from the origin that
    # difference of two large numbers moved t = 1 (the anchor at a corner of
    # the cell) off the corner test below
    n, y0 = cx.face_normal[fr], cx.vertex[fr]
    dirv = A[ii] - xa[ii]
    den = np.einsum("ij,ij->i", n, dirv)
    num = np.einsum("ij,ij->i", n, y0 - xa[ii])
    t = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.inf)
    interior = cx.face_neighbor[fr] >= 0
    scale = float(np.ptp(cx.vertex, axis=0).max()) or 1.0
    # the crossing: smallest t; on a tie (through a vertex) an interior face, then
    # the face the segment meets most squarely
    key = np.where(np.isfinite(t), t, np.inf)
    tmin = np.minimum.reduceat(key, gs)
    tie = key <= tmin[ii] + 1e-12
    score = np.where(tie, interior * 2.0 + den / np.maximum(np.linalg.norm(dirv, axis=1), 1e-300), -np.inf)
    smax = np.maximum.reduceat(score, gs)
    pick = np.flatnonzero(tie & (score == smax[ii]))
    pick = pick[np.r_[True, ii[pick][1:] != ii[pick][:-1]]]
    face_cross = cx.face_local[fr[pick]]
    res = np.full(len(c), -1, dtype=np.int64)
    res[ii[pick]] = face_cross
    # anchor on the cell's boundary (a corner): the face there the path turns to.
    # From the cell's wedge at the corner the path turns to its next leg the way
    # that does not cross the obstacle (opposite the corner's free-angle bisector):
    # turning counter-clockwise it leaves by the face that ends at the corner, else
    # by the one that starts there. The best-matching normal alone picked the
    # other face in a thin fan cell whose wedge points away from the next leg, and
    # two such cells preferred each other (a cycle the plan had to break)
    at_corner = tmin >= 1.0 - 1e-9
    on = np.abs(np.einsum("ij,ij->i", n, A[ii] - y0)) <= 1e-9 * scale
    turn = np.einsum("ij,ij->i", n, q[ii])
    m_ = cx.centroids[c] - A
    ob = -geo.node_bisector[anchors[ok]]
    ccw = _ccw_angle(m_, ob) > _ccw_angle(m_, q)
    usable = (par >= 0) & np.any(ob != 0, axis=1)
    ends_here = np.max(np.abs(cx.vertex[cx._next_vertex[fr]] - A[ii]), axis=1) <= 1e-9 * scale
    side = usable[ii] & (ends_here == ccw[ii])
    score2 = np.where(on & at_corner[ii], interior * 4.0 + side * 2.0
                      + turn / np.maximum(np.linalg.norm(q[ii], axis=1), 1e-300), -np.inf)
    s2 = np.maximum.reduceat(score2, gs)
    pick2 = np.flatnonzero(np.isfinite(score2) & (score2 == s2[ii]))
    if len(pick2):
        pick2 = pick2[np.r_[True, ii[pick2][1:] != ii[pick2][:-1]]]
        res[ii[pick2]] = cx.face_local[fr[pick2]]
    res[at_corner & ~np.isfinite(s2)] = -1
    out[ok] = res
    return out
