"""CellComplex: convex cells in H-representation with face-to-face adjacency.

Host side (numpy), not jitted. A complex is what every decomposition produces
and what packing consumes; it is dimension-agnostic: each cell is an
H-polytope `normals @ x <= offsets` with unit outward normals, plus its
vertices, and each face knows the cell across it (-1 on the free-space
boundary).

Storage is flat (one row per face, one row per vertex, with per-cell start
offsets) so that packing and planning are vectorised; the per-cell tuples
(`normals[c]`, `vertices[c]`, ...) are views into it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .._errors import DecompositionError

__all__ = ["CellComplex"]


@dataclass(frozen=True, eq=False)
class CellComplex:
    """A face-to-face complex of convex cells in R^d (host side, not jitted).

    Flat attributes (E faces in all, V vertices in all):
        face_start: `(C+1,)` faces of cell c are rows `face_start[c]:face_start[c+1]`.
        face_normal: `(E, d)` unit outward normals.
        face_offset: `(E,)` the cell is `face_normal @ x <= face_offset` over its rows.
        face_neighbor: `(E,)` cell across each face, -1 on the free-space boundary.
        face_neighbor_face: `(E,)` local index of the same face in the neighbour (-1).
        vertex_start: `(C+1,)` vertices of cell c are rows `vertex_start[c]:vertex_start[c+1]`.
        vertex: `(V, d)` vertices; in 2-D counter-clockwise per cell, and face j of a
            cell is the edge from its vertex j to vertex j+1.
        method: the name of the decomposition that produced the complex.

    Per-cell views: `normals[c]`, `offsets[c]`, `neighbors[c]`, `neighbor_faces[c]`,
    `vertices[c]`, and `face_vertices[c][j]` (the `(k, d)` vertices of one face).
    """

    face_start: np.ndarray
    face_normal: np.ndarray
    face_offset: np.ndarray
    face_neighbor: np.ndarray
    face_neighbor_face: np.ndarray
    vertex_start: np.ndarray
    vertex: np.ndarray
    method: str = "custom"
    explicit_face_vertices: tuple | None = None  # n-D complexes give them; 2-D derives them

    # ------------------------------------------------------------------ basics
    @property
    def n_cells(self) -> int:
        return len(self.face_start) - 1

    @property
    def dim(self) -> int:
        return int(self.face_normal.shape[1])

    @property
    def face_counts(self) -> np.ndarray:
        return np.diff(self.face_start)

    @cached_property
    def face_cell(self) -> np.ndarray:
        """`(E,)` the cell owning each face row."""
        return np.repeat(np.arange(self.n_cells), self.face_counts)

    @cached_property
    def face_local(self) -> np.ndarray:
        """`(E,)` the local index of each face row within its cell."""
        return np.arange(len(self.face_offset)) - self.face_start[self.face_cell]

    def _split(self, a, start):
        return tuple(np.split(a, start[1:-1]))

    @cached_property
    def normals(self) -> tuple[np.ndarray, ...]:
        return self._split(self.face_normal, self.face_start)

    @cached_property
    def offsets(self) -> tuple[np.ndarray, ...]:
        return self._split(self.face_offset, self.face_start)

    @cached_property
    def neighbors(self) -> tuple[np.ndarray, ...]:
        return self._split(self.face_neighbor, self.face_start)

    @cached_property
    def neighbor_faces(self) -> tuple[np.ndarray, ...]:
        return self._split(self.face_neighbor_face, self.face_start)

    @cached_property
    def vertices(self) -> tuple[np.ndarray, ...]:
        return self._split(self.vertex, self.vertex_start)

    @cached_property
    def face_vertices(self) -> tuple[tuple[np.ndarray, ...], ...]:
        if self.explicit_face_vertices is not None:
            return self.explicit_face_vertices
        return tuple(
            tuple(np.stack([v[j], v[(j + 1) % len(v)]]) for j in range(len(v))) for v in self.vertices
        )

    @cached_property
    def face_centroids(self) -> np.ndarray:
        """`(E, d)` the vertex average of each face (the midpoint of a 2-D edge)."""
        if self.explicit_face_vertices is not None:
            return np.stack([f.mean(0) for fs in self.explicit_face_vertices for f in fs])
        return 0.5 * (self.vertex + self.vertex[self._next_vertex])

    @cached_property
    def _next_vertex(self) -> np.ndarray:
        """2-D: row of the second end point of each face (face rows = vertex rows)."""
        return self.vertex_start[self.face_cell] + (self.face_local + 1) % self.face_counts[self.face_cell]

    def face_centroid(self, cell: int, face: int) -> np.ndarray:
        return self.face_centroids[self.face_start[cell] + face]

    @property
    def bounds(self) -> np.ndarray:
        """`(2, d)` array: the lower and upper corner of all vertices."""
        # column by column: numpy reduces a tall (V, d) array along axis 0 ~100x slower
        v = self.vertex
        return np.array([[v[:, k].min() for k in range(v.shape[1])],
                         [v[:, k].max() for k in range(v.shape[1])]])

    @cached_property
    def centroids(self) -> np.ndarray:
        """`(C, d)` vertex averages (inside each convex cell)."""
        counts = np.diff(self.vertex_start)
        sums = np.add.reduceat(self.vertex, self.vertex_start[:-1], axis=0)
        return sums / counts[:, None]

    def interior_faces(self):
        """Unique interior faces as arrays `(cell, face, other_cell, other_face)`, cell < other."""
        keep = self.face_neighbor > self.face_cell
        return (self.face_cell[keep], self.face_local[keep], self.face_neighbor[keep],
                self.face_neighbor_face[keep])

    def slack(self, points: np.ndarray) -> np.ndarray:
        """`(N, C)` max over faces of `normal . x - offset` (<= 0 inside), vectorised."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        viol = p @ self.face_normal.T - self.face_offset  # (N, E)
        return np.maximum.reduceat(viol, self.face_start[:-1], axis=1)

    def contains(self, points: np.ndarray, cell: int, tol: float = 0.0) -> np.ndarray:
        """Whether each of `points (N, d)` lies in `cell` (within `tol`)."""
        p = np.asarray(points, dtype=np.float64)
        return np.all(p @ self.normals[cell].T - self.offsets[cell] <= tol, axis=1)

    def polygons(self):
        """The cells as shapely Polygons (2-D only)."""
        if self.dim != 2:
            raise ValueError(f"polygons() needs a 2-D complex, this one is {self.dim}-D")
        import shapely

        owner = np.repeat(np.arange(self.n_cells), np.diff(self.vertex_start))
        return list(shapely.polygons(shapely.linearrings(self.vertex, indices=owner)))

    # ------------------------------------------------------------ constructors
    @classmethod
    def from_polygons(cls, cells, *, method: str = "custom", check: bool = True) -> "CellComplex":
        """Build a 2-D complex from strictly convex CCW vertex arrays (vectorised).

        Adjacent cells must share whole edges with bitwise identical end points
        (what every jaxfield decomposition returns). An edge matched by no other
        cell is free-space boundary. An edge traversed twice in the same
        direction (overlap) raises `DecompositionError`; with `check`, so does a
        vertex of one cell lying inside a boundary edge of another (a T-junction).
        """
        polys = [np.asarray(c, dtype=np.float64) for c in cells]
        if not polys:
            raise DecompositionError("no cells: the free space decomposed into nothing")
        for c, v in enumerate(polys):
            if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
                raise DecompositionError(f"cell {c}: expected a (k>=3, 2) vertex array, got {v.shape}")
        counts = np.array([len(v) for v in polys])
        start = np.concatenate([[0], np.cumsum(counts)])
        vert = np.concatenate(polys)
        cell = np.repeat(np.arange(len(polys)), counts)
        local = np.arange(len(vert)) - start[cell]
        nxt = start[cell] + (local + 1) % counts[cell]
        e = vert[nxt] - vert
        e_next = e[nxt]
        cross = e[:, 0] * e_next[:, 1] - e[:, 1] * e_next[:, 0]
        if np.any(cross <= 0):
            k = int(np.argmin(cross))
            raise DecompositionError(
                f"cell {cell[k]} is not strictly convex and counter-clockwise at vertex "
                f"{(local[k] + 1) % counts[cell[k]]} ({vert[nxt[k]].tolist()})"
            )
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        off = np.einsum("fd,fd->f", n, vert)
        # match each directed edge (a -> b) with a reversed one (b -> a), bitwise
        fwd = np.ascontiguousarray(np.concatenate([vert, vert[nxt]], axis=1))
        rev = np.ascontiguousarray(np.concatenate([vert[nxt], vert], axis=1))
        key = np.dtype((np.void, fwd.dtype.itemsize * 4))
        kf, kr = fwd.view(key).ravel(), rev.view(key).ravel()
        uniq, first, cnt = np.unique(kf, return_index=True, return_counts=True)
        if np.any(cnt > 1):
            dup = np.flatnonzero(kf == uniq[np.argmax(cnt > 1)])
            raise DecompositionError(
                f"cells {sorted(set(cell[dup].tolist()))} traverse edge "
                f"{fwd[dup[0]].reshape(2, 2).tolist()} in the same direction: they overlap"
            )
        pos = np.searchsorted(uniq, kr)
        pos = np.minimum(pos, len(uniq) - 1)
        hit = uniq[pos] == kr
        other = np.where(hit, first[pos], -1)
        neighbor = np.where(hit, cell[np.maximum(other, 0)], -1)
        neighbor_face = np.where(hit, local[np.maximum(other, 0)], -1)
        cx = cls(
            face_start=start,
            face_normal=n,
            face_offset=off,
            face_neighbor=neighbor,
            face_neighbor_face=neighbor_face,
            vertex_start=start.copy(),
            vertex=vert,
            method=method,
        )
        if check:
            cx._check_no_t_junctions()
        return cx

    def t_junctions(self) -> tuple[np.ndarray, np.ndarray]:
        """The T-junctions of a 2-D complex: `(vertex_ids, face_ids)`, each vertex
        lying strictly inside a boundary-marked edge (a face matched by no other
        cell) of another cell. Empty for every jaxfield decomposition."""
        import shapely

        none = (np.zeros(0, int), np.zeros(0, int))
        b = np.flatnonzero(self.face_neighbor < 0)
        if len(b) == 0:
            return none
        a, z = self.vertex[b], self.vertex[self._next_vertex[b]]
        scale = float(np.ptp(self.vertex, axis=0).max()) or 1.0
        tol = 1e-9 * scale
        tree = shapely.STRtree(shapely.linestrings(np.stack([a, z], axis=1)))
        pi, ei = tree.query(shapely.points(self.vertex), predicate="dwithin", distance=tol)
        if len(pi) == 0:
            return none
        d = z[ei] - a[ei]
        t = np.einsum("kd,kd->k", self.vertex[pi] - a[ei], d) / np.einsum("kd,kd->k", d, d)
        bad = (t > 1e-9) & (t < 1 - 1e-9)
        return pi[bad], b[ei[bad]]

    def boundary_corners(self) -> np.ndarray:
        """`(E,)` bool per face row of a 2-D complex: its first vertex (face k of a
        cell runs from the cell's vertex k to k + 1) is an end of some face with no
        cell across, i.e. a corner of the free space's boundary (bitwise-equal
        coordinates). All False in other dimensions."""
        if self.dim != 2 or len(self.face_neighbor) == 0:
            return np.zeros(len(self.face_neighbor), dtype=bool)
        keys = row_keys(self.vertex)
        wall = np.flatnonzero(self.face_neighbor < 0)
        return np.isin(keys, np.concatenate([keys[wall], keys[self._next_vertex[wall]]]))

    def _check_no_t_junctions(self) -> None:
        """Refuse a vertex lying strictly inside a boundary-marked edge (2-D)."""
        vi, fi = self.t_junctions()
        if len(vi):
            owner = np.repeat(np.arange(self.n_cells), np.diff(self.vertex_start))
            raise DecompositionError(
                f"T-junction: vertex {self.vertex[vi[0]].tolist()} of cell {owner[vi[0]]} lies "
                f"inside face {self.face_local[fi[0]]} of cell {self.face_cell[fi[0]]}; adjacent "
                "cells must share whole faces"
            )

    # ------------------------------------------------------- n-D constructors
    @classmethod
    def from_polytopes(cls, polytopes, *, method: str = "polytopes", tol: float = 1e-9) -> "CellComplex":
        """Build a complex in R^d from H-polytopes `[(A_i, b_i), ...]`, cell i = `{x : A_i x <= b_i}`.

        Host side (numpy + scipy), not jitted; one small LP and one
        `scipy.spatial.HalfspaceIntersection` per cell, so meant for up to a few
        thousand cells (the box and simplex builders construct their complexes
        directly). Rows are normalised, duplicate and redundant inequalities
        removed, vertices computed and snapped across cells (points closer than
        `tol * scale` become one bitwise-identical vertex), and two facets are
        adjacent when their hyperplanes coincide with opposite normals and they
        have the same vertex set (the same (d-1)-polytope).

        Raises `DecompositionError`, naming the cells, when a cell is empty,
        unbounded or lower-dimensional, when two cells overlap, or when two
        facets on one hyperplane overlap without being the same face (a
        T-junction: adjacent cells must share whole faces).

        In 2-D the result follows the `from_polygons` conventions (vertices
        counter-clockwise, face j the edge from vertex j to j+1, faces in the
        cyclic order that starts at the first kept input row), so the field
        built on it equals the one built on the same polygons.
        """
        from .polytopes import polytope_complex

        return polytope_complex(cls, polytopes, method=method, tol=tol)

    @classmethod
    def _from_flat(cls, *, face_start, face_normal, face_offset, face_neighbor, face_neighbor_face,
                   vertex_start, vertex, face_vertex_index=None, face_vertex_start=None,
                   method: str = "custom", face_centroids=None, face_vertex_source=None) -> "CellComplex":
        """A complex from flat arrays (private; used by the n-D builders and `load_field`).

        `face_vertex_index` (rows of `vertex`) and `face_vertex_start` (`(E+1,)`)
        give each face's vertices for d != 2; they are served lazily as
        `explicit_face_vertices`. `face_centroids` (`(E, d)`), when given,
        seeds the cached property of the same name (the same values it would
        compute, without a Python loop over faces). `face_vertex_source`: the
        array `face_vertex_index` refers to (default `vertex`).
        """
        explicit = None
        d = np.asarray(face_normal).shape[1]
        if face_vertex_index is not None and d != 2:
            src = np.asarray(vertex if face_vertex_source is None else face_vertex_source, dtype=np.float64)
            explicit = _FaceVertexTable(src, np.asarray(face_start),
                                        np.asarray(face_vertex_index), np.asarray(face_vertex_start))
        cx = cls(face_start=np.asarray(face_start, dtype=np.int64),
                 face_normal=np.asarray(face_normal, dtype=np.float64),
                 face_offset=np.asarray(face_offset, dtype=np.float64),
                 face_neighbor=np.asarray(face_neighbor, dtype=np.int64),
                 face_neighbor_face=np.asarray(face_neighbor_face, dtype=np.int64),
                 vertex_start=np.asarray(vertex_start, dtype=np.int64),
                 vertex=np.asarray(vertex, dtype=np.float64), method=method,
                 explicit_face_vertices=explicit)
        if explicit is not None:
            if face_centroids is None:
                fvi, fvs = explicit.index, explicit.start
                sums = np.add.reduceat(explicit.vertex[fvi], fvs[:-1], axis=0)
                face_centroids = sums / np.diff(fvs)[:, None]
            cx.__dict__["face_centroids"] = np.asarray(face_centroids, dtype=np.float64)
        return cx


