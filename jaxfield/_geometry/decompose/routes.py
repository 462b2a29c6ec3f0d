"""Cells split where their shortest paths to the goal part ways (host side).

A convex cell has one exit face, so when the shortest paths from one part of
the cell leave through another face than those from the rest (the cell is
crossed by a boundary of the shortest-path map: where two routes around an
obstacle are equally long, or where the anchor changes), the field of that part
follows the wrong route. `split_routes` cuts such cells along a straight chord
that approximates that boundary:

* the cell's boundary is sampled (`samples_per_edge` points per edge, just
  inside), each sample labelled by the face its shortest path leaves the cell
  by; the longest run of samples that do not take the cell's majority face
  gives two transition points, found by bisection (so the chord's ends are on
  the map's boundary between the routes);
* the chord is extended straight through the neighbouring cells until it meets
  the free-space boundary or ends (snapped) at a vertex, splitting every cell
  it crosses in two, so the complex stays face-to-face (no T-junction); an end
  within `snap` of an edge's length from a vertex is moved onto it;
* a cut that would come too close to the goal, or leave a sliver, is dropped.

A cell whose shortest paths all leave by one face can still need two fields:
its part behind a door jamb and its part that sees past it head for different
anchors, or the anchor lies where the cell's other faces do not let an
attractor reach (a wall collinear with the exit face). Such cells (the extra
length of flowing to one attractor is large) are cut the same way with the
samples labelled by their anchor; the boundary between two anchors where one is
the other's parent is the straight extension of the path's last leg, so the
chord is exact there.

Near such a boundary both routes have about the same length, so a straight
chord costs little where it deviates from the curved boundary. Rounds repeat
with the new cells' votes. Every cut splits convex cells into convex cells.
"""

from __future__ import annotations

import numpy as np

from ..complex import CellComplex, advance_within, clamp_to_face, face_hit, padded_faces
from ..geodesic import cell_samples, geodesic, path_exit_faces

__all__ = ["split_routes"]


def _key(a, b) -> bytes:
    return np.asarray(a, np.float64).tobytes() + np.asarray(b, np.float64).tobytes()


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _shares(cx: CellComplex, geo, goal_cell: int, excess: float, funnel: float = np.inf):
    """Each cell's majority exit face (local index) and whether to split it: the
    area of the cell whose shortest paths leave by another face, weighted by
    how much longer they become when forced through the majority face (the best
    of 9 points on it), exceeds `excess` of the cell's mean distance. Also each
    cell's majority anchor and whether to split it between its anchors: the
    extra length of flowing to one attractor (`_funnel`) exceeds `funnel` of the
    cell's mean distance, and no face split is due. Returns `(major, split,
    anchor, split_anchor)`."""
    pts, cell, w = cell_samples(cx)
    dist, anc = geo.query(pts, cell)
    face = path_exit_faces(geo, pts, cell, anc)
    rows = cx.face_start[cell] + np.maximum(face, 0)
    good = face >= 0
    votes = np.bincount(rows[good], w[good], minlength=len(cx.face_offset))
    best = np.maximum.reduceat(votes, cx.face_start[:-1])
    total = np.bincount(cell, w, minlength=cx.n_cells)
    share = best / np.maximum(total, 1e-300)
    is_best = (votes == best[cx.face_cell]) & (votes > 0)
    major = np.full(cx.n_cells, -1, dtype=np.int64)
    hit = np.flatnonzero(is_best)[::-1]
    major[cx.face_cell[hit]] = cx.face_local[hit]
    share[goal_cell] = 1.0
    cand = np.flatnonzero((share < 1.0 - 1e-9) & (major >= 0))
    split = np.zeros(cx.n_cells, bool)
    mean_d = np.bincount(cell, w * np.where(np.isfinite(dist), dist, 0.0), minlength=cx.n_cells)
    amaj, f_extra = _funnel(cx, geo, major, goal_cell, pts, cell, w, dist, anc, face)
    by_anchor = f_extra > funnel * np.maximum(mean_d, 1e-300)
    by_anchor[goal_cell] = False
    if len(cand) == 0:
        return major, split, amaj, by_anchor
    # the majority face of each candidate, 9 points on it, their distances
    r = cx.face_start[cand] + major[cand]
    a, b = cx.vertex[r], cx.vertex[cx._next_vertex[r]]
    t = np.linspace(0.02, 0.98, 9)
    fy = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]  # (K, 9, 2)
    fy_in = fy + 1e-6 * (cx.centroids[cand][:, None, :] - fy)
    dy = geo.query(fy_in.reshape(-1, 2), np.repeat(cand, 9))[0].reshape(-1, 9)
    pos = np.full(cx.n_cells, -1)
    pos[cand] = np.arange(len(cand))
    sel = np.flatnonzero((pos[cell] >= 0) & (face != major[cell]) & (face >= 0) & np.isfinite(dist))
    k = pos[cell[sel]]
    forced = np.min(np.linalg.norm(pts[sel, None, :] - fy[k], axis=2) + dy[k], axis=1)
    extra = np.bincount(cell[sel], w[sel] * np.maximum(forced - dist[sel], 0.0), minlength=cx.n_cells)
    split = extra > excess * np.maximum(mean_d, 1e-300)
    split[goal_cell] = False
    return major, split, amaj, by_anchor & ~split


