"""Exact checks of the paper's sufficient conditions on a packed field (host side).

`certify(field)` reads the field's own arrays (the geometry and the parameters the
kernel evaluates, in the field's dtype, promoted to float64) and checks, per cell
and per face:

* the discrete plan: every reachable cell's successor chain ends at the goal cell,
  with no cycle, through real interior faces (`"plan"`);
* crossed faces share one face vector, so the field is continuous across them
  (`"shared-face"`);
* face vector fields, Definition 3, in **every** cell that uses them:
  `V_f . n_f > 0` on the exit face (`"def3-exit"`), `V_f . n_f < 0` (inward) on
  any other face (`"def3-inward"`) and `V_f . n_fe > 0` for the bisecting
  hyperplane of f and the exit face e, `n_fe ~ n_e - n_f` (`"def3-bisector"`);
* constant cell fields (cell kind 2), Definition 2: `u . n_e > 0`
  (`"def2-exit"`), `u . n_f <= 0` for every other face so that every ray along
  u leaves through the exit face (`"def2-side"`), and a transition graph among
  the regions of influence that ends at the exit face (`"def2-transitions"`;
  acyclic by construction, as `n . u` orders every transition);
* cell vector fields `unit(p - x)` of intermediate cells, Proposition 2: the
  attractor p lies in the closure of C' \\ C - on or beyond the exit face's
  hyperplane (`"prop2-exit"`) and inside every other face's half-space
  (`"prop2-side"`);
* the hypotheses of Theorem 1's proof on every region of influence (the
  generalised Voronoi regions): the cell field does not point back across the
  bisector of f and e on f's region (`"thm1-bisector"`) and does not point away
  from the exit face on the exit face's region (`"thm1-exit"`). Both follow from
  Proposition 2; checked anyway because they are what the proof uses. In 2-D
  they are evaluated at the exact vertices of the clipped regions; in d > 2,
  when Proposition 2 holds, from the identity in `_thm1_from_prop2` (exact
  margin for "thm1-exit", a lower bound for "thm1-bisector"), because an LP and
  a halfspace intersection per region cost ~5 ms each;
* the goal cell: the goal strictly inside, the face weights that make the
  regions the cones from the goal over each face (`"goal-regions"`), every face
  field inward (`"goal-inward"`) and `V_f . (x_g - x) > 0` on the closure of its
  cone minus the goal (`"goal-cone"`, at the face's vertices: the cone's extreme
  rays), the cell field vanishing at the goal (`"goal-zero"`, one kernel
  evaluation), and `V_c(x) . (x_g - x) > 0`, which holds by construction (the
  kernel's goal-cell field is `decay(|x_g - x|) unit(x_g - x)`).

Every condition is a linear inequality on constant vectors or on polytope
vertices, so the checks are exact (up to the field's floating-point rounding:
closure conditions are allowed `geometry.locate_tol`). Nothing is sampled;
`check_field` (`sampled.py`) does the sampling checks.

Margins: for a direction condition, the cosine of the angle margin
(`unit(V) . a` for the unit constraint normal `a`: 1 is perpendicular-ideal,
0 is the border); for a position condition (attractor, region vertices), the
signed distance divided by the cell's diameter. Positive = satisfied with room.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field

import numpy as np

from .._errors import JaxfieldError
from .._field.types import CELL_CONSTANT, CELL_GOAL, CELL_INTERMEDIATE, Field

__all__ = ["Certificate", "Violation", "CertificationError", "certify", "region_vertices"]


class CertificationError(JaxfieldError):
    """`build_field(..., strict=True)` refused a field that does not certify."""


@dataclass(frozen=True)
class Violation:
    """One failed condition.

    Attributes:
        cell: the cell where the condition fails.
        face: local face index in that cell, or -1 when the condition is about
            the whole cell.
        condition: short name (see the module docstring).
        margin: how far from holding (<= 0; dimensionless, see the module docstring).
        message: what is wrong and what to change, in words.
    """

    cell: int
    face: int
    condition: str
    margin: float
    message: str

    def __str__(self) -> str:
        return self.message


@dataclass(frozen=True)
class Certificate:
    """The result of `certify`.

    Attributes:
        ok: every condition holds (the guarantees of Theorems 1-4 apply).
        min_margin: the smallest margin over all conditions checked (negative
            when something fails). An attractor ON its exit face has margin 0 on
            `"prop2-exit"` (allowed: the closure of C' \\ C).
        margins: the smallest margin per condition name.
        violations: one `Violation` per failed (cell, face, condition).
        exact: conditions checked exactly (all of them, for attractor cell fields
            and constant face fields, the only forms the kernel evaluates).
        sampled: conditions only checked by sampling (none here; see `check_field`).
        n_cells_checked: cells with a field (goal + intermediate).
    """

    ok: bool
    min_margin: float
    margins: dict
    violations: tuple
    exact: tuple = ()
    sampled: tuple = ()
    n_cells_checked: int = 0
    notes: tuple = dc_field(default_factory=tuple)

    def __bool__(self) -> bool:
        return self.ok

    def summary(self, limit: int = 10) -> str:
        head = (
            f"certificate: {'OK' if self.ok else 'FAILED'}, {len(self.violations)} violation(s), "
            f"min margin {self.min_margin:.4g} over {self.n_cells_checked} cells"
        )
        lines = [head] + [f"  - {v.message}" for v in self.violations[:limit]]
        if len(self.violations) > limit:
            lines.append(f"  ... and {len(self.violations) - limit} more")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def _fmt(v) -> str:
    return "(" + ", ".join(f"{float(x):.4g}" for x in np.ravel(v)) + ")"


def _clip(poly: np.ndarray, a: np.ndarray, b: float) -> np.ndarray:
    """Clip a convex 2-D polygon (k, 2) to the half-plane a . x <= b (Sutherland-Hodgman)."""
    if len(poly) == 0:
        return poly
    s = poly @ a - b
    out = []
    k = len(poly)
    for i in range(k):
        p, q = poly[i], poly[(i + 1) % k]
        sp, sq = s[i], s[(i + 1) % k]
        if sp <= 0:
            out.append(p)
        if (sp < 0 < sq) or (sq < 0 < sp):
            t = sp / (sp - sq)
            out.append(p + t * (q - p))
    return np.array(out).reshape(-1, 2)


def region_vertices(normals, offsets, cell_vertices, face: int, weights=None) -> np.ndarray:
    """Vertices of the region of influence of `face` in a convex cell (host side).

    The region is `{x in C : w_f rho_f(x) <= w_j rho_j(x) for all j}` with
    `rho_j = offset_j - normal_j . x` (weights 1: the generalised Voronoi region;
    weights `1 / rho_j(goal)`: the cone from the goal). In 2-D the cell polygon is
    clipped by the bisector half-planes (exact); in higher dimensions
    `scipy.spatial.HalfspaceIntersection` is used.
    """
    n = np.asarray(normals, dtype=np.float64)
    o = np.asarray(offsets, dtype=np.float64)
    w = np.ones(len(o)) if weights is None else np.asarray(weights, dtype=np.float64)
    # w_f (o_f - n_f x) <= w_j (o_j - n_j x)  <=>  (w_j n_j - w_f n_f) . x <= w_j o_j - w_f o_f
    A = w[:, None] * n - w[face] * n[face]
    B = w * o - w[face] * o[face]
    others = [j for j in range(len(o)) if j != face]
    if n.shape[1] == 2:
        poly = np.asarray(cell_vertices, dtype=np.float64)
        for j in others:
            poly = _clip(poly, A[j], B[j])
        return poly
    from scipy.optimize import linprog
    from scipy.spatial import HalfspaceIntersection

    H = np.concatenate([np.c_[n, -o], np.c_[A[others], -B[others]]])
    # Chebyshev centre as the interior point
    norms = np.linalg.norm(H[:, :-1], axis=1)
    res = linprog(
        np.r_[np.zeros(n.shape[1]), -1.0],
        A_ub=np.c_[H[:, :-1], norms],
        b_ub=-H[:, -1],
        bounds=[(None, None)] * n.shape[1] + [(0, None)],
    )
    return HalfspaceIntersection(H, res.x[:-1]).intersections


class _Collector:
    def __init__(self, tol):
        self.violations = []
        self.margins = {}
        self.tol = tol

    def add(self, condition, margin, cell, face, message, closed=False, scale=1.0):
        """Record a margin; a violation if it fails (strict: > 0; closed: >= -tol).

        `scale`: the length the margin was divided by (a cell's diameter for a
        position margin), so that the closure tolerance `tol` (a length: the field's
        rounding at its coordinates) applies to the margin as `tol / scale`.
        `message` may be a callable returning the text: it is only built for a
        violation (some messages search the whole slot table).
        """
        m = float(margin)
        if closed and abs(m) <= self.tol / scale:
            m = 0.0
        self.margins[condition] = min(self.margins.get(condition, np.inf), m)
        bad = (m < 0) if closed else not (m > 0)
        if bad:
            text = message() if callable(message) else message
            self.violations.append(Violation(int(cell), int(face), condition, m, text))


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)


def _check_plan(g, col: _Collector):
    C = g["kind"].shape[0]
    kind, ex, nb, mask = g["kind"], g["exit"], g["neighbor"], g["mask"]
    goals = np.flatnonzero(kind == CELL_GOAL)
    if len(goals) != 1:
        col.add("plan", -1.0, -1, -1, f"the field has {len(goals)} goal cells; exactly one is needed")
        return None
    gc = int(goals[0])
    succ = np.full(C, -1)
    intermediate = np.isin(kind, (CELL_INTERMEDIATE, CELL_CONSTANT))
    for c in np.flatnonzero(intermediate):
        e = int(ex[c])
        if not (0 <= e < mask.shape[1]) or not mask[c, e] or nb[c, e] < 0:
            col.add("plan", -1.0, c, e, f"cell {c}: its exit face {e} is not a real interior face "
                    "(no cell across it); the plan gives it nowhere to go")
            continue
        m = int(nb[c, e])
        if kind[m] < 0:
            col.add("plan", -1.0, c, e, f"cell {c}: its successor {m} (across exit face {e}) is not "
                    "connected to the goal")
            continue
        succ[c] = m
    # follow chains; a chain longer than C steps has a cycle
    for c in np.flatnonzero(intermediate):
        if succ[c] < 0:
            continue
        seen, x = [c], int(succ[c])
        while x >= 0 and x != gc and len(seen) <= C:
            if x in seen:
                cyc = seen[seen.index(x):] + [x]
                col.add("plan", -1.0, c, int(ex[c]),
                        f"cell {c}: the plan's successor chain enters the cycle "
                        f"{' -> '.join(map(str, cyc))} and never reaches the goal cell {gc}; "
                        "replan (make_plan) or fix the exit faces")
                break
            seen.append(x)
            x = int(succ[x])
        else:
            if x != gc:
                col.add("plan", -1.0, c, int(ex[c]),
                        f"cell {c}: the plan's successor chain {' -> '.join(map(str, seen))} "
                        f"ends before the goal cell {gc}")
    col.margins.setdefault("plan", 1.0)
    return gc


def _check_attractor(col: _Collector, c, e, p, N, Bo, faces, d_c):
    """Proposition 2 for the cell field unit(p - x): p in the closure of C' minus C."""
    ne = N[e]
    m_exit = ne @ p - Bo[e]
    col.add("prop2-exit", m_exit / d_c, c, e,
            f"cell {c}: attractor p = {_fmt(p)} lies {-m_exit:.4g} inside the exit face {e}'s "
            "line; Proposition 2 needs p on or beyond the exit face (n_e . p >= offset_e), "
            "e.g. at the exit face's centroid", closed=True, scale=d_c)
    for j in faces:
        if j == e:
            continue
        m_side = Bo[j] - N[j] @ p
        col.add("prop2-side", m_side / d_c, c, j,
                f"cell {c}: attractor p = {_fmt(p)} lies {-m_side:.4g} beyond face {j} (not the "
                f"exit face {e}); Proposition 2 needs p inside every other face's half-space, "
                "or trajectories can leave through that face", closed=True, scale=d_c)


def _thm1_from_prop2(col: _Collector, c, e, p, N, Bo, faces, d_c) -> bool:
    """Theorem 1's hypotheses from Proposition 2's slacks, without region vertices.

    With `s_e = n_e . p - o_e` and `s_j = o_j - n_j . p` (Proposition 2's slacks)
    and `rho_k(x) = o_k - n_k . x`, for every x:
    `(p - x) . n_e = s_e + rho_e(x)` and `(p - x) . (n_e - n_j) = s_e + s_j +
    rho_e(x) - rho_j(x)`. On the exit face's region `min rho_e = 0` (the exit
    face lies in it), so "thm1-exit"'s margin is exactly `s_e`; on face j's region
    `rho_j <= rho_e`, so "thm1-bisector"'s margin is at least `s_e + s_j` (equal
    when the region meets the bisector of j and e). Used in d > 2, where clipping
    the regions (an LP and a halfspace intersection each) dominates the cost;
    returns False (compute the regions) when a slack is negative.
    """
    s_e = float(N[e] @ p - Bo[e])
    s_side = {int(j): float(Bo[j] - N[j] @ p) for j in faces if j != e}
    if s_e < -col.tol or any(v < -col.tol for v in s_side.values()):
        return False
    s_e = max(s_e, 0.0)
    col.add("thm1-exit", s_e / d_c, c, e, "", closed=True, scale=d_c)
    for j, s_j in s_side.items():
        col.add("thm1-bisector", (s_e + max(s_j, 0.0)) / d_c, c, j, "", closed=True, scale=d_c)
    return True


def _check_constant(col: _Collector, c, e, u, N, faces, Bo, cell_vertices):
    """Definition 2 for a constant cell field u (exact).

    1) every x in C flows to a point of the exit face (V = a (y - x), y in f_e):
       the ray x + t u leaves C through f_e for every x, i.e. `u . n_e > 0`
       ("def2-exit") and `u . n_f <= 0` for every other face ("def2-side");
    2) the sign of u . n on a GVD face is constant: always true for a constant u;
    3) the transition graph among the regions of influence is acyclic and ends at
       the exit face's region ("def2-transitions"): u crosses the GVD face between
       the regions of f and g from f to g iff u . (n_g - n_f) > 0, so n . u orders
       every transition and no cycle exists; the check builds the graph from the
       regions' shared facets and reports a region other than the exit face's with
       no way out.
    """
    if not np.all(np.isfinite(u)) or not np.linalg.norm(u) > 0:
        col.add("def2-exit", -np.inf, c, e, f"cell {c}: constant cell field {_fmt(u)} is zero or "
                "not finite")
        return
    w = _unit(u)
    col.add("def2-exit", float(w @ N[e]), c, e,
            f"cell {c}: the constant cell field {_fmt(u)} does not point across the exit face {e} "
            f"(u . n_e = {w @ N[e]:.4g} <= 0)")
    for j in faces:
        if j != e:
            col.add("def2-side", float(-w @ N[j]), c, int(j),
                    f"cell {c}: the constant cell field {_fmt(u)} points out through face {j} "
                    f"(u . n = {w @ N[j]:.4g} > 0), so trajectories near that face do not reach "
                    f"the exit face {e} (Definition 2, condition 1)", closed=True)
    if cell_vertices is None:
        return
    k = {int(j): i for i, j in enumerate(faces)}
    regions = {int(j): region_vertices(N[faces], Bo[faces], cell_vertices, k[int(j)]) for j in faces}
    d = N.shape[1]
    worst = 1.0
    for f in faces:
        f = int(f)
        if f == e or len(regions[f]) == 0:
            continue
        out = False
        for g in faces:
            g = int(g)
            if g == f or len(regions[g]) == 0:
                continue
            # the shared GVD facet: region f's vertices on the bisector of f and g
            rho = (Bo[f] - regions[f] @ N[f]) - (Bo[g] - regions[f] @ N[g])
            on = regions[f][np.abs(rho) <= 1e-9 * (1 + np.abs(regions[f]).max())]
            if len(on) >= d and np.linalg.matrix_rank(on[1:] - on[0], tol=1e-9) >= d - 1 \
                    and w @ (N[g] - N[f]) > 0:
                out = True
        if not out:
            worst = -1.0
            col.add("def2-transitions", -1.0, c, f,
                    f"cell {c}: under the constant cell field {_fmt(u)} the region of influence "
                    f"of face {f} has no transition to another region, so the transition graph "
                    f"does not end at the exit face {e} (Definition 2, condition 3)")
    if worst > 0:
        col.add("def2-transitions", worst, c, e, "")


def certify(field: Field) -> Certificate:
    """Check Definitions 2-3, Proposition 2, the goal-cell conditions and the plan
    exactly, on the field's actual parameters (host side, not jitted).

    Returns a `Certificate`; `cert.ok` is True when every condition holds, and
    `cert.violations` lists each failure with its cell, face, condition name,
    margin and a message. See the module docstring for the conditions and what
    the margins mean.
    """
    geom, prm = field.geometry, field.params
    A = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
    g = dict(
        N=A(geom.normals), B=A(geom.offsets), mask=np.asarray(geom.face_mask, bool),
        W=A(geom.face_weight), neighbor=np.asarray(geom.neighbor), slot=np.asarray(geom.face_slot),
        exit=np.asarray(geom.exit_face), kind=np.asarray(geom.cell_kind),
    )
    goal, radius = A(geom.goal), float(geom.goal_radius)
    P, FV = A(prm.attractor), A(prm.face_vectors)
    tol = float(geom.locate_tol)
    cx = field.info.complex
    col = _Collector(tol)
    gc = _check_plan(g, col)
    N, Bo, mask, kind, ex, nb, slot = g["N"], g["B"], g["mask"], g["kind"], g["exit"], g["neighbor"], g["slot"]
    C = len(kind)

    # the complex is in the user's frame, the packed arrays in the field's
    origin = np.zeros(N.shape[2]) if field.info.origin is None else np.asarray(field.info.origin)

    # the arrays may hold padding rows beyond the complex's cells (never reachable)
    if cx is not None and cx.n_cells > C:
        raise ValueError(f"the field's complex has {cx.n_cells} cells but its arrays only {C}")

    def verts(c):
        if cx is not None and c < cx.n_cells:
            return np.asarray(cx.vertices[c], dtype=np.float64) - origin
        return None

    def face_verts(c, j):
        if cx is not None and c < cx.n_cells:
            return np.asarray(cx.face_vertices[c][j], dtype=np.float64) - origin
        return None

    def diam(c):
        v = verts(c)
        if v is None:
            return 1.0
        return float(np.max(np.linalg.norm(v[:, None] - v[None], axis=-1))) or 1.0

    def other_users(c, j):
        s = slot[c, j]
        users = np.argwhere((slot == s) & mask)
        return [(int(a), int(b)) for a, b in users if a != c]

    def share_note(c, j):
        u = other_users(c, j)
        if not u:
            return ""
        a, b = u[0]
        return f" (the vector is shared with face {b} of cell {a}, through which cell " \
               f"{a if ex[a] == b else c} exits; it must satisfy both cells)"

    checked = 0
    for c in range(C):
        if kind[c] < 0:
            continue
        checked += 1
        faces = np.flatnonzero(mask[c])
        d_c = diam(c)
        if kind[c] == CELL_GOAL:
            rho_g = Bo[c, faces] - N[c, faces] @ goal
            col.add("goal-inside", rho_g.min() / d_c, c, int(faces[np.argmin(rho_g)]),
                    f"goal cell {c}: the goal {_fmt(goal)} is not strictly inside (distance "
                    f"{rho_g.min():.4g} to face {int(faces[np.argmin(rho_g)])})")
            if rho_g.min() > 0:
                w_ok = np.allclose(g["W"][c, faces], 1.0 / rho_g, rtol=1e-4, atol=0)
                col.add("goal-regions", 1.0 if w_ok else -1.0, c, -1,
                        f"goal cell {c}: face weights are not 1 / (offset - normal . goal), so "
                        "its regions of influence are not the cones from the goal over each face")
                col.add("goal-radius", min(radius, rho_g.min() - radius + tol) / d_c, c, -1,
                        f"goal cell {c}: goal_radius {radius:.4g} must be in (0, {rho_g.min():.4g}]",
                        closed=True, scale=d_c)
            for j in faces:
                v = FV[slot[c, j]]
                if not np.all(np.isfinite(v)) or not np.linalg.norm(v) > 0:
                    col.add("face-vector", -1.0, c, j, f"goal cell {c}, face {j}: face vector "
                            f"{_fmt(v)} is zero or not finite")
                    continue
                u = _unit(v)
                col.add("goal-inward", -u @ N[c, j], c, j,
                        lambda: f"goal cell {c}, face {j}: face vector {_fmt(v)} does not point into the "
                        f"goal cell (cosine with the inward normal {-u @ N[c, j]:.4g}); "
                        f"make V . n < 0 for the outward normal {_fmt(N[c, j])}" + share_note(c, j))
                fv = face_verts(c, j)
                if fv is not None:
                    cone = _unit(goal - fv) @ u
                    k = int(np.argmin(cone))
                    col.add("goal-cone", cone[k], c, j,
                            lambda: f"goal cell {c}, face {j}: face vector {_fmt(v)} does not point towards "
                            f"the goal everywhere on the face's cone (V . (x_g - y) = {cone[k]:.4g} "
                            f"at the face vertex {_fmt(fv[k])})" + share_note(c, j))
            continue
        # ---- intermediate cell
        e = int(ex[c])
        if not (0 <= e < mask.shape[1] and mask[c, e]):
            continue  # reported by the plan check
        ne = N[c, e]
        if not np.allclose(g["W"][c, faces], 1.0):
            col.add("gvd-regions", -1.0, c, -1, f"cell {c}: face weights are not 1, so its regions "
                    "of influence are not the generalised Voronoi regions of its faces")
        # shared face across the exit face (continuity)
        m = int(nb[c, e])
        if m >= 0 and kind[m] >= 0:
            back = np.flatnonzero(mask[m] & (nb[m] == c))
            if len(back) and not np.any(slot[m, back] == slot[c, e]):
                col.add("shared-face", -1.0, c, e,
                        f"cell {c}: exit face {e} and face {int(back[0])} of cell {m} use different "
                        "face vectors, so the field is discontinuous where trajectories cross")
        constant = kind[c] == CELL_CONSTANT
        p = P[c]
        if constant:
            _check_constant(col, c, e, p, N[c], faces, Bo[c], verts(c))
        # attractor, Proposition 2
        elif not np.all(np.isfinite(p)):
            col.add("prop2-exit", -np.inf, c, e, f"cell {c}: attractor {_fmt(p)} is not finite")
            continue
        else:
            _check_attractor(col, c, e, p, N[c], Bo[c], faces, d_c)
        # face vectors, Definition 3
        for j in faces:
            v = FV[slot[c, j]]
            if not np.all(np.isfinite(v)) or not np.linalg.norm(v) > 0:
                col.add("face-vector", -1.0, c, j,
                        f"cell {c}, face {j}: face vector {_fmt(v)} is zero or not finite")
                continue
            u = _unit(v)
            if j == e:
                col.add("def3-exit", u @ ne, c, j,
                        lambda: f"cell {c}: the face vector {_fmt(v)} of its exit face {e} does not point "
                        f"out of the cell (V . n_e = {u @ ne:.4g} <= 0)" + share_note(c, j))
                continue
            col.add("def3-inward", -u @ N[c, j], c, j,
                    lambda: f"cell {c}, face {j}: face vector {_fmt(v)} does not point into the cell "
                    f"(V . n = {u @ N[c, j]:.4g} >= 0 for the outward normal {_fmt(N[c, j])})"
                    + share_note(c, j))
            nfe = _unit(ne - N[c, j])
            col.add("def3-bisector", u @ nfe, c, j,
                    lambda: f"cell {c}, face {j}: face vector {_fmt(v)} points away from the exit face "
                    f"{e} across their bisecting hyperplane (V . n_fe = {u @ nfe:.4g} <= 0, "
                    f"n_fe = {_fmt(nfe)})" + share_note(c, j))
        # Theorem 1's hypotheses at the vertices of each region of influence
        cv = verts(c)
        if cv is None or constant:
            continue
        if cv.shape[1] > 2 and _thm1_from_prop2(col, c, e, p, N[c], Bo[c], faces, d_c):
            continue
        for j in faces:
            R = region_vertices(N[c, faces], Bo[c, faces], cv, int(np.flatnonzero(faces == j)[0]))
            if len(R) == 0:
                continue
            if j == e:
                val = (p - R) @ ne
                k = int(np.argmin(val))
                col.add("thm1-exit", val[k] / d_c, c, j,
                        f"cell {c}: on the exit face's region of influence the cell field points "
                        f"away from the exit face {e} at {_fmt(R[k])}", closed=True, scale=d_c)
            else:
                val = (p - R) @ (ne - N[c, j])
                k = int(np.argmin(val))
                col.add("thm1-bisector", val[k] / d_c, c, j,
                        f"cell {c}: on face {j}'s region of influence the cell field points back "
                        f"across the bisector with the exit face {e} at {_fmt(R[k])}", closed=True,
                        scale=d_c)
    if gc is not None and kind[gc] == CELL_GOAL:
        from .._field.evaluate import evaluate

        # at the goal as the user gives it (evaluate shifts to the field's frame)
        g_user = np.asarray(field.goal, np.float64)[None]
        v0 = np.asarray(evaluate(field, g_user, cells=np.array([gc])))[0]
        col.add("goal-zero", 1.0 if np.all(v0 == 0) else -float(np.abs(v0).max()), gc, -1,
                f"goal cell {gc}: the field at the goal is {_fmt(v0)}, not 0")
    viol = tuple(sorted(col.violations, key=lambda v: (v.margin, v.cell, v.face)))
    min_margin = min(col.margins.values()) if col.margins else 0.0
    return Certificate(
        ok=not viol,
        min_margin=float(min_margin),
        margins=dict(sorted(col.margins.items())),
        violations=viol,
        exact=tuple(sorted(col.margins)),
        sampled=(),
        n_cells_checked=checked,
        notes=("goal-cell field V_c . (x_g - x) > 0 holds by construction of the kernel",),
    )