def row_keys(a: np.ndarray) -> np.ndarray:
    """One bitwise key per row of a float array (-0.0 counted as 0.0): rows compare
    equal exactly when their coordinates do (for `np.isin`, `np.unique`, sorting)."""
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64) + 0.0)
    return a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()


class _FaceVertexTable:
    """`explicit_face_vertices` served lazily from flat index arrays (private).

    `table[c][j]` is the `(k, d)` vertex array of face j of cell c, like the
    tuple of tuples it stands for; `index`/`start` are the flat rows (what
    `save_field` stores).
    """

    def __init__(self, vertex, face_start, index, start):
        self.vertex, self.face_start, self.index, self.start = vertex, face_start, index, start

    def __len__(self):
        return len(self.face_start) - 1

    def __getitem__(self, c):
        if isinstance(c, slice):
            return tuple(self[i] for i in range(*c.indices(len(self))))
        c = int(c)
        if c < 0:
            c += len(self)
        if not 0 <= c < len(self):
            raise IndexError(c)
        a, b = self.face_start[c], self.face_start[c + 1]
        return tuple(self.vertex[self.index[self.start[e]:self.start[e + 1]]] for e in range(a, b))

    def __iter__(self):
        return (self[c] for c in range(len(self)))


def padded_faces(cx: CellComplex):
    """`(rows (C, F), valid (C, F), normals (C, F, d), offsets (C, F))` of the cells'
    faces, padded (offset +inf, normal 0)."""
    cnt = cx.face_counts
    k = np.arange(int(cnt.max()))
    valid = k[None, :] < cnt[:, None]
    rows = np.where(valid, cx.face_start[:-1, None] + k[None, :], 0)
    N = np.where(valid[..., None], cx.face_normal[rows], 0.0)
    O = np.where(valid, cx.face_offset[rows], np.inf)
    return rows, valid, N, O


