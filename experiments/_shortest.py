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
        p = self.path(start)
        if len(p) < 3:
            return 0.0
        a, b = p[1:-1] - p[:-2], p[2:] - p[1:-1]
        return float(np.abs(np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
                                       np.sum(a * b, axis=1))).sum())