def _funnel(cx: CellComplex, geo, major, goal_cell: int, pts, cell, w, dist, anc, face,
            clearance: float = 0.05):
    """Each cell's majority anchor (among the samples that leave by its majority
    face) and the area-weighted extra length, over the cell's samples, of flowing
    to one attractor: where the segment from the centroid to that anchor crosses
    the majority face (kept `clearance` face lengths off its ends), moved towards
    the anchor as far as the cell's other faces allow - the geodesic cell field's
    attractor without its offsets. Large where one attractor cannot serve the cell:
    several anchors behind one exit face, or an anchor that the other faces'
    half-planes put out of reach (Proposition 2's admissible set)."""
    C, nn = cx.n_cells, len(geo.nodes)
    amaj = np.full(C, -1, dtype=np.int64)
    extra = np.zeros(C)
    good = (anc >= 0) & (face >= 0) & (face == major[cell])
    if not good.any():
        return amaj, extra
    key, inv = np.unique(cell[good] * nn + anc[good], return_inverse=True)
    wk = np.bincount(inv, w[good])
    kc = key // nn
    order = np.lexsort((-wk, kc))
    first = np.ones(len(order), bool)
    first[1:] = kc[order][1:] != kc[order][:-1]
    amaj[kc[order][first]] = (key % nn)[order][first]
    cells = np.flatnonzero((amaj >= 0) & (major >= 0))
    cells = cells[cells != goal_cell]
    if len(cells) == 0:
        return amaj, extra
    _, valid, N, O = padded_faces(cx)
    e = major[cells]
    A = geo.nodes[amaj[cells]]
    q, _ = clamp_to_face(cx, cells, e, face_hit(cx, cells, e, A), clearance)
    p = advance_within(N[cells], O[cells], valid[cells], e, q, A, 0.0)
    m = np.arange(len(cells))
    dp = geo.query(p)[0]
    pos = np.full(C, -1)
    pos[cells] = m
    sel = np.flatnonzero((pos[cell] >= 0) & np.isfinite(dist))
    k = pos[cell[sel]]
    cost = np.linalg.norm(pts[sel] - p[k], axis=1) + dp[k] - dist[sel]
    cost = np.where(np.isfinite(cost), np.maximum(cost, 0.0), 0.0)
    extra += np.bincount(cell[sel], w[sel] * cost, minlength=C)
    return amaj, extra


def _boundary_point(V, u):
    """Point at boundary parameter u (edge floor(u), fraction u - floor(u)) of polygon V."""
    k = np.floor(u).astype(np.int64) % len(V)
    t = u - np.floor(u)
    return V[k] + t[:, None] * (V[(k + 1) % len(V)] - V[k])