def face_hit(cx: CellComplex, cells, e, A) -> np.ndarray:
    """`(M, d)` where the segment from each cell's centroid towards `A (M, d)`
    meets the hyperplane of its face `e (M,)`; the face centroid where the
    segment runs parallel to it or away from it."""
    r = cx.face_start[cells] + e
    ne, oe = cx.face_normal[r], cx.face_offset[r]
    xbar = cx.centroids[cells]
    dv = A - xbar
    den = np.einsum("md,md->m", ne, dv)
    num = oe - np.einsum("md,md->m", ne, xbar)
    ok = den > 1e-12 * np.maximum(np.linalg.norm(dv, axis=1), 1e-300)
    return np.where(ok[:, None], xbar + np.where(ok, num / np.where(ok, den, 1.0), 0.0)[:, None] * dv,
                    cx.face_centroids[r])


def clamp_to_face(cx: CellComplex, cells, e, y, lo):
    """2-D: `y (M, 2)` projected on the segment of face `e` of each cell and kept
    `lo` (scalar or (M,)) of its length off the ends. Returns `(q (M, 2), length (M,))`."""
    r = cx.face_start[cells] + e
    y0, y1 = cx.vertex[r], cx.vertex[cx._next_vertex[r]]
    ed = y1 - y0
    L2 = np.maximum(np.einsum("md,md->m", ed, ed), 1e-300)
    lo = lo(np.sqrt(L2)) if callable(lo) else lo
    t = np.clip(np.einsum("md,md->m", y - y0, ed) / L2, lo, 1.0 - lo)
    return y0 + t[:, None] * ed, np.sqrt(L2)


def advance_within(N, O, valid, e, q, A, keep_cap):
    """`q (M, d)` moved towards `A (M, d)` as far as the half-spaces of every face
    but `e` allow, keeping `min(slack / 2, keep_cap)` of each face's slack, never
    back inside face `e`. `N, O, valid`: `padded_faces` rows of the cells."""
    m = np.arange(len(q))
    dv = A - q
    slack = O - np.einsum("mfd,md->mf", N, q)
    other = valid & (np.arange(N.shape[1])[None, :] != e[:, None])
    keep = np.minimum(0.5 * slack, np.asarray(keep_cap, np.float64).reshape(-1, 1))
    rate = np.einsum("mfd,md->mf", N, dv)
    step = np.where(other & (rate > 0), (slack - keep) / np.where(rate > 0, rate, 1.0), np.inf)
    t = np.clip(np.min(step, axis=1, initial=1.0), 0.0, 1.0)
    t = np.where(np.einsum("md,md->m", N[m, e], dv) >= 0, t, 0.0)
    return q + t[:, None] * dv
