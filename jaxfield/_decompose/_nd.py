"""Convex cell complexes in R^d: general H-polytopes, box worlds, hyperplane
arrangements and sampled configuration spaces.

Host side (numpy + scipy), nothing here is jitted. Every builder returns a
face-to-face `CellComplex` accepted by `jaxfield.build_field(cx, goal=...)`.

* `polytope_complex` (behind `CellComplex.from_polytopes`): the general route,
  one LP + one `scipy.spatial.HalfspaceIntersection` per cell, with checks.
* `decompose_boxes`: the rectilinear grid induced by the obstacles'
  coordinates, every free grid cell kept (merging grid cells would create
  T-junctions); built directly, vectorised. At most `(2k + 1)^d` cells for k
  boxes in general position.
* `decompose_arrangement`: the cells of the arrangement of all obstacle facet
  hyperplanes (and the bounding box) that lie outside every obstacle; O(m^d)
  cells for m hyperplanes, so for small inputs.
* `decompose_sampled`: a Delaunay simplicial complex of samples of a box, each
  simplex kept only when a lattice of configurations in it, no farther than
  `resolution` apart, is free under the user's checker. Resolution-complete,
  not exact.
"""

from __future__ import annotations

from math import factorial

import numpy as np

from .._errors import DecompositionError, EmptyFreeSpaceError

__all__ = ["polytope_complex", "decompose_boxes", "decompose_arrangement", "decompose_sampled"]


# --------------------------------------------------------------------- helpers
def _as_polytope(p, i, d=None):
    try:
        A, b = p
    except (TypeError, ValueError):
        raise DecompositionError(f"cell {i}: expected an (A, b) pair of arrays") from None
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64).reshape(-1)
    if A.ndim != 2 or A.shape[1] < 1 or A.shape[0] != b.shape[0]:
        raise DecompositionError(f"cell {i}: A must be (m, d) and b (m,), got {A.shape} and {b.shape}")
    if d is not None and A.shape[1] != d:
        raise DecompositionError(f"cell {i}: dimension {A.shape[1]}, the other cells are {d}-D")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
        raise DecompositionError(f"cell {i}: A and b must be finite")
    nrm = np.linalg.norm(A, axis=1)
    zero = nrm <= 1e-300
    if np.any(zero & (b < 0)):
        raise DecompositionError(f"cell {i} is empty: it has a row 0 . x <= {b[zero & (b < 0)][0]}")
    n, o = A[~zero] / nrm[~zero, None], b[~zero] / nrm[~zero]
    return n, o


def _chebyshev(n, o):
    """(centre, radius, status) of the largest ball in {n x <= o}; status 'ok',
    'empty' or 'unbounded'."""
    from scipy.optimize import linprog

    d = n.shape[1]
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.c_[n, np.ones(len(o))], b_ub=o,
                  bounds=[(None, None)] * d + [(0, None)], method="highs")
    if res.status == 2:
        return None, 0.0, "empty"
    if res.status == 3:
        return None, np.inf, "unbounded"
    if res.status != 0:
        raise DecompositionError(f"linear program failed ({res.message})")
    return res.x[:d], float(res.x[d]), "ok"


def _bounded(n) -> bool:
    """The polytope {n x <= o} (non-empty) is bounded iff the normals positively span R^d."""
    from scipy.optimize import linprog

    d = n.shape[1]
    if len(n) <= d or np.linalg.matrix_rank(n) < d:
        return False
    res = linprog(np.ones(len(n)), A_eq=n.T, b_eq=np.zeros(d), bounds=[(1, None)] * len(n),
                  method="highs")
    return res.status == 0


