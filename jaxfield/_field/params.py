"""The field's parameters, all in one place (host side, numpy): which face rows
share a parameter row (`face_slots`), the default attractors, the families of
face and cell vector fields of section IV-D, their admissible sets, and
`apply_families`, which puts a family's parameters into a packed field.

Face fields (one constant vector per face slot, see `face_slots`):

* `"geodesic"` (default): along the shortest path to the goal. On a face the
  plan crosses, the direction from the point where the exiting cell's shortest
  paths cross it to the attractor of the cell they enter (the goal in the goal
  cell), or, where the two cells' paths head for different anchors (they bend
  at a corner past the face), to the exiting cell's anchor moved off its corner
  when that lies beyond the face; on any other face, from its centroid to its
  own cell's attractor. Both are admissible up to the margin (an attractor
  inside Proposition 2's set makes them satisfy Definition 3 weakly), then
  projected as below;
* `"normal"`: perpendicular to the face - inward, outward on the exit face
  (the paper's default until the geodesic plan; admissible by construction);
* `"toward-exit"`: aim from the face's centroid at the cell's exit-face centroid
  (the goal in the goal cell; for a face the plan crosses, at the exit of the cell
  the trajectory enters), as much as the constraints allow: short paths;
* `"away-from-exit"`: the opposite direction, as far as allowed: fewer sharp turns;
* `"centroid"`: aim at the centroid of the cell the face field pushes into.

Each desired direction is made admissible as the paper says: it is projected onto
each violated constraint `a . V >= m` in turn (repeated until none is violated),
then, if that did not converge, moved along the great circle toward the
perpendicular vector (which is always admissible) just far enough. The constraints
of a slot are those of Definition 3 in EVERY cell using it (both cells of a
crossed face), plus the goal-cell cone condition; `m = min(margin, a . V_normal / 2)`,
so the result is strictly admissible with margin > 0.

Cell fields (the attractor p of `unit(p - x)` per intermediate cell):

* `"geodesic"` (default): the cell's *anchor* - the next bend of its shortest
  paths, or the goal where the cell sees it (`jaxfield._plan.plan_anchors`) -
  placed inside Proposition 2's set. From the point q where the segment from
  the cell's centroid to the anchor crosses the exit face (kept `clearance`
  times the face's length away from the face's ends, which are obstacle
  corners or other cells' corners), p moves towards the anchor as far as the
  set allows: p = q + t (anchor - q), t <= 1 the largest step that keeps p
  inside every other face's half-space (by half q's distance to it, at most
  the clearance). So p is the anchor when the anchor is admissible, and the
  admissible point on the way to it otherwise. A cell without an anchor keeps
  the exit centroid;
* `"exit-centroid"`: the exit face's centroid (the default until the
  geodesic plan);
* `"exit-point"`: a point of the exit face, `(1 - t) y_0 + t y_1` for its first and
  last vertex, `t = exit_point` in [0, 1];
* `"beyond-exit"`: the exit centroid moved `depth` cell diameters along the exit
  face's outward normal, clamped to 90 % of the largest admissible step (p must stay
  inside every other face's half-space, Proposition 2);
* `"constant"`: where the cell minus its exit face is unbounded in a direction `u`
  with `u . n_e > 0` (a small LP: `n_e . u > 0`, `n_f . u <= 0` for every other
  face, which is exactly condition 1 of Definition 2 - every ray along u leaves
  the cell through its exit face), the cell field is the constant `u` (the most
  exit-aligned such direction; cell kind 2, `attractor` row = u). Other cells
  keep the exit centroid. (`constant_distance` is accepted and unused: constant
  fields used to be approximated by a far attractor.)
"""

from __future__ import annotations

import weakref

import numpy as np

from .._geometry.complex import CellComplex, advance_within, clamp_to_face, face_hit, padded_faces
from .pack import pad_rows, shift, to_device
from .._plan import Plan, plan_anchors
from .types import CELL_CONSTANT, CELL_INTERMEDIATE

__all__ = ["FACE_FIELDS", "CELL_FIELDS", "DEFAULT_OPTIONS", "face_slots", "default_attractors",
           "face_vectors", "slot_constraints", "attractors", "admissible", "apply_families",
           "pad_params", "geodesic_attractors", "geodesic_face_vectors"]

