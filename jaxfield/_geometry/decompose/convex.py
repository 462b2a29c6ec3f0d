"""Constrained Delaunay triangulation and Hertel–Mehlhorn convex merging.

Host-side only (numpy + shapely); nothing here is jitted.

The triangulation is GEOS's (`shapely.constrained_delaunay_triangles`); its
triangle vertices are copies of the input ring vertices, so the edge shared by
two triangles has bitwise-identical endpoints. Hertel–Mehlhorn then removes
diagonals greedily (longest first) on a half-edge structure over integer vertex
ids; a merge only needs the two angle tests at the diagonal's endpoints because
both pieces are convex.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from ..._errors import DecompositionError
from .common import CONVEX_REL_TOL, check_cells, geometry_scale, normalise_zero

__all__ = ["MERGE_SIN_TOL", "convex_cells", "hertel_mehlhorn", "triangle_cells"]

#: A merge is refused unless the new angles at both diagonal endpoints are convex
#: by at least this sine (i.e. at least ~1e-7 rad away from a straight angle), and
#: also beyond the checker's absolute cross-product tolerance (times 16).
MERGE_SIN_TOL = 1e-7


def _triangulate(poly: Polygon, scale: float) -> np.ndarray:
    """CCW triangles of one polygon component as a (T, 3, 2) float64 array."""
    parts = shapely.get_parts(shapely.constrained_delaunay_triangles(poly))
    if len(parts) == 0:
        raise DecompositionError("constrained Delaunay triangulation returned no triangles")
    if np.any(shapely.get_num_coordinates(parts) != 4):
        raise DecompositionError("constrained Delaunay triangulation returned a non-triangle")
    tri = normalise_zero(shapely.get_coordinates(parts)).reshape(-1, 4, 2)[:, :3]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    cr = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    cw = cr < 0
    tri[cw] = tri[cw][:, [0, 2, 1]]
    keep = np.abs(cr) > CONVEX_REL_TOL * scale * scale
    if not np.all(keep):
        # Zero-area slivers (only possible with collinear ring vertices): drop
        # them and make sure the rest is still face-to-face.
        tri = tri[keep]
        check_cells(poly, list(tri))
    return np.ascontiguousarray(tri)


def _triangles_of(polys: list[Polygon], scale: float) -> np.ndarray:
    return np.concatenate([_triangulate(p, scale) for p in polys], axis=0)


def triangle_cells(polys: list[Polygon], free) -> list[np.ndarray]:
    """``method="triangles"``: the CDT of each component, triangles CCW."""
    tri = _triangles_of(polys, geometry_scale(free))
    return list(tri)


def _ids(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique vertices (bitwise, -0.0 normalised beforehand) and the id of each point."""
    uniq, inv = np.unique(points, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1)


def hertel_mehlhorn(
    faces: list[np.ndarray],
    verts: np.ndarray,
    scale: float,
    group: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Greedy Hertel–Mehlhorn merging of a face-to-face complex of convex CCW faces.

    ``faces`` are arrays of vertex ids into ``verts`` (shape (N, 2)). A shared edge
    (diagonal) is removed when both new angles at its endpoints stay strictly
    convex (sine > `MERGE_SIN_TOL` and cross > 16 * checker tolerance). Diagonals
    are tried longest first; one pass suffices because merging only shrinks the
    slack of the angles at other diagonals' endpoints (a diagonal refused once is
    refused forever). ``group`` (per face) optionally restricts merges to faces of
    the same group. Returns the merged faces as vertex-id arrays (CCW).
    """
    counts = np.array([len(f) for f in faces], dtype=np.int64)
    org = np.concatenate(faces).astype(np.int64)
    H = len(org)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    face_of = np.repeat(np.arange(len(faces)), counts)
    start = offsets[face_of]
    local = np.arange(H) - start
    nxt = start + (local + 1) % counts[face_of]
    prv = start + (local - 1) % counts[face_of]
    dst = org[nxt]
    n = np.int64(len(verts))
    key = org * n + dst
    order = np.argsort(key, kind="stable")
    skey = key[order]
    rkey = dst * n + org
    pos = np.minimum(np.searchsorted(skey, rkey), H - 1)
    twin = np.where(skey[pos] == rkey, order[pos], -1)
    cand = np.flatnonzero((twin > np.arange(H)))
    if group is not None:
        group = np.asarray(group)
        cand = cand[group[face_of[cand]] == group[face_of[twin[cand]]]]
    if cand.size:
        d = verts[dst[cand]] - verts[org[cand]]
        cand = cand[np.argsort(-(d[:, 0] ** 2 + d[:, 1] ** 2), kind="stable")]

    X = verts[:, 0].tolist()
    Y = verts[:, 1].tolist()
    O = org.tolist()
    N = nxt.tolist()
    P = prv.tolist()
    T = twin.tolist()
    alive = [True] * H
    abs_tol = 16.0 * CONVEX_REL_TOL * scale * scale
    s2 = MERGE_SIN_TOL * MERGE_SIN_TOL

    def convex(u, a, w):
        ax, ay = X[a], Y[a]
        x1, y1 = ax - X[u], ay - Y[u]
        x2, y2 = X[w] - ax, Y[w] - ay
        c = x1 * y2 - y1 * x2
        return c > abs_tol and c * c > s2 * (x1 * x1 + y1 * y1) * (x2 * x2 + y2 * y2)

    for h in cand.tolist():
        t = T[h]
        ph, nh, pt, nt = P[h], N[h], P[t], N[t]
        a, b = O[h], O[t]
        # angle at a: (prev of a in P) -> a -> (next of a in Q); likewise at b.
        if not convex(O[ph], a, O[N[nt]]):
            continue
        if not convex(O[pt], b, O[N[nh]]):
            continue
        N[ph] = nt
        P[nt] = ph
        N[pt] = nh
        P[nh] = pt
        alive[h] = alive[t] = False

    out = []
    seen = [False] * H
    for h0 in range(H):
        if not alive[h0] or seen[h0]:
            continue
        ids = []
        h = h0
        while not seen[h]:
            seen[h] = True
            ids.append(O[h])
            h = N[h]
        out.append(np.array(ids, dtype=np.int64))
    return out


def convex_cells(polys: list[Polygon], free) -> list[np.ndarray]:
    """``method="convex"``: CDT, then Hertel–Mehlhorn merging of the triangles."""
    scale = geometry_scale(free)
    tri = _triangles_of(polys, scale)
    verts, ids = _ids(tri.reshape(-1, 2))
    faces = list(ids.reshape(-1, 3))
    merged = hertel_mehlhorn(faces, verts, scale)
    return [verts[f] for f in merged]
