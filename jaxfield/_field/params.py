"""The field's parameters, all in one place (host side, numpy): which face rows
share a parameter row (`face_slots`), the default attractors, the families of
face and cell vector fields of section IV-D, their admissible sets, and
`apply_families`, which puts a family's parameters into a packed field.

Face fields (one constant vector per face slot, see `face_slots`):

* `"normal"`: perpendicular to the face - inward, outward on the exit face
  (the paper's default; admissible by construction);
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

* `"exit-centroid"` (default): the exit face's centroid;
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

import numpy as np

from .._geometry.complex import CellComplex
from .pack import pad_rows, shift, to_device
from .._plan import Plan
from .types import CELL_CONSTANT, CELL_INTERMEDIATE

__all__ = ["FACE_FIELDS", "CELL_FIELDS", "DEFAULT_OPTIONS", "face_slots", "default_attractors",
           "face_vectors", "slot_constraints", "attractors", "admissible", "apply_families",
           "pad_params"]

FACE_FIELDS = ("normal", "toward-exit", "away-from-exit", "centroid")
CELL_FIELDS = ("exit-centroid", "exit-point", "beyond-exit", "constant")
DEFAULT_OPTIONS = dict(margin=0.2, exit_point=0.25, depth=0.25, constant_distance=100.0)


def face_slots(cx: CellComplex, plan: Plan):
    """Assign one parameter row per face vector field (vectorised over face rows).

    A face the plan crosses (the exit face of one of its two cells) gets ONE row
    shared by both cells, pointing out of the cell that exits through it: the
    field is then continuous across it. Every other face - free-space boundary,
    or a face between two cells neither of which exits through it - gets a row
    per side pointing into that side's cell (Definition 3 asks both cells for an
    inward face field there, which one shared vector cannot be; no integral
    curve reaches such a face, both sides flow away from it).
    Returns (slot per face row (E,), initial vectors (S, d), shared (S,) bool).
    """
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


def _row_constraints(cx: CellComplex, plan: Plan, row: int) -> list[np.ndarray]:
    """Unit constraint normals a (a . V > 0 needed) of one face row (cell c, face j)."""
    c, j = int(cx.face_cell[row]), int(cx.face_local[row])
    n = cx.face_normal[row]
    if not plan.reachable[c]:
        return [-n]
    if c == plan.goal_cell:
        fv = np.asarray(cx.face_vertices[c][j])
        return [-n] + list(_unit(plan.goal - fv))
    e = int(plan.exit_face[c])
    if j == e:
        return [n]
    ne = cx.normals[c][e]
    return [-n, _unit(ne - n)]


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
    for _ in range(iters):
        any_bad = False
        for k in range(A.shape[1]):
            short = np.where(amask[:, k], m[:, k] - np.einsum("sd,sd->s", A[:, k], V), -1.0)
            bad = short > 0
            if bad.any():
                any_bad = True
                V = np.where(bad[:, None], _unit(V + 1.01 * short[:, None] * A[:, k]), V)
        if not any_bad:
            break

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


def slot_constraints(cx: CellComplex, plan: Plan):
    """The admissible cone of every face slot: `A (S, K, d)` unit constraint
    normals (`a . unit(V) > 0` needed; Definition 3 in every cell using the slot,
    and the goal-cell cone), `amask (S, K)`, the perpendicular vectors `v0 (S, d)`
    (always admissible), the face rows of each slot and whether it is shared."""
    slot, v0, shared = face_slots(cx, plan)
    S, d = v0.shape
    rows_of = [[] for _ in range(S)]
    for r, s in enumerate(slot):
        rows_of[s].append(r)
    cons = [sum((_row_constraints(cx, plan, r) for r in rows), []) for rows in rows_of]
    K = max(len(a) for a in cons)
    A = np.zeros((S, K, d))
    amask = np.zeros((S, K), bool)
    for s, a in enumerate(cons):
        A[s, : len(a)] = a
        amask[s, : len(a)] = True
    return A, amask, v0, rows_of, shared


def face_vectors(cx: CellComplex, plan: Plan, family: str = "normal", *, margin: float = 0.2):
    """Face vectors `(S, d)` of a named family (host side; rows as `face_slot`)."""
    if family not in FACE_FIELDS:
        raise ValueError(f"face_field must be one of {FACE_FIELDS} or an (S, d) array, got {family!r}")
    if family == "normal":
        return face_slots(cx, plan)[1]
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
               depth=0.25, constant_distance=100.0, return_constant: bool = False):
    """Attractors `(C, d)` of a named cell-field family (host side); with
    `return_constant`, also the `(C,)` mask of cells given a constant cell field
    (their rows are its unit direction)."""
    if family not in CELL_FIELDS:
        raise ValueError(f"cell_field must be one of {CELL_FIELDS} or a (C, d) array, got {family!r}")
    att = default_attractors(cx, plan)
    constant = np.zeros(cx.n_cells, bool)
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


def apply_families(field, face_field="normal", cell_field="exit-centroid", field_options=None):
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
    if isinstance(face_field, str):
        if face_field != "normal":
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
        if cell_field != "exit-centroid":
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