FACE_FIELDS = ("geodesic", "normal", "toward-exit", "away-from-exit", "centroid")
CELL_FIELDS = ("geodesic", "exit-centroid", "exit-point", "beyond-exit", "constant")
DEFAULT_OPTIONS = dict(margin=0.2, exit_point=0.25, depth=0.25, constant_distance=100.0,
                       clearance=0.05, geodesic_margin=0.15, offset=0.002)


def face_slots(cx: CellComplex, plan: Plan):
    """Assign one parameter row per face vector field (vectorised over face rows).

    A face the plan crosses (the exit face of one of its two cells) gets ONE row
    shared by both cells, pointing out of the cell that exits through it: the
    field is then continuous across it. Every other face - free-space boundary,
    or a face between two cells neither of which exits through it - gets a row
    per side pointing into that side's cell (Definition 3 asks both cells for an
    inward face field there, which one shared vector cannot be; no integral
    curve reaches such a face, both sides flow away from it).
    A perpendicular vector whose margin in its admissible cone is below
    `LIFT_MARGIN` (a wall meeting the exit face at an angle within ~2.5 degrees of
    straight: the margin is 1 - cos of that angle) is tilted into the cone
    (`_lift`): in float32 such a margin rounds to 0 (fuzzing found a corridor
    0.002 high whose wall normal was exactly perpendicular to the bisector with
    its exit face, a field that fails its certificate).
    Returns (slot per face row (E,), initial vectors (S, d), shared (S,) bool).
    """
    slot, v0, shared, _, _, _ = _lifted_slots(cx, plan)
    return slot, v0, shared


#: `_lifted_slots` per plan (with the complex it was made for): packing and the
#: face families of one build ask for the same slots and cones several times
_SLOTS: "weakref.WeakKeyDictionary[Plan, tuple]" = weakref.WeakKeyDictionary()


def _lifted_slots(cx: CellComplex, plan: Plan):
    """`(slot, v0, shared, A, amask, pair)`: the slots, their cones, and the vectors
    lifted into them, computed once per (complex, plan) for `face_slots` and
    `slot_constraints` (read-only arrays)."""
    got = _SLOTS.get(plan)
    if got is not None and got[0] is cx:
        return got[1]
    slot, vectors, shared = _perpendicular_slots(cx, plan)
    A, M, pair = _cones(cx, plan, slot, len(vectors))
    out = (slot, _lift(vectors, A, M), shared, A, M, pair)
    for a in out:
        a.setflags(write=False)
    _SLOTS[plan] = (cx, out)
    return out


#: the least margin `face_slots` leaves a face vector in its admissible cone
LIFT_MARGIN = 1e-3


def _lift(v0, A, M, tau: float = LIFT_MARGIN):
    """Rows of `v0 (S, d)` whose least constraint margin `a . v` is below `tau`,
    tilted along the normals of those constraints to a margin of at least `tau / 2`
    on every constraint (rows where that is not possible keep `v0`)."""
    dots = np.where(M, np.einsum("skd,sd->sk", A, v0), np.inf)
    low = dots < tau
    if not low.any(axis=1).any():
        return v0
    push = np.einsum("sk,skd->sd", low.astype(float), A)
    for step in (2 * tau, 8 * tau, 32 * tau):
        cand = _unit(v0 + step * push)
        new = np.where(M, np.einsum("skd,sd->sk", A, cand), np.inf).min(axis=1)
        take = low.any(axis=1) & (new >= 0.5 * tau) & (new > dots.min(axis=1))
        v0 = np.where(take[:, None], cand, v0)
        dots = np.where(M, np.einsum("skd,sd->sk", A, v0), np.inf)
        low = dots < tau
        if not low.any():
            break
    return v0


def _perpendicular_slots(cx: CellComplex, plan: Plan):
    """`face_slots` before `_lift`: every slot's vector perpendicular to its face."""
    c, j = cx.face_cell, cx.face_local
    m, mj = cx.face_neighbor, cx.face_neighbor_face
    exits_here = plan.exit_face[c] == j
    enters_here = (m >= 0) & (plan.exit_face[np.maximum(m, 0)] == mj)
    crossing = exits_here | enters_here
    partner = np.where(m >= 0, cx.face_start[np.maximum(m, 0)] + mj, -1)
    rows = np.arange(len(c))
    rep = np.where(crossing & (m < c), partner, rows)  # both sides name the lower cell's row
    reps, slot = np.unique(rep, return_inverse=True)
    sign = np.where(exits_here[reps], 1.0, -1.0)  # out of the exiting cell, else inward
    vectors = sign[:, None] * cx.face_normal[reps]
    return slot, vectors, crossing[reps]