def _chords(cx: CellComplex, geo, cells, major, samples_per_edge: int, by_anchor=None):
    """Transition points (boundary parameters) of the longest minority run of each
    cell's boundary labels; rows of (cell, u_a, u_b) for cells with one. A label
    is the face the sample's shortest path leaves by, or where `by_anchor` (C,)
    is set its anchor (`major` then holds the cell's majority anchor)."""
    if by_anchor is None:
        by_anchor = np.zeros(cx.n_cells, bool)

    def labels(x, own):
        _, an = geo.query(x, own)
        return np.where(by_anchor[own], an, path_exit_faces(geo, x, own, an))

    m = samples_per_edge
    jobs = []
    pts, owner, upar = [], [], []
    for c in cells:
        V = cx.vertices[c]
        F = len(V)
        u = (np.arange(F * m) + 0.5) / m
        x = _boundary_point(V, u)
        x = x + 1e-6 * (cx.centroids[c] - x)
        pts.append(x)
        owner.append(np.full(len(x), c))
        upar.append(u)
    if not pts:
        return []
    X, own = np.concatenate(pts), np.concatenate(owner)
    lab = labels(X, own)
    lo = 0
    for c, u in zip(cells, upar):
        n = len(u)
        L = lab[lo:lo + n]
        lo += n
        minority = (L >= 0) & (L != major[c])
        if minority.all() or not minority.any():
            continue
        # the longest cyclic run of minority samples
        start = int(np.flatnonzero(~minority)[0])
        roll = np.roll(minority, -start)
        best, cur, best_end = 0, 0, -1
        for i, v in enumerate(roll):
            cur = cur + 1 if v else 0
            if cur > best:
                best, best_end = cur, i
        i1 = (best_end - best + 1 + start) % n  # first minority sample
        i2 = (best_end + start) % n  # last minority sample
        F = len(cx.vertices[c])
        ua, ub = u[(i1 - 1) % n], u[i1]  # majority -> minority
        va, vb = u[i2], u[(i2 + 1) % n]  # minority -> majority
        if ub < ua:
            ub += F
        if vb < va:
            vb += F
        jobs.append([c, ua, ub, va, vb, major[c]])
    if not jobs:
        return []
    # bisect every transition at once: label == major on the a side
    J = np.array(jobs, dtype=np.float64)
    cellj = J[:, 0].astype(np.int64)
    a = np.concatenate([J[:, 1], J[:, 4]])
    b = np.concatenate([J[:, 2], J[:, 3]])  # a: majority side, b: minority side
    cc = np.concatenate([cellj, cellj])
    maj = np.concatenate([J[:, 5], J[:, 5]]).astype(np.int64)
    vs, cnt = cx.vertex_start[cc], np.diff(cx.vertex_start)[cc]
    for _ in range(16):
        mid = 0.5 * (a + b)
        k = np.floor(mid).astype(np.int64) % cnt
        t = (mid - np.floor(mid))[:, None]
        p0, p1 = cx.vertex[vs + k], cx.vertex[vs + (k + 1) % cnt]
        x = p0 + t * (p1 - p0)
        x = x + 1e-6 * (cx.centroids[cc] - x)
        lab = labels(x, cc)
        is_maj = (lab == maj) | (lab < 0)
        a = np.where(is_maj, mid, a)
        b = np.where(is_maj, b, mid)
    k = len(cellj)
    ends = 0.5 * (a + b)
    return [(int(c), float(p), float(q)) for c, p, q in zip(cellj, ends[:k], ends[k:])]


class _Cells:
    """Mutable convex cells with a directed-edge map (for face-to-face cuts)."""

    def __init__(self, polys):
        self.cells = [np.asarray(v, np.float64).copy() for v in polys]
        self.edges = {}
        for c, v in enumerate(self.cells):
            self._add(c, v)

    def _add(self, c, v):
        for i in range(len(v)):
            self.edges[_key(v[i], v[(i + 1) % len(v)])] = c

    def _remove(self, v):
        for i in range(len(v)):
            self.edges.pop(_key(v[i], v[(i + 1) % len(v)]), None)

    def neighbour(self, c, i):
        v = self.cells[c]
        return self.edges.get(_key(v[(i + 1) % len(v)], v[i]), -1)

    def replace(self, c, pieces):
        self._remove(self.cells[c])
        self.cells[c] = pieces[0]
        self._add(c, pieces[0])
        ids = [c]
        for p in pieces[1:]:
            self.cells.append(p)
            self._add(len(self.cells) - 1, p)
            ids.append(len(self.cells) - 1)
        return ids


