"""CellComplex: convex cells in H-representation with face-to-face adjacency.

Host side (numpy), not jitted. A complex is what every decomposition produces
and what packing consumes; it is dimension-agnostic: each cell is an
H-polytope `normals @ x <= offsets` with unit outward normals, plus its
vertices, and each face knows the cell across it (-1 on the free-space
boundary).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._errors import DecompositionError

__all__ = ["CellComplex"]


@dataclass(frozen=True, eq=False)
class CellComplex:
    """A face-to-face complex of convex cells in R^d (host side, not jitted).

    Attributes:
        normals: per cell, a `(F_c, d)` array of unit outward face normals.
        offsets: per cell, a `(F_c,)` array; the cell is `normals @ x <= offsets`.
        neighbors: per cell, a `(F_c,)` int array, the cell across each face or -1
            where the face lies on the free-space boundary.
        neighbor_faces: per cell, a `(F_c,)` int array, the index of the same face
            in the neighbour's face list (-1 on the boundary).
        vertices: per cell, a `(V_c, d)` array of its vertices. In 2-D they are
            counter-clockwise and face `j` is the edge `vertices[j] -> vertices[j+1]`.
        face_vertices: per cell, per face, a `(k, d)` array of that face's vertices.
        method: the name of the decomposition that produced the complex.
    """

    normals: tuple[np.ndarray, ...]
    offsets: tuple[np.ndarray, ...]
    neighbors: tuple[np.ndarray, ...]
    neighbor_faces: tuple[np.ndarray, ...]
    vertices: tuple[np.ndarray, ...]
    face_vertices: tuple[tuple[np.ndarray, ...], ...]
    method: str = "custom"

    # ------------------------------------------------------------------ basics
    @property
    def n_cells(self) -> int:
        return len(self.normals)

    @property
    def dim(self) -> int:
        return int(self.normals[0].shape[1])

    @property
    def face_counts(self) -> np.ndarray:
        return np.array([len(o) for o in self.offsets], dtype=np.int64)

    @property
    def bounds(self) -> np.ndarray:
        """`(2, d)` array: the lower and upper corner of all vertices."""
        allv = np.concatenate(self.vertices)
        return np.stack([allv.min(0), allv.max(0)])

    @property
    def centroids(self) -> np.ndarray:
        """`(C, d)` vertex averages (inside each convex cell)."""
        return np.stack([v.mean(0) for v in self.vertices])

    def face_centroid(self, cell: int, face: int) -> np.ndarray:
        """The vertex average of one face (its midpoint for a 2-D edge)."""
        return self.face_vertices[cell][face].mean(0)

    def cell_of_face_adjacency(self) -> list[tuple[int, int, int, int]]:
        """Unique interior faces as `(cell, face, other_cell, other_face)`, cell < other_cell."""
        out = []
        for c, (nb, nf) in enumerate(zip(self.neighbors, self.neighbor_faces)):
            for j in np.flatnonzero(nb > c):
                out.append((c, int(j), int(nb[j]), int(nf[j])))
        return out

    def contains(self, points: np.ndarray, cell: int, tol: float = 0.0) -> np.ndarray:
        """Whether each of `points (N, d)` lies in `cell` (within `tol`)."""
        p = np.asarray(points, dtype=np.float64)
        return np.all(p @ self.normals[cell].T - self.offsets[cell] <= tol, axis=1)

    def polygons(self):
        """The cells as shapely Polygons (2-D only)."""
        if self.dim != 2:
            raise ValueError(f"polygons() needs a 2-D complex, this one is {self.dim}-D")
        import shapely

        return [shapely.Polygon(v) for v in self.vertices]

    # ------------------------------------------------------------ constructors
    @classmethod
    def from_polygons(cls, cells, *, method: str = "custom", check: bool = True) -> "CellComplex":
        """Build a 2-D complex from strictly convex CCW vertex arrays.

        Adjacent cells must share whole edges with bitwise identical end points
        (what every jaxfield decomposition returns). An edge matched by no other
        cell is free-space boundary. With `check`, a vertex of one cell lying
        inside an edge of another (a T-junction) or an edge claimed by three
        cells raises `DecompositionError` naming the cells.
        """
        polys = [np.asarray(c, dtype=np.float64) for c in cells]
        if not polys:
            raise DecompositionError("no cells: the free space decomposed into nothing")
        normals, offsets, fverts = [], [], []
        edge_owner: dict[tuple, tuple[int, int]] = {}
        for c, v in enumerate(polys):
            if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
                raise DecompositionError(f"cell {c}: expected a (k>=3, 2) vertex array, got {v.shape}")
            w = np.roll(v, -1, axis=0)
            e = w - v
            cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
            if np.any(cross <= 0):
                j = int(np.argmin(cross))
                raise DecompositionError(
                    f"cell {c} is not strictly convex and counter-clockwise at vertex "
                    f"{(j + 1) % len(v)} ({v[(j + 1) % len(v)].tolist()})"
                )
            n = np.stack([e[:, 1], -e[:, 0]], axis=1)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            normals.append(n)
            offsets.append(np.einsum("fd,fd->f", n, v))
            fverts.append(tuple(np.stack([v[j], w[j]]) for j in range(len(v))))
            for j in range(len(v)):
                key = (tuple(v[j]), tuple(w[j]))
                if key in edge_owner:
                    raise DecompositionError(
                        f"cells {edge_owner[key][0]} and {c} both traverse edge {list(key)} "
                        "in the same direction: they overlap"
                    )
                edge_owner[key] = (c, j)
        neighbors = [np.full(len(v), -1, dtype=np.int64) for v in polys]
        nfaces = [np.full(len(v), -1, dtype=np.int64) for v in polys]
        for (a, b), (c, j) in edge_owner.items():
            other = edge_owner.get((b, a))
            if other is not None:
                neighbors[c][j], nfaces[c][j] = other
        cx = cls(
            normals=tuple(normals),
            offsets=tuple(offsets),
            neighbors=tuple(neighbors),
            neighbor_faces=tuple(nfaces),
            vertices=tuple(polys),
            face_vertices=tuple(fverts),
            method=method,
        )
        if check:
            cx._check_no_t_junctions()
        return cx

    def _check_no_t_junctions(self) -> None:
        """Refuse a vertex lying strictly inside a boundary-marked edge of another cell."""
        from scipy.spatial import cKDTree

        allv = np.concatenate(self.vertices)
        owner = np.concatenate([np.full(len(v), c) for c, v in enumerate(self.vertices)])
        scale = float(np.ptp(allv, axis=0).max()) or 1.0
        tree = cKDTree(allv)
        for c, (nb, fv) in enumerate(zip(self.neighbors, self.face_vertices)):
            for j in np.flatnonzero(nb < 0):
                a, b = fv[j]
                mid, half = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a)
                for k in tree.query_ball_point(mid, half * (1 - 1e-9)):
                    p = allv[k]
                    t = np.dot(p - a, b - a) / np.dot(b - a, b - a)
                    off = abs((b - a)[0] * (p - a)[1] - (b - a)[1] * (p - a)[0]) / (2 * half)
                    if 1e-9 < t < 1 - 1e-9 and off <= 1e-9 * scale:
                        raise DecompositionError(
                            f"T-junction: vertex {p.tolist()} of cell {owner[k]} lies inside "
                            f"face {j} of cell {c}; adjacent cells must share whole faces"
                        )