def default_attractors(cx: CellComplex, plan: Plan) -> np.ndarray:
    """Attractor p of each cell: the centroid of its exit face (goal for the goal
    cell, the cell centroid where unreachable)."""
    att = cx.centroids.copy()
    c = np.flatnonzero(plan.exit_face >= 0)
    att[c] = cx.face_centroids[cx.face_start[c] + plan.exit_face[c]]
    att[plan.goal_cell] = plan.goal
    return att


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)


def _diameters(cx: CellComplex) -> np.ndarray:
    return np.array([float(np.ptp(v, axis=0).max()) or 1.0 for v in cx.vertices])


def _row_constraints(cx: CellComplex, plan: Plan):
    """Unit constraint normals a (a . V > 0 needed) of every face row (cell c,
    face j), vectorised: `(E, K, d)` and the mask `(E, K)`. Unreachable cell:
    inward; goal cell: inward and towards the goal from each face vertex; exit
    face: outward; any other face: inward and across the bisector with the
    cell's exit face (Definition 3)."""
    E, d = cx.face_normal.shape
    c, j = cx.face_cell, cx.face_local
    n = cx.face_normal
    g = plan.goal_cell
    grows = np.arange(cx.face_start[g], cx.face_start[g + 1])
    if cx.explicit_face_vertices is None and d == 2:
        # the goal cell's own edges (`cx.face_vertices` would build every cell's)
        gverts = list(np.stack([cx.vertex[grows], cx.vertex[cx._next_vertex[grows]]], axis=1))
    else:
        gverts = [np.asarray(cx.face_vertices[g][k], dtype=np.float64) for k in range(len(grows))]
    K = max(2, 1 + max(len(v) for v in gverts))
    A = np.zeros((E, K, d))
    M = np.zeros((E, K), bool)
    e = plan.exit_face[c]
    reach = plan.reachable[c]
    is_exit = reach & (c != g) & (e == j)
    other = reach & (c != g) & (e != j)
    A[:, 0] = np.where(is_exit[:, None], n, -n)
    M[:, 0] = True
    ne = cx.face_normal[cx.face_start[c] + np.maximum(e, 0)]
    A[:, 1] = np.where(other[:, None], _unit(ne - n), 0.0)
    M[:, 1] = other
    for k, r in enumerate(grows):
        u = _unit(plan.goal - gverts[k])
        A[r, 1:1 + len(u)] = u
        M[r, 1:1 + len(u)] = True
    return A, M


def _target(cx: CellComplex, plan: Plan, cell: int, kind: str) -> np.ndarray:
    if kind == "centroid":
        return cx.centroids[cell]
    if cell == plan.goal_cell:
        return plan.goal
    e = int(plan.exit_face[cell])
    if e < 0:
        return cx.centroids[cell]
    return cx.face_centroid(cell, e)


def admissible(desired, A, amask, v0, margin, iters: int = 50):
    """Make each row of `desired (S, d)` satisfy `a . unit(V) >= m` for the unit
    constraint normals `A (S, K, d)` (real where `amask (S, K)`), given admissible
    `v0 (S, d)`. Returns unit vectors (vectorised over S)."""
    m = np.where(amask, np.minimum(margin, 0.5 * np.einsum("skd,sd->sk", A, v0)), -np.inf)
    V = _unit(np.where(np.linalg.norm(desired, axis=1, keepdims=True) > 0, desired, v0))
    # cyclic projections, on the rows that still fall short of a constraint only
    todo = np.flatnonzero(np.any(m - np.einsum("skd,sd->sk", A, V) > 0, axis=1))
    for _ in range(iters):
        if len(todo) == 0:
            break
        At, Mt, mt, W = A[todo], amask[todo], m[todo], V[todo]
        any_bad = np.zeros(len(todo), bool)
        for k in range(A.shape[1]):
            short = np.where(Mt[:, k], mt[:, k] - np.einsum("sd,sd->s", At[:, k], W), -1.0)
            bad = short > 0
            if bad.any():
                any_bad |= bad
                W = np.where(bad[:, None], _unit(W + 1.01 * short[:, None] * At[:, k]), W)
        V[todo] = W
        todo = todo[any_bad]

    def feasible(W):
        return np.all(np.einsum("skd,sd->sk", A, _unit(W)) >= m - 1e-12, axis=1)

    ok = feasible(V)
    if not ok.all():  # bisection along the segment to v0 (the feasible set is a convex cone)
        lo, hi = np.zeros(len(V)), np.ones(len(V))
        for _ in range(40):
            t = 0.5 * (lo + hi)
            f = feasible((1 - t[:, None]) * V + t[:, None] * v0)
            hi = np.where(f, t, hi)
            lo = np.where(f, lo, t)
        V = np.where(ok[:, None], V, _unit((1 - hi[:, None]) * V + hi[:, None] * v0))
    return _unit(V)


