"""Exact shortest paths in a polygonal free space by the visibility graph
(shapely for visibility, scipy.sparse.csgraph for Dijkstra).

A shortest path among polygonal obstacles is a polyline whose inner vertices are
reflex vertices of the free space (vertices where the free space's interior
angle exceeds pi), so those are the graph's nodes; two nodes are joined when the
segment between them is covered by the free space. One Dijkstra from the goal
gives every node's distance to it; a start's shortest length is then the
minimum of the direct segment (if visible) and `|s - v| + dist(v)` over the
nodes v it sees.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra


def _reflex_vertices(free) -> np.ndarray:
    polys = list(getattr(free, "geoms", [free]))
    out = []
    for poly in polys:
        poly = shapely.geometry.polygon.orient(poly, 1.0)  # exterior ccw, holes cw
        for ring in [poly.exterior, *poly.interiors]:
            v = np.asarray(ring.coords)[:-1]
            e_in, e_out = v - np.roll(v, 1, axis=0), np.roll(v, -1, axis=0) - v
            # with the free space on the left of every ring, a reflex vertex turns right
            turn = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
            out.append(v[turn < 0])
    return np.concatenate(out) if out else np.zeros((0, 2))


class ShortestPaths:
    """Shortest path lengths to one goal from many starts in `free` (shapely)."""

    def __init__(self, free, goal, chunk: int = 200_000):
        self.free = free
        shapely.prepare(free)
        self.goal = np.asarray(goal, np.float64)
        nodes = _reflex_vertices(free)
        self.nodes = nodes
        V = len(nodes)
        i, j = np.triu_indices(V, 1)
        vis = np.zeros(len(i), bool)
        for lo in range(0, len(i), chunk):
            seg = np.stack([nodes[i[lo:lo + chunk]], nodes[j[lo:lo + chunk]]], axis=1)
            vis[lo:lo + chunk] = shapely.covers(free, shapely.linestrings(seg))
        i, j = i[vis], j[vis]
        w = np.linalg.norm(nodes[i] - nodes[j], axis=1)
        gvis = self._visible(self.goal)
        gi = np.flatnonzero(gvis)
        gw = np.linalg.norm(nodes[gi] - self.goal, axis=1)
        # node V is the goal
        rows = np.concatenate([i, j, gi, np.full(len(gi), V)])
        cols = np.concatenate([j, i, np.full(len(gi), V), gi])
        data = np.concatenate([w, w, gw, gw])
        graph = coo_matrix((data, (rows, cols)), shape=(V + 1, V + 1)).tocsr()
        dist, pred = dijkstra(graph, indices=V, return_predecessors=True)
        self.dist, self.pred, self.V = dist[:V], pred[:V], V
        self.n_edges = int(len(i))

    def _visible(self, p) -> np.ndarray:
        seg = np.stack([np.broadcast_to(p, self.nodes.shape), self.nodes], axis=1)
        return shapely.covers(self.free, shapely.linestrings(seg))

    def length(self, start) -> float:
        s = np.asarray(start, np.float64)
        if shapely.covers(self.free, shapely.linestrings([s, self.goal])):
            return float(np.linalg.norm(s - self.goal))
        vis = self._visible(s)
        if not vis.any():
            return float("inf")
        d = np.linalg.norm(self.nodes[vis] - s, axis=1) + self.dist[vis]
        return float(d.min())

    def lengths(self, starts) -> np.ndarray:
        return np.array([self.length(s) for s in np.asarray(starts)])

    def path(self, start) -> np.ndarray:
        """The shortest path from `start` to the goal as a `(k, 2)` polyline."""
        s = np.asarray(start, np.float64)
        if shapely.covers(self.free, shapely.linestrings([s, self.goal])):
            return np.stack([s, self.goal])
        vis = np.flatnonzero(self._visible(s))
        if len(vis) == 0:
            return np.zeros((0, 2))
        v = int(vis[np.argmin(np.linalg.norm(self.nodes[vis] - s, axis=1) + self.dist[vis])])
        pts = [s]
        while v != self.V and v >= 0:
            pts.append(self.nodes[v])
            v = int(self.pred[v])
        pts.append(self.goal)
        return np.asarray(pts)

    def bending(self, start) -> float:
        """Total turning (radians) of the shortest path from `start`."""
        return polyline_bending(self.path(start))

def _cross(o, a, b) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def funnel(start, goal, portals) -> np.ndarray:
    """Shortest path from `start` to `goal` through a sequence of portals (segments
    `(left, right)` as seen travelling forward), by string pulling (the "simple
    stupid funnel" algorithm). Returns the `(k, 2)` polyline."""
    s, g = np.asarray(start, float), np.asarray(goal, float)
    ports = [(s, s)] + [(np.asarray(a, float), np.asarray(b, float)) for a, b in portals] + [(g, g)]
    path = [s]
    apex, left, right = s, s, s
    ai = li = ri = 0
    i = 1
    while i < len(ports):
        pl, pr = ports[i]
        # tighten the right side (right must stay clockwise of left)
        if _cross(apex, right, pr) >= 0:
            if np.array_equal(apex, right) or _cross(apex, left, pr) < 0:
                right, ri = pr, i
            else:  # right crossed over left: left is a corner of the path
                path.append(left)
                apex, ai = left, li
                left = right = apex
                li = ri = ai
                i = ai + 1
                continue
        if _cross(apex, left, pl) <= 0:
            if np.array_equal(apex, left) or _cross(apex, right, pl) > 0:
                left, li = pl, i
            else:
                path.append(right)
                apex, ai = right, ri
                left = right = apex
                li = ri = ai
                i = ai + 1
                continue
        i += 1
    path.append(g)
    out = [path[0]]
    for p in path[1:]:
        if not np.allclose(p, out[-1]):
            out.append(p)
    return np.asarray(out)


def corridor_path(field, start) -> np.ndarray:
    """The shortest path from `start` to the goal inside the field's planned corridor
    (the cells the discrete plan visits, crossing their exit faces): the best any
    field on this decomposition and plan can do."""
    import jaxfield as jf

    cx, plan = field.info.complex, field.info.plan
    c = int(np.asarray(jf.locate(field, np.asarray(start)[None]))[0])
    portals = []
    while c != plan.goal_cell and c >= 0:
        e = int(plan.exit_face[c])
        a, b = np.asarray(cx.face_vertices[c][e], float)
        n = np.asarray(cx.normals[c][e], float)
        # travelling along n, "left" is the endpoint on n's left
        mid = 0.5 * (a + b)
        if n[0] * (a - mid)[1] - n[1] * (a - mid)[0] > 0:
            portals.append((a, b))
        else:
            portals.append((b, a))
        c = int(plan.successor[c])
    return funnel(start, np.asarray(field.goal), portals)


def polyline_bending(p) -> float:
    p = np.asarray(p)
    if len(p) < 3:
        return 0.0
    a, b = p[1:-1] - p[:-2], p[2:] - p[1:-1]
    return float(np.abs(np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.sum(a * b, axis=1))).sum())


def polyline_length(p) -> float:
    return float(np.linalg.norm(np.diff(np.asarray(p), axis=0), axis=1).sum())