def _split(v, x, y):
    """Split convex polygon v (CCW) by the chord from x to y, each given as
    (edge index, point, vertex index or -1). Returns the two CCW pieces."""
    ring, ix, iy = [], -1, -1
    for i in range(len(v)):
        ring.append(v[i])
        if x[2] == i:
            ix = len(ring) - 1
        if y[2] == i:
            iy = len(ring) - 1
        if x[0] == i and x[2] < 0:
            ring.append(x[1])
            ix = len(ring) - 1
        if y[0] == i and y[2] < 0:
            ring.append(y[1])
            iy = len(ring) - 1
    n = len(ring)
    p1 = [ring[(ix + k) % n] for k in range((iy - ix) % n + 1)]
    p2 = [ring[(iy + k) % n] for k in range((ix - iy) % n + 1)]
    return np.array(p1), np.array(p2)


def _on_edge(v, p, snap):
    """(edge, point, vertex) for a point p on polygon v's boundary, snapped to a
    vertex within `snap` edge lengths of it."""
    n = len(v)
    best = None
    for i in range(n):
        a, b = v[i], v[(i + 1) % n]
        d = b - a
        L2 = float(d @ d)
        t = float(np.clip((p - a) @ d / L2, 0.0, 1.0))
        dist = float(np.linalg.norm(a + t * d - p))
        if best is None or dist < best[0]:
            best = (dist, i, t)
    _, i, t = best
    if t <= snap:
        return (i, v[i], i)
    if t >= 1 - snap:
        return ((i + 1) % n, v[(i + 1) % n], (i + 1) % n)
    a, b = v[i], v[(i + 1) % n]
    return (i, a + t * (b - a), -1)


def _exit(v, start_edge, p, d):
    """Where the ray p + s d (s > 0) leaves convex polygon v, other than edge start_edge."""
    n = len(v)
    best = None
    for i in range(n):
        if i == start_edge:
            continue
        a, b = v[i], v[(i + 1) % n]
        e = b - a
        den = _cross(d, e)
        if abs(den) < 1e-300:
            continue
        s = _cross(a - p, e) / den
        t = _cross(a - p, d) / den
        if s > 1e-12 and -1e-9 <= t <= 1 + 1e-9 and (best is None or s < best[0]):
            best = (s, i, min(max(t, 0.0), 1.0))
    return best


def _cut(cells: _Cells, c, x, y, snap, goal, goal_keep, min_area):
    """The pieces of every cell the extended chord x-y of cell c crosses, or None."""
    out = {}
    v = cells.cells[c]
    if x[2] >= 0 and y[2] >= 0 and ((x[2] - y[2]) % len(v) in (1, len(v) - 1) or x[2] == y[2]):
        return None
    if x[0] == y[0] and (x[2] < 0 or y[2] < 0):
        return None
    out[c] = _split(v, x, y)
    direction = {0: y[1] - x[1], 1: x[1] - y[1]}
    for side, end in ((0, y), (1, x)):
        cur, e, cell_now = end, None, c
        d = direction[side]
        steps = 0
        while cur[2] < 0 and steps < 10_000:  # an end inside an edge: continue beyond it
            steps += 1
            m = cells.neighbour(cell_now, cur[0])
            if m < 0:
                break
            if m in out:
                return None
            w = cells.cells[m]
            # the same point on m's (reversed) edge
            n = len(w)
            a = cells.cells[cell_now][cur[0]]
            j = next(i for i in range(n) if np.array_equal(w[(i + 1) % n], a))
            hit = _exit(w, j, cur[1], d)
            if hit is None:
                return None
            _, i2, t2 = hit
            a2, b2 = w[i2], w[(i2 + 1) % n]
            if t2 <= snap:
                nxt = (i2, a2, i2)
            elif t2 >= 1 - snap:
                nxt = ((i2 + 1) % n, b2, (i2 + 1) % n)
            else:
                nxt = (i2, a2 + t2 * (b2 - a2), -1)
            here = (j, cur[1], -1)
            if nxt[2] >= 0 and (nxt[2] == j or nxt[2] == (j + 1) % n):
                return None
            out[m] = _split(w, here, nxt)
            cur, cell_now = nxt, m
    # no sliver, the goal kept away from the cut
    for k, (p1, p2) in out.items():
        for p in (p1, p2):
            if len(p) < 3 or _area(p) < min_area:
                return None
            e = np.roll(p, -1, 0) - p
            # strictly convex corners, to rounding of the piece's own size (not of
            # its coordinates: far from the origin that refused every cut)
            if np.any(_cross(e, np.roll(e, -1, 0)) <= 1e-12 * float(np.ptp(p, axis=0).max()) ** 2):
                return None
        if goal is not None and goal_inside(cells.cells[k], goal):
            for p in (p1, p2):
                if goal_inside(p, goal) and _clearance(p, goal) < goal_keep:
                    return None
            if not (goal_inside(p1, goal) or goal_inside(p2, goal)):
                return None  # the cut passes through the goal
    return out