def _slot_rows(slot: np.ndarray, S: int) -> np.ndarray:
    """`(S, 2)` the face rows of each slot, in row order (-1: a slot of one row)."""
    order = np.argsort(slot, kind="stable")
    start = np.searchsorted(slot[order], np.arange(S + 1))
    cnt = np.diff(start)
    out = np.full((S, 2), -1, dtype=np.int64)
    out[:, 0] = order[start[:-1]]
    two = cnt > 1
    out[two, 1] = order[start[:-1][two] + 1]
    return out


def slot_constraints(cx: CellComplex, plan: Plan):
    """The admissible cone of every face slot: `A (S, K, d)` unit constraint
    normals (`a . unit(V) > 0` needed; Definition 3 in every cell using the slot,
    and the goal-cell cone), `amask (S, K)`, the perpendicular vectors `v0 (S, d)`
    (always admissible), the face rows of each slot and whether it is shared.
    Vectorised over slots."""
    _, v0, shared, A, M, pair = _lifted_slots(cx, plan)
    rows_of = [[a] if b < 0 else [a, b] for a, b in pair.tolist()]
    return A, M, v0, rows_of, shared


def _cones(cx: CellComplex, plan: Plan, slot, S: int):
    """`(A, amask, pair)` of `slot_constraints` for a slot assignment (`pair (S, 2)`:
    each slot's face rows, -1 for a slot of one row)."""
    RA, RM = _row_constraints(cx, plan)
    pair = _slot_rows(slot, S)
    second = pair[:, 1] >= 0
    A = np.concatenate([RA[pair[:, 0]], np.where(second[:, None, None], RA[np.maximum(pair[:, 1], 0)], 0.0)], 1)
    M = np.concatenate([RM[pair[:, 0]], RM[np.maximum(pair[:, 1], 0)] & second[:, None]], 1)
    # real constraints first (in row order), then trim the padding
    order = np.argsort(~M, axis=1, kind="stable")
    A = np.take_along_axis(A, order[..., None], 1)
    M = np.take_along_axis(M, order, 1)
    K = int(M.sum(1).max())
    return A[:, :K], M[:, :K], pair


def face_vectors(cx: CellComplex, plan: Plan, family: str = "normal", *, margin: float = 0.2,
                 clearance: float = 0.05):
    """Face vectors `(S, d)` of a named family (host side; rows as `face_slot`)."""
    if family not in FACE_FIELDS:
        raise ValueError(f"face_field must be one of {FACE_FIELDS} or an (S, d) array, got {family!r}")
    if family == "normal":
        return face_slots(cx, plan)[1]
    if family == "geodesic":
        return geodesic_face_vectors(cx, plan, *geodesic_attractors(cx, plan, clearance=clearance),
                                     margin=margin)
    A, amask, v0, rows_of, shared = slot_constraints(cx, plan)
    S, d = v0.shape
    kind = "centroid" if family == "centroid" else "exit"
    desired = np.zeros((S, d))
    for s, rows in enumerate(rows_of):
        r = rows[0]
        c = int(cx.face_cell[r])
        into = c
        if shared[s]:  # pushes into the cell that does NOT exit through it
            for r2 in rows:
                c2, j2 = int(cx.face_cell[r2]), int(cx.face_local[r2])
                if plan.exit_face[c2] != j2:
                    into = c2
        desired[s] = _target(cx, plan, into, kind) - cx.face_centroids[r]
    if family == "away-from-exit":
        desired = -desired
    return admissible(_unit(desired), A, amask, v0, margin)


