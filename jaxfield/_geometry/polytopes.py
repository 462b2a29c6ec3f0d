"""H-polytopes to a face-to-face `CellComplex` (host side, numpy + scipy).

`polytope_complex` is the general route behind `CellComplex.from_polytopes`:
one LP and one `scipy.spatial.HalfspaceIntersection` per cell, with checks for
empty, unbounded, lower-dimensional and overlapping cells and for T-junctions.
It takes the complex class as an argument, so this module sits below
`complex.py` in the geometry layer (the n-D builders of `decompose/nd.py` use
its helpers too).
"""

from __future__ import annotations

import numpy as np

from .._errors import DecompositionError

__all__ = ["polytope_complex"]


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
