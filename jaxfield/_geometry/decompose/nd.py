"""Convex cell complexes in R^d: general H-polytopes, box worlds, hyperplane
arrangements and sampled configuration spaces.

Host side (numpy + scipy), nothing here is jitted. Every builder returns a
face-to-face `CellComplex` accepted by `jaxfield.build_field(cx, goal=...)`.

* `CellComplex.from_polytopes` (`_geometry/polytopes.py`): the general route,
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

from ..._errors import DecompositionError, EmptyFreeSpaceError

from ..polytopes import _as_polytope, _chebyshev

__all__ = ["decompose_boxes", "decompose_arrangement", "decompose_sampled"]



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
    from ..complex import CellComplex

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
    from ..complex import CellComplex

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
    from ..complex import CellComplex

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
        from ..complex import CellComplex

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