def geodesic_attractors(cx: CellComplex, plan: Plan, *, clearance: float = 0.05, offset: float = 0.002):
    """Attractors of the `"geodesic"` cell field and the points where each cell's
    shortest paths cross its exit face (host side, vectorised; see the module
    docstring). Returns `(attractor (C, d), crossing (C, d), aim (C, d))`, `aim`
    the point the cell's shortest paths head for (its anchor, moved `offset` off
    the corner); cells without an anchor keep the exit centroid for all three."""
    if not 0 <= clearance < 0.5:
        raise ValueError(f"clearance must be in [0, 0.5), got {clearance}")
    geo, anchor = plan_anchors(cx, plan)
    att = default_attractors(cx, plan)
    cross = att.copy()
    aim = att.copy()
    aim[plan.goal_cell] = plan.goal
    cells = np.flatnonzero((plan.exit_face >= 0) & (anchor >= 0))
    if len(cells) == 0:
        return att, cross, aim
    d = cx.dim
    rows, valid, N, O = padded_faces(cx)
    N, O, valid = N[cells], O[cells], valid[cells]
    e = plan.exit_face[cells]
    m = np.arange(len(cells))
    ne, oe = N[m, e], O[m, e]
    # aim `offset` map diameters off each corner, into the free space along the
    # bisector of its free angle: the trajectories round the corner with room
    # to spare (chords between saved states do not cut it)
    scale = float(np.linalg.norm(np.ptp(cx.vertex, axis=0)))
    A = geo.nodes[anchor[cells]] + offset * scale * geo.node_bisector[anchor[cells]]
    fc = cx.face_centroids[cx.face_start[cells] + e]
    # where the segment from the centroid to the anchor meets the exit face's hyperplane
    y = face_hit(cx, cells, e, A)
    if d == 2:
        q, length = clamp_to_face(cx, cells, e, y,
                                  lambda L: np.minimum(0.45, np.maximum(clearance, offset * scale / L)))
    else:  # keep y if it is on the face, pulled towards the face centroid
        diam = np.array([float(np.ptp(cx.vertices[c], axis=0).max()) for c in cells])
        on_face = np.max(np.einsum("mfd,md->mf", N, y) - O, axis=1) <= 1e-9 * diam
        q = np.where(on_face[:, None], fc + (1.0 - 2.0 * clearance) * (y - fc), fc)
        length = diam
    # from q towards the anchor, as far as the other faces' half-spaces allow
    p = advance_within(N, O, valid, e, q, A, np.maximum(clearance * length, offset * scale))
    other = valid & (np.arange(N.shape[1])[None, :] != e[:, None])
    # at least `clearance / 2` face lengths beyond the exit face where the other
    # faces allow: trajectories then cross the face before they near p, where
    # unit(p - x) turns fast (and, with p at a corner, the regions of influence
    # of two faces meet)
    gap = 0.5 * clearance * length - (np.einsum("md,md->m", ne, p) - oe)
    slack = O - np.einsum("mfd,md->mf", N, p)
    rate = np.einsum("mfd,md->mf", N, ne)
    room = np.where(other & (rate > 0), 0.5 * slack / np.where(rate > 0, rate, 1.0), np.inf)
    push = np.clip(np.minimum(gap, np.min(room, axis=1, initial=np.inf)), 0.0, None)
    p = p + push[:, None] * ne
    # a hair beyond the exit face, so that rounding keeps p on its far side
    hair = 1e-6 * length
    p = p + np.maximum(oe + hair - np.einsum("md,md->m", ne, p), 0.0)[:, None] * ne
    att[cells], cross[cells], aim[cells] = p, q, A
    return att, cross, aim