def _area(v):
    """Area of polygon v, from its first vertex (exact far from the origin too)."""
    v = v - v[0]
    return 0.5 * abs(float(np.sum(_cross(v, np.roll(v, -1, 0)))))


def goal_inside(v, g):
    e = np.roll(v, -1, 0) - v
    return bool(np.all(_cross(e, g - v) > 0))


def _clearance(v, g):
    e = np.roll(v, -1, 0) - v
    return float(np.min(_cross(e, g - v) / np.linalg.norm(e, axis=1)))


def split_routes(cx: CellComplex, goal, *, rounds: int = 2, excess: float = 0.01, funnel: float = 0.03,
                 snap: float = 0.1,
                 samples_per_edge: int = 8, min_area: float = 1e-6, method: str | None = None,
                 return_geodesic: bool = False):
    """A 2-D complex whose cells are split where their shortest paths part ways
    (host side; see the module docstring).

    `excess`: a cell is split when the part of it whose shortest paths leave by
    another face than the majority would, forced through the majority face, add
    more than this fraction of the cell's (area-weighted) mean distance to the goal.
    `funnel`: a cell whose exit faces agree is split between its anchors (the
    chord labels are the samples' anchors) when flowing to a single attractor
    (see `_funnel`) adds more than this fraction of its mean distance: several
    anchors behind one door, or an anchor its other faces put out of reach
    (office: 1.204 -> 1.024 in p90). `snap`: chord ends within this fraction of an edge's
    length from a vertex are moved onto it. `min_area`: no piece smaller than
    this fraction of the map's bounding-box area (1e-6: on a 64 x 64 grid map the
    cuts that matter make pieces of a tenth of a grid cell, and 1e-4 refused them all). Returns a new `CellComplex`
    (the input when nothing is split); with `return_geodesic`, also the
    `Geodesic` of the returned complex when the last round computed it (else None).
    """
    if cx.dim != 2:
        raise ValueError(f"split_routes needs a 2-D complex, this one is {cx.dim}-D")
    goal = np.asarray(goal, np.float64).reshape(2)
    lo, hi = cx.bounds
    area_floor = min_area * float(np.prod(hi - lo))
    method = method or cx.method
    cur, geo = cx, None
    for _ in range(rounds):
        geo = geodesic(cur, goal)
        major, need, amaj, by_anchor = _shares(cur, geo, geo.goal_cell, excess, funnel)
        todo = np.flatnonzero(need | by_anchor)
        if len(todo) == 0:
            break
        chords = _chords(cur, geo, todo, np.where(by_anchor, amaj, major), samples_per_edge, by_anchor)
        if not chords:
            break
        cells = _Cells(cur.vertices)
        gclear = _clearance(cur.vertices[geo.goal_cell], goal)
        touched = set()
        done = 0
        # the largest cells first
        area = np.array([_area(v) for v in cur.vertices])
        for c, ua, ub in sorted(chords, key=lambda t: -area[t[0]]):
            if c in touched:
                continue
            v = cells.cells[c]
            P = _boundary_point(v, np.array([ua]))[0]
            Q = _boundary_point(v, np.array([ub]))[0]
            x = _on_edge(v, P, snap)
            y = _on_edge(v, Q, snap)
            pieces = _cut(cells, c, x, y, snap, goal, 0.5 * gclear, area_floor)
            if pieces is None or touched & set(pieces):
                continue
            for k, pp in pieces.items():
                touched.update(cells.replace(k, list(pp)))
            done += 1
        if not done:
            break
        cur, geo = CellComplex.from_polygons(cells.cells, method=method), None
    return (cur, geo) if return_geodesic else cur