def _interior_overlap(rows_n, rows_o, eq=None):
    """Largest t with a point x: rows_n x + t <= rows_o (and eq=(a, b): a x = b), t <= 1."""
    from scipy.optimize import linprog

    d = rows_n.shape[1]
    kw = {}
    if eq is not None:
        kw = dict(A_eq=np.r_[eq[0], 0.0][None], b_eq=[eq[1]])
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.c_[rows_n, np.ones(len(rows_o))], b_ub=rows_o,
                  bounds=[(None, None)] * d + [(None, 1.0)], method="highs", **kw)
    if res.status != 0:
        return -np.inf, None
    return float(res.x[d]), res.x[:d]


def _snap(points, tol):
    """Cluster ids of points closer than tol (transitively) and one representative each."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    m = len(points)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, label = connected_components(g, directed=False)
    _, first = np.unique(label, return_index=True)
    return label, points[first][label]


# ------------------------------------------------------------ from_polytopes
def polytope_complex(cls, polytopes, *, method="polytopes", tol=1e-9):
    """See `CellComplex.from_polytopes`."""
    from scipy.spatial import HalfspaceIntersection, cKDTree

    polys = list(polytopes)
    if not polys:
        raise DecompositionError("no cells: from_polytopes got an empty list")
    rows, d = [], None
    for i, p in enumerate(polys):
        n, o = _as_polytope(p, i, d)
        d = n.shape[1]
        rows.append((n, o))
    centres, radii = [], []
    for i, (n, o) in enumerate(rows):
        if len(n) == 0 or not _bounded(n):
            x, r, status = _chebyshev(n, o) if len(n) else (None, np.inf, "unbounded")
            if status == "empty":
                raise DecompositionError(f"cell {i} is empty: its inequalities have no common point")
            raise DecompositionError(f"cell {i} is unbounded: its inequalities do not enclose a "
                                     "bounded region (every cell must be a bounded polytope)")
        x, r, status = _chebyshev(n, o)
        if status == "empty":
            raise DecompositionError(f"cell {i} is empty: its inequalities have no common point")
        if status == "unbounded":
            raise DecompositionError(f"cell {i} is unbounded")
        centres.append(x)
        radii.append(r)
    centres, radii = np.array(centres), np.array(radii)
    scale = float(np.max(np.abs(centres).max(1) + radii)) or 1.0
    eps = tol * scale
    for i, r in enumerate(radii):
        if r <= 10 * eps:
            raise DecompositionError(
                f"cell {i} is lower-dimensional: its largest inscribed ball has radius {r:.3g} "
                f"(a cell must have interior; tolerance {10 * eps:.3g})")
    # vertices and facets per cell
    cell_v, cell_faces = [], []  # per cell: (k, d) vertices; list of (row n, row o, vertex idx)
    for i, (n, o) in enumerate(rows):
        hs = HalfspaceIntersection(np.c_[n, -o], centres[i])
        v = hs.intersections
        v = v[np.all(np.isfinite(v), axis=1)]
        lab, rep = _snap(v, eps)
        _, keep = np.unique(lab, return_index=True)
        v = v[np.sort(keep)]
        act = np.abs(v @ n.T - o) <= 1e3 * eps  # (k, m)
        faces, seen = [], set()
        for j in range(len(o)):
            idx = np.flatnonzero(act[:, j])
            if len(idx) < d:
                continue
            key = tuple(idx)
            if key in seen:  # a duplicate of a kept row
                continue
            pts = v[idx] - v[idx].mean(0)
            sv = np.linalg.svd(pts, compute_uv=False) if len(idx) > 1 else np.zeros(1)
            rank = int(np.sum(sv > 1e3 * eps)) if d > 1 else 0
            if rank < d - 1:
                continue  # redundant: touches the cell in a lower-dimensional face
            seen.add(key)
            faces.append((n[j], o[j], idx))
        if d == 2:
            v, faces = _ccw(v, faces)
        cell_v.append(v)
        cell_faces.append(faces)
    # snap vertices across cells so shared ones are bitwise identical
    counts = np.array([len(v) for v in cell_v])
    vstart = np.concatenate([[0], np.cumsum(counts)])
    allv = np.concatenate(cell_v)
    label, allv = _snap(allv, 10 * eps)
    fcount = np.array([len(f) for f in cell_faces])
    fstart = np.concatenate([[0], np.cumsum(fcount)])
    E = int(fstart[-1])
    normal = np.array([f[0] for fs in cell_faces for f in fs])
    offset = np.array([f[1] for fs in cell_faces for f in fs])
    fcell = np.repeat(np.arange(len(polys)), fcount)
    flocal = np.arange(E) - fstart[fcell]
    fv_rows = [vstart[c] + f[2] for c, fs in enumerate(cell_faces) for f in fs]
    fkeys = [tuple(sorted(set(label[r].tolist()))) for r in fv_rows]
    neighbor = np.full(E, -1, dtype=np.int64)
    neighbor_face = np.full(E, -1, dtype=np.int64)
    groups = {}
    for e, k in enumerate(fkeys):
        groups.setdefault(k, []).append(e)
    for k, es in groups.items():
        if len(es) == 1:
            continue
        cells = sorted(set(fcell[es].tolist()))
        if len(es) > 2 or normal[es[0]] @ normal[es[1]] > -1 + 1e-6:
            raise DecompositionError(
                f"cells {cells} overlap: they have the same face (vertices "
                f"{allv[fv_rows[es[0]]].tolist()}) on the same side")
        a, b = es
        neighbor[a], neighbor_face[a] = fcell[b], flocal[b]
        neighbor[b], neighbor_face[b] = fcell[a], flocal[a]
    # T-junctions: an unmatched facet whose relative interior meets that of an
    # opposite coplanar facet
    key = np.c_[normal, offset / scale]
    tree = cKDTree(key)
    for a in np.flatnonzero(neighbor < 0):
        for b in tree.query_ball_point(-key[a], 1e3 * tol):
            ca, cb = fcell[a], fcell[b]
            if ca == cb or neighbor[b] == ca:
                continue
            na, oa = rows[ca]
            nb, ob = rows[cb]
            sel_a = np.abs(na @ normal[a] - 1) > 1e-9
            sel_a |= np.abs(oa - offset[a]) > 1e3 * eps
            sel_b = np.abs(nb @ normal[b] - 1) > 1e-9
            sel_b |= np.abs(ob - offset[b]) > 1e3 * eps
            t, x = _interior_overlap(np.r_[na[sel_a], nb[sel_b]], np.r_[oa[sel_a], ob[sel_b]],
                                     eq=(normal[a], offset[a]))
            if t > 1e3 * eps:
                raise DecompositionError(
                    f"T-junction: face {flocal[a]} of cell {ca} and face {flocal[b]} of cell {cb} "
                    f"lie on one hyperplane and overlap (at {np.round(x, 12).tolist()}) but are not "
                    "the same face; adjacent cells must share whole faces")
    _check_overlaps(rows, allv, vstart, eps)
    if d == 2:
        return cls._from_flat(face_start=fstart, face_normal=normal, face_offset=offset,
                              face_neighbor=neighbor, face_neighbor_face=neighbor_face,
                              vertex_start=vstart, vertex=allv, method=method)
    fvs = np.concatenate([[0], np.cumsum([len(r) for r in fv_rows])])
    return cls._from_flat(face_start=fstart, face_normal=normal, face_offset=offset,
                          face_neighbor=neighbor, face_neighbor_face=neighbor_face,
                          vertex_start=vstart, vertex=allv, face_vertex_index=np.concatenate(fv_rows),
                          face_vertex_start=fvs, method=method)


def _ccw(v, faces):
    """2-D: vertices counter-clockwise with face j the edge v_j -> v_{j+1}, faces in
    cyclic order from the first kept input row."""
    ang = np.array([np.arctan2(f[0][1], f[0][0]) for f in faces])
    order = np.argsort((ang - ang[0]) % (2 * np.pi), kind="stable")
    faces = [faces[k] for k in order]
    starts = []
    for n, _, idx in faces:
        t = np.array([-n[1], n[0]])
        starts.append(idx[np.argmin(v[idx] @ t)])
    nv = v[starts]
    return nv, [(n, o, np.array([j, (j + 1) % len(faces)])) for j, (n, o, _) in enumerate(faces)]


def _check_overlaps(rows, allv, vstart, eps):
    """Refuse two cells whose interiors meet (bounding boxes, facet separation, then an LP)."""
    C = len(rows)
    verts = [allv[vstart[c]:vstart[c + 1]] for c in range(C)]
    lo = np.array([v.min(0) for v in verts])
    hi = np.array([v.max(0) for v in verts])
    for i0 in range(0, C, 256):
        blk = slice(i0, min(C, i0 + 256))
        cand = np.all((lo[blk, None] < hi[None] - 10 * eps) & (lo[None] < hi[blk, None] - 10 * eps), axis=2)
        for di, j in zip(*np.nonzero(cand)):
            i = i0 + di
            if j <= i:
                continue
            (ni, oi), (nj, oj) = rows[i], rows[j]
            if np.any(np.all(verts[j] @ ni.T - oi >= -1e3 * eps, axis=0)):
                continue
            if np.any(np.all(verts[i] @ nj.T - oj >= -1e3 * eps, axis=0)):
                continue
            t, x = _interior_overlap(np.r_[ni, nj], np.r_[oi, oj])
            if t > 1e3 * eps:
                raise DecompositionError(
                    f"cells {i} and {j} overlap: a ball of radius {t:.3g} around "
                    f"{np.round(x, 12).tolist()} lies in both")


# ------------------------------------------------------------------ box worlds
def _as_bounds(bounds):
    b = np.asarray(bounds, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] < 1:
        raise DecompositionError(f"bounds must be a (d, 2) array of [lo, hi] rows, got shape {b.shape}")
    if not np.all(np.isfinite(b)) or np.any(b[:, 0] >= b[:, 1]):
        raise DecompositionError(f"bounds must be finite with lo < hi on every axis, got {b.tolist()}")
    return b


def decompose_boxes(bounds, boxes, *, method: str = "boxes"):
    """The free cells of the rectilinear grid induced by axis-aligned obstacle boxes.

    Host side (numpy), not jitted, vectorised. `bounds`: `(d, 2)` rows
    `[lo, hi]` of the world box; `boxes`: a list of `(d, 2)` obstacle boxes
    (clipped to the bounds; boxes outside it are ignored). The grid planes are
    the bounds' and the boxes' coordinates on each axis; every grid cell not
    inside an obstacle is one cell of the complex, so the complex is
    face-to-face by construction (merging grid cells would create
    T-junctions). With k boxes in general position there are up to `2k + 1`
    slabs per axis, so up to `(2k + 1)^d` cells, each with `2d` faces and `2^d`
    vertices. Face `2k` of a cell is its lower face on axis k, `2k + 1` the upper.
    """
    from .._complex import CellComplex

    B = _as_bounds(bounds)
    d = len(B)
    obs = []
    for i, bx in enumerate(boxes):
        bx = np.asarray(bx, dtype=np.float64)
        if bx.shape != (d, 2):
            raise DecompositionError(f"box {i}: expected a ({d}, 2) array, got shape {bx.shape}")
        if not np.all(np.isfinite(bx)) or np.any(bx[:, 0] >= bx[:, 1]):
            raise DecompositionError(f"box {i} must be finite with lo < hi on every axis, got {bx.tolist()}")
        c = np.clip(bx, B[:, :1], B[:, 1:])
        if np.all(c[:, 0] < c[:, 1]):
            obs.append(c)
    coords = [np.unique(np.concatenate([B[k], *[o[k] for o in obs]])) for k in range(d)]
    shape = tuple(len(c) - 1 for c in coords)
    occupied = np.zeros(shape, dtype=bool)
    for o in obs:
        sl = tuple(slice(np.searchsorted(coords[k], o[k, 0]), np.searchsorted(coords[k], o[k, 1]))
                   for k in range(d))
        occupied[sl] = True
    free = ~occupied
    C = int(free.sum())
    if C == 0:
        raise EmptyFreeSpaceError("the obstacle boxes cover the whole bounding box")
    ids = np.full(shape, -1, dtype=np.int64)
    ids[free] = np.arange(C)
    idx = np.argwhere(free)  # (C, d), row-major: the same order as ids
    lo = np.stack([coords[k][idx[:, k]] for k in range(d)], 1)
    hi = np.stack([coords[k][idx[:, k] + 1] for k in range(d)], 1)
    F = 2 * d
    normal = np.zeros((C, F, d))
    offset = np.zeros((C, F))
    neighbor = np.full((C, F), -1, dtype=np.int64)
    nface = np.full((C, F), -1, dtype=np.int64)
    for k in range(d):
        for s in (0, 1):
            j = 2 * k + s
            normal[:, j, k] = 1.0 if s else -1.0
            offset[:, j] = hi[:, k] if s else -lo[:, k]
            nb = idx.copy()
            nb[:, k] += 1 if s else -1
            ok = (nb[:, k] >= 0) & (nb[:, k] < shape[k])
            m = np.full(C, -1, dtype=np.int64)
            m[ok] = ids[tuple(nb[ok].T)]
            neighbor[:, j] = m
            nface[:, j] = np.where(m >= 0, 2 * k + (1 - s), -1)
    bits = ((np.arange(2 ** d)[:, None] >> np.arange(d)[None]) & 1).astype(np.float64)  # (2^d, d)
    vert = lo[:, None] + bits[None] * (hi - lo)[:, None]  # (C, 2^d, d)
    nv = 2 ** d
    pattern = np.stack([np.flatnonzero(bits[:, k] == s) for k in range(d) for s in (0, 1)])  # (F, 2^(d-1))
    fvi = (np.arange(C)[:, None, None] * nv + pattern[None]).reshape(-1)
    centre = 0.5 * (lo + hi)
    fcen = np.repeat(centre[:, None], F, axis=1)
    for k in range(d):
        fcen[:, 2 * k, k] = lo[:, k]
        fcen[:, 2 * k + 1, k] = hi[:, k]
    fstart = np.arange(C + 1) * F
    kw = dict(face_start=fstart, face_normal=normal.reshape(-1, d), face_offset=offset.reshape(-1),
              face_neighbor=neighbor.reshape(-1), face_neighbor_face=nface.reshape(-1),
              vertex_start=np.arange(C + 1) * nv, vertex=vert.reshape(-1, d), method=method)
    if d == 2:  # the 2-D convention: CCW vertices, face j = edge v_j -> v_{j+1}
        return _boxes_2d(CellComplex, lo, hi, neighbor, method)
    per = pattern.shape[1]
    return CellComplex._from_flat(**kw, face_vertex_index=fvi,
                                  face_vertex_start=np.arange(C * F + 1) * per,
                                  face_centroids=fcen.reshape(-1, d))


def _boxes_2d(cls, lo, hi, neighbor, method):
    """2-D boxes in the polygon convention: vertices (lo,lo),(hi,lo),(hi,hi),(lo,hi);
    faces bottom, right, top, left."""
    C = len(lo)
    v = np.stack([lo, np.c_[hi[:, 0], lo[:, 1]], hi, np.c_[lo[:, 0], hi[:, 1]]], 1)
    n = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    off = np.stack([-lo[:, 1], hi[:, 0], hi[:, 1], -lo[:, 0]], 1)
    # grid face order: 0 = x-lower (left), 1 = x-upper (right), 2 = y-lower (bottom), 3 = y-upper (top)
    perm = np.array([2, 1, 3, 0])  # polygon face -> grid face
    inv = np.argsort(perm)  # grid face -> polygon face
    nb = neighbor[:, perm]
    grid_partner = np.array([1, 0, 3, 2])
    nf = np.where(nb >= 0, inv[grid_partner[perm]][None].repeat(C, 0), -1)
    return cls._from_flat(face_start=np.arange(C + 1) * 4, face_normal=np.tile(n, (C, 1)),
                          face_offset=off.reshape(-1), face_neighbor=nb.reshape(-1),
                          face_neighbor_face=nf.reshape(-1), vertex_start=np.arange(C + 1) * 4,
                          vertex=v.reshape(-1, 2), method=method)


# ------------------------------------------------------- hyperplane arrangements
def decompose_arrangement(bounds, obstacles, *, method: str = "arrangement", tol: float = 1e-9):
    """The free cells of the arrangement of the obstacles' facet hyperplanes.

    Host side (numpy + scipy), not jitted. `bounds`: `(d, 2)` world box;
    `obstacles`: convex H-polytopes `(A, b)` (`A x <= b` inside). The box is
    split by every facet hyperplane of every obstacle (each hyperplane cuts the
    whole box, which keeps the complex face-to-face); the cells inside no
    obstacle are kept. m hyperplanes make O(m^d) cells (at most
    sum_{i<=d} C(m, i)), so this is for small inputs.
    """
    from .._complex import CellComplex

    B = _as_bounds(bounds)
    d = len(B)
    box_n = np.concatenate([-np.eye(d), np.eye(d)])
    box_o = np.concatenate([-B[:, 0], B[:, 1]])
    obs = [_as_polytope(p, i, d) for i, p in enumerate(obstacles)]
    scale = float(np.max(np.abs(B))) or 1.0
    eps = tol * scale
    planes = []
    for n, o in obs:
        for a, b in zip(n, o):
            if any((np.allclose(a, p) and abs(b - q) <= 1e3 * eps) or
                   (np.allclose(a, -p) and abs(b + q) <= 1e3 * eps) for p, q in planes):
                continue
            planes.append((a, b))
    corners = B[np.arange(d), ((np.arange(2 ** d)[:, None] >> np.arange(d)[None]) & 1)]
    cells = [(box_n, box_o, corners)]
    for a, b in planes:
        out = []
        for n, o, v in cells:
            s = v @ a - b
            if s.max() > 1e3 * eps and s.min() < -1e3 * eps:
                for sg in (1.0, -1.0):
                    n2, o2 = np.r_[n, sg * a[None]], np.r_[o, sg * b]
                    x, r, status = _chebyshev(n2, o2)
                    if status != "ok" or r <= 1e3 * eps:
                        continue
                    from scipy.spatial import HalfspaceIntersection

                    v2 = HalfspaceIntersection(np.c_[n2, -o2], x).intersections
                    out.append((n2, o2, v2))
            else:
                out.append((n, o, v))
        cells = out
    keep = []
    for n, o, v in cells:
        x, _, _ = _chebyshev(n, o)
        if not any(np.all(A @ x < b) for A, b in obs):
            keep.append((n, o))
    if not keep:
        raise EmptyFreeSpaceError("the obstacles cover the whole bounding box")
    return CellComplex.from_polytopes(keep, method=method, tol=tol)


# --------------------------------------------------- sampled configuration spaces
def _lattice(d, m):
    """Barycentric coordinates (K, d+1) of the points k/m, k a composition of m."""
    if m == 1:
        return np.eye(d + 1)
    out = []

    def rec(prefix, left, slots):
        if slots == 1:
            out.append(prefix + [left])
            return
        for k in range(left + 1):
            rec(prefix + [k], left - k, slots - 1)

    rec([], m, d + 1)
    return np.array(out, dtype=np.float64) / m


def simplex_complex(points, simplices, neighbors, keep, *, method="sampled"):
    """A complex from a Delaunay triangulation (scipy conventions: face i of a
    simplex is opposite its vertex i, `neighbors[s, i]` the simplex across it),
    restricted to the simplices where `keep` holds (vectorised)."""
    from .._complex import CellComplex

    d = points.shape[1]
    sel = np.flatnonzero(keep)
    C = len(sel)
    new = np.full(len(simplices), -1, dtype=np.int64)
    new[sel] = np.arange(C)
    S = simplices[sel]  # (C, d+1)
    P = points[S]  # (C, d+1, d)
    F = d + 1
    normal = np.zeros((C, F, d))
    offset = np.zeros((C, F))
    for i in range(F):
        others = [k for k in range(F) if k != i]
        Q = P[:, others]  # (C, d, d)
        E = Q[:, 1:] - Q[:, :1]  # (C, d-1, d)
        # normal: the null vector of E, via the cofactors of [E; e]
        nv = np.zeros((C, d))
        for k in range(d):
            M = np.concatenate([E, np.broadcast_to(np.eye(d)[k], (C, 1, d))], axis=1)
            nv[:, k] = np.linalg.det(M)
        nv /= np.linalg.norm(nv, axis=1, keepdims=True)
        o = np.einsum("cd,cd->c", nv, Q[:, 0])
        flip = np.einsum("cd,cd->c", nv, P[:, i]) > o  # the opposite vertex must be inside
        nv[flip] *= -1
        o[flip] *= -1
        normal[:, i], offset[:, i] = nv, o
    nb = neighbors[sel]
    nb_new = np.where(nb >= 0, new[np.maximum(nb, 0)], -1)
    # local index in the neighbour: the position of the neighbour's vertex not in this simplex
    nface = np.full((C, F), -1, dtype=np.int64)
    for i in range(F):
        ok = nb_new[:, i] >= 0
        m = nb[ok, i]
        ms = simplices[m]  # (k, F)
        mine = S[ok]
        inside = (ms[:, :, None] == mine[:, None, :]).any(-1)  # (k, F)
        nface[ok, i] = np.argmin(inside, axis=1)
    pattern = np.array([[k for k in range(F) if k != i] for i in range(F)])
    fvi = (np.arange(C)[:, None, None] * F + pattern[None]).reshape(-1)
    fcen = P[:, pattern].mean(2)  # (C, F, d)
    kw = dict(face_start=np.arange(C + 1) * F, face_normal=normal.reshape(-1, d),
              face_offset=offset.reshape(-1), face_neighbor=nb_new.reshape(-1),
              face_neighbor_face=nface.reshape(-1), vertex_start=np.arange(C + 1) * F,
              vertex=P.reshape(-1, d), method=method)
    if d == 2:
        raise NotImplementedError  # handled by the caller through from_polygons
    return CellComplex._from_flat(**kw, face_vertex_index=fvi, face_vertex_start=np.arange(C * F + 1) * d,
                                  face_centroids=fcen.reshape(-1, d))


def _samples(key, n, d):
    if isinstance(key, (int, np.integer)) or key is None:
        return np.random.default_rng(key).random((n, d))
    import jax

    return np.asarray(jax.random.uniform(key, (n, d), dtype=np.float32), dtype=np.float64)


def decompose_sampled(is_free, bounds, n_samples: int = 2000, resolution: float | None = None, key=0,
                      *, batch: int = 1 << 16, max_divisions: int = 32, method: str = "sampled",
                      return_info: bool = False):
    """A simplicial complex of a configuration space known through a collision checker.

    Host side (numpy + scipy.spatial.Delaunay), not jitted. `is_free(q)` takes
    an `(N, d)` float64 array of configurations and returns `(N,)` bools;
    `bounds` is the `(d, 2)` configuration box; `n_samples` uniform samples
    (from `key`: a `jax.random` key or an int seed) that `is_free` accepts,
    together with the box corners, are triangulated (Delaunay), and a simplex
    is kept only when every point of a barycentric lattice in it is free: its
    vertices, points on its edges and inside it, no two neighbours farther
    apart than `resolution` (default: 1/50 of the box diagonal). Every point of
    a kept simplex is therefore within `resolution` of a configuration checked
    free.

    This is **resolution-complete, not exact**: an obstacle region thinner than
    `resolution` can slip between the checked configurations. Checking with an
    inflated obstacle (a clearance margin that covers how far the robot moves
    when the configuration moves by `resolution`) makes it exact; see
    docs/higher-dimensions.md. Simplices flatter than 1e-12 of the box volume
    are dropped, and so are simplices whose longest edge exceeds
    `max_divisions * resolution` (their lattice would be too large; near the
    box corners). With `return_info` a dict of counts (samples, free samples,
    simplices, kept, configurations checked) is returned as well.
    """
    from scipy.spatial import Delaunay

    B = _as_bounds(bounds)
    d = len(B)
    ext = B[:, 1] - B[:, 0]
    if resolution is None:
        resolution = float(np.linalg.norm(ext)) / 50
    if not resolution > 0:
        raise ValueError(f"resolution must be > 0, got {resolution}")

    def check(q):
        out = np.empty(len(q), dtype=bool)
        for i in range(0, len(q), batch):
            r = np.asarray(is_free(q[i:i + batch])).reshape(-1)
            if r.shape != (len(q[i:i + batch]),):
                raise ValueError(f"is_free must return one bool per configuration, got shape {r.shape}")
            out[i:i + batch] = r.astype(bool)
        return out

    u = _samples(key, int(n_samples), d)
    q = B[:, 0] + u * ext
    corners = B[np.arange(d), ((np.arange(2 ** d)[:, None] >> np.arange(d)[None]) & 1)]
    pts = np.concatenate([corners, q])
    free = check(pts)
    pts_free = pts[free]
    if len(pts_free) < d + 1:
        raise EmptyFreeSpaceError(f"only {len(pts_free)} of {len(pts)} samples are free")
    tri = Delaunay(pts_free)
    S, P = tri.simplices, pts_free[tri.simplices]
    E = P[:, 1:] - P[:, :1]
    vol = np.abs(np.linalg.det(E)) / factorial(d)
    ok = vol > 1e-12 * float(np.prod(ext))
    ii, jj = np.triu_indices(d + 1, 1)
    edge = np.linalg.norm(P[:, ii] - P[:, jj], axis=-1).max(1)
    m = np.maximum(np.ceil(edge / resolution), 1).astype(int)
    too_big = m > max_divisions  # would need more than max_divisions^d checks: dropped, not checked coarsely
    ok &= ~too_big
    n_checked = 0
    for mm in np.unique(m[ok]):
        rows = np.flatnonzero(ok & (m == mm))
        lat = _lattice(d, int(mm))
        lat = lat[(lat > 0).sum(1) > 1] if len(lat) > d + 1 else lat[:0]  # vertices already checked
        if len(lat) == 0:
            continue
        per = max(1, (1 << 18) // len(lat))
        for i in range(0, len(rows), per):
            r = rows[i:i + per]
            x = np.einsum("kv,cvd->ckd", lat, P[r]).reshape(-1, d)
            n_checked += len(x)
            ok[r] &= check(x).reshape(len(r), len(lat)).all(1)
    if not ok.any():
        raise EmptyFreeSpaceError("no simplex passed the collision check")
    if d == 2:
        from .._complex import CellComplex

        polys = []
        for s in S[ok]:
            v = pts_free[s]
            a, b = v[1] - v[0], v[2] - v[0]
            if a[0] * b[1] - a[1] * b[0] < 0:
                v = v[[0, 2, 1]]
            polys.append(v)
        cx = CellComplex.from_polygons(polys, method=method)
    else:
        cx = simplex_complex(pts_free, S, tri.neighbors, ok, method=method)
    info = dict(samples=len(pts), free_samples=int(free.sum()), simplices=len(S), kept=int(ok.sum()),
                configurations_checked=int(len(pts) + n_checked), resolution=float(resolution),
                dropped_too_big=int(too_big.sum()))
    return (cx, info) if return_info else cx