def geodesic_face_vectors(cx: CellComplex, plan: Plan, attractor, crossing, aim=None, *,
                          margin: float = 0.05):
    """Face vectors `(S, d)` of the `"geodesic"` face field (host side, vectorised):
    on a crossed face from the exiting cell's crossing point to the entered
    cell's attractor - or, given `aim` (`geodesic_attractors`' third result) and
    where the two cells head for different anchors, to the exiting cell's aim
    point when it lies beyond the face - elsewhere from the face centroid to the
    cell's attractor (the goal in the goal cell), made admissible with `margin`."""
    _, v0, shared, A, amask, pair = _lifted_slots(cx, plan)
    r0 = pair[:, 0]
    r1 = np.where(pair[:, 1] >= 0, pair[:, 1], r0)
    c0, c1 = cx.face_cell[r0], cx.face_cell[r1]
    exits0 = plan.exit_face[c0] == cx.face_local[r0]
    out_c = np.where(exits0, c0, c1)  # the exiting cell of a shared slot
    in_c = np.where(exits0, c1, c0)
    att = np.asarray(attractor, dtype=np.float64).copy()
    att[plan.goal_cell] = plan.goal
    base = np.where(shared[:, None], crossing[out_c], cx.face_centroids[r0])
    target = np.where(shared[:, None], att[in_c], att[c0])
    if aim is not None:
        # where the two cells' shortest paths head for different anchors (they
        # bend at a corner past the face, often the face's own end), aim at the
        # exiting cell's anchor, off its corner: the geodesic direction at the
        # crossing point. Aiming past the bend at the entered cell's attractor
        # made the face vector near-tangent to the face, and trajectories slid
        # along the face into the corner, too close for safe stepping to pass.
        aim = np.asarray(aim, dtype=np.float64)
        toward = aim[out_c]
        n_out = cx.face_normal[np.where(exits0, r0, r1)]
        beyond = np.einsum("sd,sd->s", n_out, toward - base) > 0
        bends = np.any(toward != aim[in_c], axis=1)
        use = shared & beyond & bends & (out_c != plan.goal_cell)
        target = np.where(use[:, None], toward, target)
    desired = target - base
    dead = ~plan.reachable[c0]
    desired[dead] = v0[dead]
    return admissible(_unit(desired), A, amask, v0, margin)


def _constant_direction(normals, e):
    """Most exit-aligned u with n_f . u <= 0 (f != e), |u_i| <= 1; None if u . n_e ~ 0."""
    from scipy.optimize import linprog

    d = normals.shape[1]
    others = np.delete(normals, e, axis=0)
    res = linprog(-normals[e], A_ub=others, b_ub=np.zeros(len(others)), bounds=[(-1, 1)] * d)
    if not res.success or -res.fun < 1e-6:
        return None
    u = _unit(res.x)
    if np.max(others @ u) > 1e-12:
        return None
    return u


def attractors(cx: CellComplex, plan: Plan, family: str = "exit-centroid", *, exit_point=0.25,
               depth=0.25, constant_distance=100.0, clearance=0.05, return_constant: bool = False):
    """Attractors `(C, d)` of a named cell-field family (host side); with
    `return_constant`, also the `(C,)` mask of cells given a constant cell field
    (their rows are its unit direction)."""
    if family not in CELL_FIELDS:
        raise ValueError(f"cell_field must be one of {CELL_FIELDS} or a (C, d) array, got {family!r}")
    att = default_attractors(cx, plan)
    constant = np.zeros(cx.n_cells, bool)
    if family == "geodesic":
        att = geodesic_attractors(cx, plan, clearance=clearance)[0]
        return (att, constant) if return_constant else att
    if family == "exit-centroid":
        return (att, constant) if return_constant else att
    if not 0 <= exit_point <= 1:
        raise ValueError(f"exit_point must be in [0, 1], got {exit_point}")
    diam = _diameters(cx)
    for c in np.flatnonzero(plan.exit_face >= 0):
        e = int(plan.exit_face[c])
        n, o = cx.normals[c], cx.offsets[c]
        ce = cx.face_centroid(c, e)
        if family == "exit-point":
            fv = np.asarray(cx.face_vertices[c][e])
            att[c] = (1 - exit_point) * fv[0] + exit_point * fv[-1]
        elif family == "beyond-exit":
            dots = np.delete(n @ n[e], e)
            room = np.delete(o - n @ ce, e)
            step = np.where(dots > 1e-12, room / np.where(dots > 1e-12, dots, 1.0), np.inf)
            t = min(depth * diam[c], 0.9 * float(step.min()))
            att[c] = ce + max(t, 0.0) * n[e]
        else:  # constant
            u = _constant_direction(n, e)
            if u is not None:
                att[c] = u
                constant[c] = True
    return (att, constant) if return_constant else att


def pad_params(geom, attractor, face_vectors):
    """Parameter arrays of the complex's own sizes (C cells, S slots) padded to the
    packed field's bucketed rows (see `pack.bucket`): padded rows are 0, never read."""
    return (pad_rows(np.asarray(attractor), geom.n_cells, 0.0),
            pad_rows(np.asarray(face_vectors), slot_rows(geom, len(face_vectors)), 0.0))


def slot_rows(geom, n_slots: int) -> int:
    """Face-vector rows of a packed field: one per face row it could have (cell rows x
    face slots per cell), so the count follows from the geometry's bucketed shapes."""
    return max(int(n_slots), geom.n_cells * geom.max_faces)


def _user_array(value, like, real_rows: int, name: str, meaning: str) -> np.ndarray:
    """A user-supplied parameter array, float64, of `real_rows` rows (the complex's
    own count) or of the packed shape (padding included), checked."""
    arr = np.asarray(value, dtype=np.float64)
    shapes = {tuple(like.shape), (real_rows,) + tuple(like.shape[1:])}
    if arr.shape not in shapes:
        raise ValueError(f"{name} array must have shape {(real_rows,) + tuple(like.shape[1:])} "
                         f"({meaning}), got {arr.shape}")
    return arr[:real_rows]


def apply_families(field, face_field="geodesic", cell_field="geodesic", field_options=None):
    """Replace a packed field's parameters by the named families (or user arrays)
    and record the choice in `field.info.options` (host side). Certifying the
    result (`strict=True` of `build_field`) is the caller's business."""
    import dataclasses

    cx, plan = field.info.complex, field.info.plan
    opts = dict(DEFAULT_OPTIONS)
    unknown = set(field_options or {}) - set(opts)
    if unknown:
        raise ValueError(f"unknown field_options {sorted(unknown)}; expected some of {sorted(opts)}")
    opts.update(field_options or {})
    params = field.params
    dtype = field.dtype
    fv = att = None
    geo_att = None
    if any(isinstance(f, str) and f == "geodesic" for f in (face_field, cell_field)):
        geo_att = geodesic_attractors(cx, plan, clearance=opts["clearance"], offset=opts["offset"])
    if isinstance(face_field, str):
        if face_field == "geodesic":
            fv = geodesic_face_vectors(cx, plan, *geo_att, margin=opts["geodesic_margin"])
        elif face_field != "normal":
            fv = face_vectors(cx, plan, face_field, margin=opts["margin"])
    else:
        fv = _user_array(face_field, params.face_vectors, len(face_slots(cx, plan)[1]),
                         "face_field", "one row per face slot")
    geom = field.geometry
    kind = np.asarray(geom.cell_kind)
    kind = np.where(kind == CELL_CONSTANT, CELL_INTERMEDIATE, kind)  # families re-decide it
    const_pad = np.zeros(len(kind), bool)
    origin = field.info.origin
    if isinstance(cell_field, str):
        if cell_field == "geodesic":
            att = shift(geo_att[0], origin)
        elif cell_field != "exit-centroid":
            att, const = attractors(cx, plan, cell_field, exit_point=opts["exit_point"],
                                    depth=opts["depth"], return_constant=True)
            const_pad[: len(const)] = const
            kind = np.where(const_pad, CELL_CONSTANT, kind)
            # points move to the field's frame; constant fields' rows are directions
            att = np.where(const[:, None], att, shift(att, origin))
    else:
        att = _user_array(cell_field, params.attractor, cx.n_cells, "cell_field",
                          "one attractor per cell")
        att = shift(att, origin)  # the user's attractors are in the user's frame
    (kind_dev,) = to_device([kind], dtype)
    if fv is not None:
        fv = pad_rows(fv, params.face_vectors.shape[0], 0.0)
        params = dataclasses.replace(params, face_vectors=to_device([fv], dtype)[0])
    if att is not None:
        att = pad_rows(att, params.attractor.shape[0], 0.0)
        params = dataclasses.replace(params, attractor=to_device([att], dtype)[0])
    options = dict(field.info.options)
    options.update(
        face_field=face_field if isinstance(face_field, str) else "custom",
        cell_field=cell_field if isinstance(cell_field, str) else "custom",
        field_options=opts,
    )
    info = dataclasses.replace(field.info, options=options)
    geom = dataclasses.replace(geom, cell_kind=kind_dev)
    return dataclasses.replace(field, geometry=geom, params=params, info=info)
