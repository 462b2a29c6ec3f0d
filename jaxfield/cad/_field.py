"""The smooth feedback field of paper section V-C on a CAD (device side).

`build_field(cad, goal)` (host: plan + packing) returns a `CADField` pytree that
`jf.evaluate`, `jf.locate` and `jf.rollout` accept (they dispatch to its `_jf_*`
methods). The kernel (`vector_at`) is written for one point and vmapped.

Formulas (derived from the properties the paper states; the OCR is damaged):

* relative heights (eq. 6): `h_j(x) = (x_j - l_j(x)) / (u_j(x) - l_j(x))` with the
  lower/upper bounding sections of the cell at level j (level 1: the interval ends);
* cell field: `V_c = Jh(x)^{-1} (h(p_a) - h(x))`, `p_a` the algebraic point of the
  exit face (the goal in the goal cell); Jh is lower triangular (cylindrical), so
  the inverse is a forward substitution;
* distances (eq. 7): lower face of level j: `h_j / h_j(p_a)`, upper face:
  `(1 - h_j) / (1 - h_j(p_a))` (equal at the relative height of p_a); in the exit
  level i the unscaled `h_i`, `1 - h_i` (p_a lies on the face);
* window (eqs. 8-9): satisfaction `w_j = b((t_j - (1 - alpha)) / alpha)` with
  `t_j = (h_j - h_j(p_a)) / (eta_j^+ - h_j(p_a))` above p_a (resp. with the lower
  window bound below), eta the window's bounds in the cell's relative heights on
  the exit face; `d_n = 1 - prod_j (1 - w_j)` (the recursion
  d_j = d_{j-1} + (1 - d_{j-1}) w_j): 0 on the inner part of the window, 1 on the
  face outside it;
* the exit face is split into the window W (face field outward) and the rest R
  (face field inward) with distances `rho_W = rho + kappa relu(2 d_n - 1)` and
  `rho_R = rho + kappa relu(1 - 2 d_n)`: on the face both are 0 exactly on their own
  part, and they are equal exactly where d_n = 1/2, so the usual bump parameter
  `s = 1 - prod_{j != i} (rho_j - rho_i) / (rho_j + rho_i)` (eq. 10, shared with the
  polygonal kernel) is 0 on W and on R, 1 on the boundary between their regions
  (the paper's "additional product terms that use d_n");
* `V = unit((1 - b(s)) V_f + b(s) unit(V_c))`, V_f = -+e_j on the upper/lower face
  of level j (inward) except on W (outward); times the goal decay in the goal cell.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field as dc_field

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .._field.kernel import bump, bump_parameter, goal_decay, unit
from .._rollout import Rollout, _concat, drive, run_batch, step_plan
from .._compact import row_map
from .._field.types import float_dtype
from ._algebra import section_near
from ._decompose import CAD, goal_cell
from ._errors import CADError
from ._sections import (
    SectionTable, cheb_basis, cylinder_basis, fit_sections, pack_table, poly_eval,
    section_value_row, u_of_x,
)

__all__ = ["CADField", "build_field2", "vector_at", "locate_point"]

KIND_GOAL, KIND_MID, KIND_UNREACHABLE = 1, 0, -1


class CADInfo(dict):
    """Host metadata of a `CADField` (a dict: cad, plan, timings, fit error). Never
    traced; compares equal to any other CADInfo so rebuilt fields reuse compiled code."""

    def __eq__(self, other):
        return isinstance(other, CADInfo)

    def __hash__(self):
        return 0


class _CADFieldAPI:
    """What `jf.evaluate`, `jf.locate` and `jf.rollout` dispatch to, for the 2-D and
    3-D CAD fields alike (they provide `dim`, `dtype`, `locate_one`, `vector_one`).
    `mesh=` splits the points over the devices of a `jax.sharding.Mesh` with the
    field replicated, exactly as for polygonal fields (`jaxfield._shard`)."""

    @property
    def dim(self) -> int:
        return self.goal.shape[0]

    @property
    def dtype(self):
        return self.goal.dtype

    @property
    def n_cells(self) -> int:
        return self.cell_k.shape[0]

    def _points(self, points):
        p = jnp.asarray(points)
        if p.ndim == 0 or p.shape[-1] != self.dim:
            raise CADError(f"points must have shape (..., {self.dim}), got {tuple(p.shape)}")
        lead = p.shape[:-1]
        return p.reshape(-1, self.dim).astype(self.dtype), lead

    def _jf_locate(self, points, mesh=None):
        p, lead = self._points(points)
        n = p.shape[0]
        if mesh is not None:
            from .._shard import sharded_call

            return sharded_call(_locate_body, mesh, self, (p,)).reshape(lead)
        return _locate(self, _pad(p))[:n].reshape(lead)

    def _jf_evaluate(self, points, cells=None, mesh=None):
        p, lead = self._points(points)
        n = p.shape[0]
        c = None
        if cells is not None:
            c = jnp.asarray(cells, jnp.int32).reshape(-1)
            if c.shape[0] != n:
                raise CADError(f"cells has {c.shape[0]} entries for {n} points")
        if mesh is not None:
            from .._shard import sharded_call

            v = (sharded_call(_evaluate_body, mesh, self, (p,)) if c is None
                 else sharded_call(_evaluate_cells_body, mesh, self, (p, c)))
        else:
            v = (_evaluate(self, _pad(p)) if c is None
                 else _evaluate_cells(self, _pad(p), _pad(c)))[:n]
        return v.reshape(lead + (self.dim,))

    def _jf_rollout(self, starts, dt, steps, *, goal_tol=None, save_every=1,
                    stop_when_done=True, integrator="rk4", summary_only=False,
                    chunk_size=None, progress=None, mesh=None, safe=True):
        return rollout(self, starts, dt, steps, goal_tol=goal_tol, save_every=save_every,
                       stop_when_done=stop_when_done, integrator=integrator,
                       summary_only=summary_only, chunk_size=chunk_size, progress=progress,
                       mesh=mesh, safe=safe)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class CADField(_CADFieldAPI):
    """A packed CAD field (pytree of arrays; `info` is static host metadata).

    Padding contract: `cyl_sections[k, m]` past the cylinder's real sections holds
    the row of its top box section (never below a point in the box), and
    `sector_cell[k, j]` is -1 for obstacle sectors and padding. Outputs: NaN rows
    (vectors) and -1 (cells) outside the free space and in cells not connected to
    the goal.

    Attributes (C free cells, K cylinders, d = 2):
        tab: the `SectionTable`.
        crit: `(K + 1,)` interval ends (box sides included).
        cyl_sections: `(K, M)` int32 section rows of each cylinder, bottom to top.
        cyl_cheb: `(K, M, N)` their Chebyshev fits (a constant section: c_0 = value),
            gathered as one block by `locate`.
        sector_cell: `(K, M - 1)` int32 free cell of each sector, -1 otherwise.
        cell_k, cell_lo, cell_hi: `(C,)` int32 cylinder and bounding section rows.
        kind: `(C,)` int32 1 goal, 0 intermediate, -1 unreachable.
        exit_dim, exit_side: `(C,)` int32 level (0-based) and side (0 lower, 1 upper)
            of the exit face; -1 in the goal cell.
        target: `(C, d)` relative coordinates of the exit's algebraic point (or goal).
        scale: `(C, d, 2)` divisors of the lower / upper face distances.
        window: `(C, d, 2)` window bounds (relative heights) per level above the exit.
        window_on: `(C, d, 2)` bool: that window bound is a real bound (not the
            face's own end).
        has_window: `(C,)` bool: the exit is a proper part of its face.
        neighbors: `(C, Nn)` int32 adjacent cells, -1 padded.
        goal, goal_radius, alpha, kappa: goal point `(d,)` and scalars.
        box: `(d, 2)`.
    """

    tab: SectionTable
    crit: jax.Array
    cyl_sections: jax.Array
    cyl_cheb: jax.Array
    sector_cell: jax.Array
    cell_k: jax.Array
    cell_lo: jax.Array
    cell_hi: jax.Array
    kind: jax.Array
    exit_dim: jax.Array
    exit_side: jax.Array
    target: jax.Array
    scale: jax.Array
    window: jax.Array
    window_on: jax.Array
    has_window: jax.Array
    neighbors: jax.Array
    goal: jax.Array
    goal_radius: jax.Array
    alpha: jax.Array
    kappa: jax.Array
    box: jax.Array
    info: CADInfo = dc_field(metadata=dict(static=True), default_factory=CADInfo)

    # one-point kernels (the shared evaluate / locate / rollout use these)
    def locate_one(self, x):
        return locate_point(self, x)

    def vector_one(self, x, c):
        return vector_at(self, x, c)


def _pad(a):
    """Rows padded (with copies of row 0) to the next power of two >= 256, so that
    batches of nearby sizes share one compilation; callers cut the padding off."""
    n = a.shape[0]
    m = max(256, 1 << max(0, n - 1).bit_length())
    if m == n or n == 0:
        return a
    return jnp.concatenate([a, jnp.broadcast_to(a[:1], (m - n,) + a.shape[1:])])


# ---------------------------------------------------------------- kernel ----

def cell_rows(f: CADField):
    """`(C, W)` one row per cell: a, b, kind, exit level, exit side, has_window,
    target (d), scale (2d), window (2d), window_on (2d), then the packed rows of the
    lower and upper bounding sections (see `SectionTable`)."""
    fl = f.target.dtype
    a = f.crit[f.cell_k]
    b = f.crit[f.cell_k + 1]
    head = jnp.stack([a, b, f.kind.astype(fl), f.exit_dim.astype(fl),
                      f.exit_side.astype(fl), f.has_window.astype(fl)], axis=1)
    C = f.cell_k.shape[0]
    return jnp.concatenate([head, f.target, f.scale.reshape(C, -1), f.window.reshape(C, -1),
                            f.window_on.astype(fl).reshape(C, -1),
                            f.tab.packed[f.cell_lo], f.tab.packed[f.cell_hi]], axis=1)


def _cell_data(f: CADField, c):
    """The cell's row (one gather per point), as named pieces."""
    row = cell_rows(f)[c]
    d = f.dim
    out = {}
    pos = 0
    for name, n in (("a", 1), ("b", 1), ("kind", 1), ("e", 1), ("side", 1), ("win", 1),
                    ("target", d), ("scale", 2 * d), ("window", 2 * d), ("window_on", 2 * d)):
        out[name] = row[pos:pos + n]
        pos += n
    L = f.tab.packed.shape[1]
    out["lo_row"], out["hi_row"] = row[pos:pos + L], row[pos + L:pos + 2 * L]
    for k in ("a", "b", "kind", "e", "side", "win"):
        out[k] = out[k][0]
    out["kind"] = jnp.round(out["kind"]).astype(jnp.int32)
    out["e"] = jnp.round(out["e"]).astype(jnp.int32)
    out["side"] = jnp.round(out["side"]).astype(jnp.int32)
    out["win"] = out["win"] > 0.5
    out["scale"] = out["scale"].reshape(d, 2)
    out["window"] = out["window"].reshape(d, 2)
    out["window_on"] = out["window_on"].reshape(d, 2) > 0.5
    return out


def _bounds(f: CADField, x, cd):
    """(lo, hi, dlo, dhi) per level `(d,)` of the cell (data `cd`) at x: level 0 the
    interval ends, level 1 the bounding sections (with their x-derivatives)."""
    a, b = cd["a"], cd["b"]
    n = f.tab.cheb.shape[1]
    dx, dy = f.tab.coeffs.shape[1:]
    basis = cylinder_basis(x[0], a, b, n)
    one = (jnp.ones_like(x[0]),)
    lo1, dlo = jax.jvp(lambda t: section_value_row(t, cd["lo_row"], n, dx, dy, basis), (x[0],), one)
    hi1, dhi = jax.jvp(lambda t: section_value_row(t, cd["hi_row"], n, dx, dy, basis), (x[0],), one)
    zero = jnp.zeros_like(a)
    return (jnp.stack([a, lo1]), jnp.stack([b, hi1]), jnp.stack([zero, dlo]),
            jnp.stack([zero, dhi]))


def _rel(f: CADField, x, c, cd=None):
    """Relative heights h `(d,)` and the lower-triangular Jacobian Jh `(d, d)`."""
    cd = _cell_data(f, c) if cd is None else cd
    lo, hi, dlo, dhi = _bounds(f, x, cd)
    w = hi - lo
    ok = w > 0
    ws = jnp.where(ok, w, 1.0)
    h = jnp.where(ok, (x - lo) / ws, 0.0)  # h = 0 where the bounds meet (measure zero)
    # d h_1 / d x_0 = -(lo' + h_1 (hi' - lo')) / w_1 ; d h_j / d x_j = 1 / w_j
    diag = jnp.where(ok, 1.0 / ws, 1.0)
    j10 = jnp.where(ok[1], -(dlo[1] + h[1] * (dhi[1] - dlo[1])) / ws[1], 0.0)
    J = jnp.stack([jnp.stack([diag[0], jnp.zeros_like(j10)]), jnp.stack([j10, diag[1]])])
    return h, J


def _tri_solve(J, r):
    """Forward substitution for lower-triangular J (d static)."""
    d = r.shape[0]
    v = []
    for j in range(d):
        acc = r[j]
        for m in range(j):
            acc = acc - J[j, m] * v[m]
        v.append(acc / J[j, j])
    return jnp.stack(v)


def vector_at(f: CADField, x, c):
    """The field at one point `x (d,)` of cell `c` (-1 = none): `(d,)`, NaN outside."""
    valid = (c >= 0) & (c < f.n_cells)
    c = jnp.where(valid, c, 0)
    cd = _cell_data(f, c)
    valid = valid & (cd["kind"] >= 0)
    h, J = _rel(f, x, c, cd)
    return blend(x, h, J, cd, cd["target"], valid, f.alpha, f.kappa, f.goal, f.goal_radius)


def blend(x, h, J, cd, mid, valid, alpha, kappa, goal, goal_radius):
    """Section V-C's field at one point from its relative heights `h (d,)`, their
    lower-triangular Jacobian `J (d, d)` and the cell data `cd` (kind, exit level `e`
    and `side`, `win`, `target (d,)`, `scale (d, 2)`, `window (d, 2)`,
    `window_on (d, 2)`); `mid (d,)`: the centre of the window per level from which
    the satisfaction functions are measured (the target in 2-D, where the window
    bounds are constants; the window's midpoint at the point where they vary).
    Shared by the 2-D and 3-D kernels (any d)."""
    d = x.shape[0]
    kind = cd["kind"]
    tgt = cd["target"]
    vc = unit(_tri_solve(J, tgt - h))

    sc = cd["scale"]
    rho = jnp.stack([h / sc[:, 0], (1 - h) / sc[:, 1]], axis=1).reshape(-1)  # lo0, hi0, lo1, hi1
    # window distance d_n over the levels above the exit level
    e, side = cd["e"], cd["side"]
    a = alpha
    keep = jnp.ones((), x.dtype)
    for j in range(d):
        above = h[j] >= mid[j]
        bound = jnp.where(above, cd["window"][j, 1], cd["window"][j, 0])
        on = jnp.where(above, cd["window_on"][j, 1], cd["window_on"][j, 0]) & (j > e)
        den = bound - mid[j]
        okd = on & (jnp.abs(den) > 0)
        t = jnp.where(okd, (h[j] - mid[j]) / jnp.where(okd, den, 1.0), 0.0)
        wj = jnp.where(okd, bump((t - (1 - a)) / a), 0.0)
        keep = keep * (1 - wj)
    dn = 1 - keep
    slot = jnp.maximum(2 * e + side, 0)
    at_slot = jnp.arange(2 * d) == slot  # one-hot selections: no gathers or scatters
    rho_exit = jnp.sum(jnp.where(at_slot, rho, 0.0))
    win = cd["win"] & (e >= 0)
    rho = rho + jnp.where(at_slot & win, kappa * jax.nn.relu(2 * dn - 1), 0.0)
    rho_r = rho_exit + kappa * jax.nn.relu(1 - 2 * dn)
    rho = jnp.concatenate([rho, rho_r[None]])
    mask = jnp.concatenate([jnp.ones((2 * d,), bool), win[None]])

    eye = jnp.eye(d, dtype=x.dtype)
    vf = jnp.stack([eye, -eye], axis=1).reshape(2 * d, d)  # inward: +e_j lower, -e_j upper
    is_exit = at_slot & (e >= 0)
    vf = jnp.where(is_exit[:, None], -vf, vf)  # outward on the exit (window)
    vf_exit = jnp.sum(jnp.where(at_slot[:, None], vf, 0.0), axis=0)
    vf = jnp.concatenate([vf, -vf_exit[None]])  # the rest R of the exit face: inward

    i, s = bump_parameter(rho, mask)
    b = bump(s)
    vf_i = jnp.sum(jnp.where((jnp.arange(2 * d + 1) == i)[:, None], vf, 0.0), axis=0)
    v = unit((1 - b) * vf_i + b * vc)
    d2 = jnp.sum((goal - x) ** 2)
    pos = d2 > 0
    dist = jnp.where(pos, jnp.sqrt(jnp.where(pos, d2, 1.0)), 0.0)
    v = v * jnp.where(kind == KIND_GOAL, goal_decay(dist, goal_radius), 1.0)
    return jnp.where(valid, v, jnp.nan)


def _count_quadratic(f: CADField, x):
    """Sections below x in its cylinder when every obstacle is quadratic in y (discs,
    ellipses...): p = A y^2 + B y + C is > 0 at the box bottom, so for a point where
    all p > 0 its two roots lie between the bottom and x[1] iff A > 0, B^2 > 4 A C
    and the vertex -B / 2A lies between. Exact up to the rounding of p; no fits."""
    c = f.tab.coeffs  # (P, Dx, Dy)
    dx = c.shape[1]
    xp = jnp.stack([x[0] ** i for i in range(dx)]) if dx > 1 else jnp.ones((1,), x.dtype)
    A, B, C = (c[:, :, j] @ xp if j < c.shape[2] else 0.0 for j in (2, 1, 0))
    disc = B * B - 4 * A * C
    pos = A > 0
    yv = -B / jnp.where(pos, 2 * A, 1.0)
    two = pos & (disc > 0) & (yv > f.box[1, 0]) & (yv < x[1])
    return 2 * jnp.sum(two)


def _count_fits(f: CADField, x, k):
    """Sections below x (the box bottom excluded) from the Chebyshev fits: all
    cylinders' fits at once as one matrix product (a dense product is much faster on
    CPU than gathering the cylinder's block), then the cylinder's row is kept."""
    K, M, N = f.cyl_cheb.shape
    u, _ = u_of_x(x[0], f.crit[k], f.crit[k + 1])
    T, _ = cheb_basis(u, N)
    Y = (f.cyl_cheb.reshape(K * M, N) @ T).reshape(K, M)
    ys = jnp.sum(jnp.where((jnp.arange(K) == k)[:, None], Y, 0.0), axis=0)
    return jnp.sum(ys[1:] < x[1])


def locate_point(f: CADField, x):
    """Free cell of one point: the cylinder by the critical values, the sector by
    counting the sections below the point (closed form when every obstacle is
    quadratic in y, else from the fits), -1 outside the open box or where an
    obstacle polynomial is <= 0."""
    K = f.cyl_sections.shape[0]
    k = jnp.clip(jnp.sum(x[0] >= f.crit[1:-1]), 0, K - 1)
    if f.tab.coeffs.shape[2] <= 3:
        j = _count_quadratic(f, x)
    else:
        j = _count_fits(f, x, k)
    cell = f.sector_cell[k, jnp.clip(j, 0, f.sector_cell.shape[1] - 1)]
    inside = jnp.all((x > f.box[:, 0]) & (x < f.box[:, 1]))
    vals = jax.vmap(lambda cf: poly_eval(cf, x[0], x[1])[0])(f.tab.coeffs)
    ok = inside & jnp.all(vals > 0)
    return jnp.where(ok, cell, -1).astype(jnp.int32)


# blocks of rows keep the intermediates in cache (see jaxfield._compact.row_map)
def _locate_body(f, p):
    return row_map(f.locate_one, p)


def _evaluate_body(f, p):
    return row_map(lambda x: f.vector_one(x, f.locate_one(x)), p)


def _evaluate_cells_body(f, p, c):
    return row_map(f.vector_one, p, c)


_locate = jax.jit(_locate_body)
_evaluate = jax.jit(_evaluate_body)
_evaluate_cells = jax.jit(_evaluate_cells_body)


# ---------------------------------------------------------------- build -----

def _plan(cad: CAD, g: int):
    """Dijkstra from the goal cell over the free-cell graph (edge weight: cell sample
    -> face point -> cell sample). Returns successor cell and exit face per cell."""
    n = len(cad.cells)
    rows, cols, w, best = [], [], [], {}
    for fc in cad.faces:
        pa = np.asarray(cad.cells[fc.left].sample)
        pb = np.asarray(cad.cells[fc.right].sample)
        q = np.asarray(fc.point)
        wt = np.linalg.norm(pa - q) + np.linalg.norm(q - pb)
        key = (min(fc.left, fc.right), max(fc.left, fc.right))
        if key not in best or wt < best[key][0]:
            best[key] = (wt, fc.id)
    for (u, v), (wt, _) in best.items():
        rows += [u, v]
        cols += [v, u]
        w += [wt, wt]
    graph = csr_matrix((w, (rows, cols)), shape=(n, n))
    dist, pred = dijkstra(graph, directed=False, indices=g, return_predecessors=True)
    succ = np.full(n, -1)
    exit_face = np.full(n, -1)
    for c in range(n):
        if c != g and np.isfinite(dist[c]):
            succ[c] = pred[c]
            exit_face[c] = best[(min(c, pred[c]), max(c, pred[c]))][1]
    return succ, exit_face, dist


def build_field2(cad: CAD, goal, *, goal_radius=None, alpha: float = 0.5, kappa: float = 1.0,
                n_cheb: int = 24, dtype=None) -> CADField:
    """The smooth feedback field on `cad` converging to `goal` (host: plan + pack).

    Args:
        cad: from `jaxfield.cad.decompose` (a 3-D `CAD3` gives a `CADField3`).
        goal: `(2,)` point in a free 2-cell (not on a critical line); `(3,)` in 3-D.
        goal_radius: radius of the ball where the field decays to 0 (default: a
            quarter of the goal's distance to its cell's boundary).
        alpha: window margin of the satisfaction functions (0 < alpha < 1).
        kappa: weight of the window/rest separation in the exit face's distances.
        n_cheb: Chebyshev coefficients per section.
        dtype: float dtype (default: float64 under `jax_enable_x64`, else float32).
    """
    t0 = time.perf_counter()
    if not 0 < alpha < 1:
        raise CADError(f"alpha must lie in (0, 1), got {alpha}")
    goal = np.asarray(goal, float).reshape(-1)
    if goal.shape != (2,):
        raise CADError(f"goal must have shape (2,), got {goal.shape}")
    g = goal_cell(cad, goal)
    dtype = float_dtype() if dtype is None else jnp.dtype(dtype)
    arrays, sid, fit_err = fit_sections(cad, n_cheb)
    succ, exit_face, dist = _plan(cad, g)

    K = len(cad.cylinders)
    M = max(len(s) for s in sid)
    cyl_sections = np.zeros((K, M), np.int32)
    sector_cell = np.full((K, M - 1), -1, np.int32)
    for k, ids in enumerate(sid):
        cyl_sections[k, :len(ids)] = ids
        cyl_sections[k, len(ids):] = ids[-1]  # the top box section
        sector_cell[k, :len(ids) - 1] = cad.cylinders[k].sector_cell
    C = len(cad.cells)
    cell_k = np.array([c.k for c in cad.cells], np.int32)
    cell_lo = np.array([sid[c.k][c.lo] for c in cad.cells], np.int32)
    cell_hi = np.array([sid[c.k][c.hi] for c in cad.cells], np.int32)
    kind = np.where(np.isfinite(dist), KIND_MID, KIND_UNREACHABLE).astype(np.int32)
    kind[g] = KIND_GOAL
    exit_dim = np.full(C, -1, np.int32)
    exit_side = np.full(C, -1, np.int32)
    target = np.zeros((C, 2))
    scale = np.ones((C, 2, 2))
    window = np.zeros((C, 2, 2))
    window_on = np.zeros((C, 2, 2), bool)
    has_window = np.zeros(C, bool)
    for c in cad.cells:
        f_id = exit_face[c.id]
        if f_id < 0:
            continue
        fc = cad.faces[f_id]
        side = 1 if fc.left == c.id else 0
        rng = c.right if side == 1 else c.left
        pts = cad.fibres[fc.fibre].points
        Llo, Lhi = float(pts[rng[0]]), float(pts[rng[1]])
        eta_lo = (float(pts[fc.index]) - Llo) / (Lhi - Llo)
        eta_hi = (float(pts[fc.index + 1]) - Llo) / (Lhi - Llo)
        exit_dim[c.id], exit_side[c.id] = 0, side
        target[c.id] = (side, 0.5 * (eta_lo + eta_hi))
        window[c.id, 1] = (eta_lo, eta_hi)
        window_on[c.id, 1] = (fc.index > rng[0], fc.index + 1 < rng[1])
        has_window[c.id] = window_on[c.id, 1].any()
        scale[c.id, 1] = (target[c.id, 1], 1 - target[c.id, 1])
    (x0, x1), (y0, y1) = cad.box
    crit = np.array([fb.x for fb in cad.fibres])
    nb = max([len(c.neighbors) for c in cad.cells] + [1])
    neighbors = np.full((C, nb), -1, np.int32)
    for c in cad.cells:
        for m, (_, _, o) in enumerate(c.neighbors):
            neighbors[c.id, m] = o
    tab = SectionTable(*(jnp.asarray(arrays[k], dt) for k, dt in (
        ("poly", jnp.int32), ("const", dtype), ("ab", dtype), ("cheb", dtype),
        ("guard", dtype), ("coeffs", dtype))))
    tab = pack_table(tab)
    j = lambda a, dt=dtype: jnp.asarray(a, dt)  # noqa: E731
    cheb = np.asarray(arrays["cheb"]).copy()
    const = np.asarray(arrays["poly"]) < 0
    cheb[const] = 0
    cheb[const, 0] = np.asarray(arrays["const"])[const]
    cyl_cheb = cheb[cyl_sections]
    f = CADField(tab, j(crit), j(cyl_sections, jnp.int32), j(cyl_cheb), j(sector_cell, jnp.int32),
                 j(cell_k, jnp.int32), j(cell_lo, jnp.int32), j(cell_hi, jnp.int32),
                 j(kind, jnp.int32), j(exit_dim, jnp.int32), j(exit_side, jnp.int32),
                 j(target), j(scale), j(window), j(window_on, bool), j(has_window, bool),
                 j(neighbors, jnp.int32), j(goal), j(1.0), j(alpha), j(kappa),
                 j([[x0, x1], [y0, y1]]), CADInfo())
    # the goal cell: target and scales from the goal's relative coordinates (host,
    # 60-digit section values: no eager JAX operations, which would each compile)
    gc = cad.cells[g]
    cyl = cad.cylinders[gc.k]
    gx = mpmath.mpf(goal[0])
    bnd = []
    for sec in (cyl.sections[gc.lo], cyl.sections[gc.hi]):
        if sec.poly < 0:
            bnd.append(y0 if sec.poly == -1 else y1)
        else:
            bnd.append(float(section_near(cad._C[sec.poly], gx, sec.branch,
                                          mpmath.mpf(y0), mpmath.mpf(y1))))
    lo = np.array([cyl.a, bnd[0]])
    hi = np.array([cyl.b, bnd[1]])
    hg = (goal - lo) / (hi - lo)
    target[g] = hg
    scale[g] = np.stack([hg, 1 - hg], axis=1)
    room = float(min(np.min(goal - lo), np.min(hi - goal)))
    r = 0.25 * room if goal_radius is None else float(goal_radius)
    info = CADInfo({"cad": cad, "n_cells": C, "goal_cell": g, "successor": succ.tolist(),
            "exit_face": exit_face.tolist(), "max_fit_error": fit_err,
            "build_seconds": time.perf_counter() - t0, "windows": int(has_window.sum())})
    return CADField(**{**f.__dict__, "target": j(target), "scale": j(scale),
                       "goal_radius": j(r), "info": info})


# -------------------------------------------------------------- rollout -----

def _loc(f, p):
    return jax.vmap(f.locate_one)(p)


def _vel_cells(f, y):
    """The field at points `y (N, d)` (located first; 0 where it is not finite) and
    the cells located there."""
    c = _loc(f, y)
    v = jax.vmap(f.vector_one)(y, c)
    return jnp.where(jnp.isfinite(v), v, 0.0), c


def _vel(f, y):
    return _vel_cells(f, y)[0]


def _rk4(f, x, dt):
    k1, _ = _vel_cells(f, x)
    k2, c2 = _vel_cells(f, x + 0.5 * dt * k1)
    k3, c3 = _vel_cells(f, x + 0.5 * dt * k2)
    k4, c4 = _vel_cells(f, x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), (c2, c3, c4)


def _euler(f, x, dt):
    return x + dt * _vel(f, x), ()


def _heun(f, x, dt):
    k1, _ = _vel_cells(f, x)
    k2, c2 = _vel_cells(f, x + dt * k1)
    return x + dt / 2 * (k1 + k2), (c2,)


_METHODS = {"rk4": _rk4, "heun": _heun, "euler": _euler}


REFINE = (1, 8, 64)


def _step(f, x, c, dt, method):
    """One step of dt. Trajectories whose step leaves the free space or jumps past the
    neighbours of their cell are redone with 8, then 64 substeps; each level runs
    under `lax.cond` (free unless some trajectory needs it) and the substep count is
    traced, so the integrator is compiled once. A substep that would leave the free
    space is not taken (the trajectory waits for the next level)."""
    adv = _METHODS[method]

    def ok_of(c_old, c_new):
        nb = f.neighbors[jnp.maximum(c_old, 0)]
        return (c_new >= 0) & ((c_new == c_old) | jnp.any(nb == c_new[:, None], axis=1))

    # fields with a `successor` array (3-D) also redo steps whose intermediate stages
    # sample a cell off the plan (not the current one, its successor or the next one,
    # nor the step's end cell or its successor; thin cells: an RK4 stage beyond a
    # sliver mixes fields that do not match across non-exit faces)
    succ = getattr(f, "successor", None)

    def stages_ok(c_old, stage_cells, c_new):
        ok = jnp.ones(c_old.shape, bool)
        if succ is None:
            return ok
        nxt = succ[jnp.maximum(c_old, 0)]
        nxt2 = jnp.where(nxt >= 0, succ[jnp.maximum(nxt, 0)], -1)
        # the step's own end cell (a neighbour, by `ok_of`) and its successor count
        # as on the plan too: near a fold of a section (where it meets a cylinder
        # wall with a vertical tangent) the fitted sections leave the field a small
        # component across a non-exit face, and a trajectory that crosses it goes on
        # by the next cell's field (to the same later cells) instead of waiting for
        # ever at the face (the sphere crossing a tube stalled there)
        new_nxt = jnp.where(c_new >= 0, succ[jnp.maximum(c_new, 0)], -1)
        for cs_ in stage_cells:
            ok = ok & ((cs_ == c_old) | ((cs_ == nxt) & (nxt >= 0)) | ((cs_ == nxt2) & (nxt2 >= 0))
                       | ((cs_ == c_new) & (c_new >= 0)) | ((cs_ == new_nxt) & (new_nxt >= 0)))
        return ok

    def redo(state, n):
        x1, c1, bad = state
        h = dt / n.astype(x.dtype)

        def body(_, carry):
            xs, cs, okall = carry
            xn, stage_cells = adv(f, xs, h)
            cn = _loc(f, xn)
            good = ok_of(cs, cn) & stages_ok(cs, stage_cells, cn)
            return jnp.where(good[:, None], xn, xs), jnp.where(good, cn, cs), okall & good

        xs, cs, okall = jax.lax.fori_loop(0, n, body, (x, c, jnp.ones_like(bad)))
        return (jnp.where(bad[:, None], xs, x1), jnp.where(bad, cs, c1), bad & ~okall)

    def level(i, state):
        n = jnp.asarray(REFINE, jnp.int32)[i]
        return jax.lax.cond(jnp.any(state[2]), lambda s: redo(s, n), lambda s: s, state)

    bad0 = c >= 0
    x1, c1, _ = jax.lax.fori_loop(0, len(REFINE), level, (x, c, bad0))
    return x1, c1


def _rollout_impl(f, starts, dt, goal_tol, limit=None, *, steps, save_every, stop_when_done,
                  method, summary_only):
    c0 = _loc(f, starts)
    reached0 = (jnp.linalg.norm(starts - f.goal, axis=1) <= goal_tol) & (c0 >= 0)
    hit0 = jnp.where(reached0, 0, -1).astype(jnp.int32)

    def step(carry, k):
        x, c, reached, hit, aux = carry
        xn, cn = _step(f, x, c, dt, method)
        frozen = reached | (c < 0)
        xn = jnp.where(frozen[:, None], x, xn)
        cn = jnp.where(frozen, c, cn)
        now = (jnp.linalg.norm(xn - f.goal, axis=1) <= goal_tol) & (cn >= 0)
        hit = jnp.where(~reached & now, k + 1, hit)
        return (xn, cn, reached | now, hit, aux), None

    return drive(step, (starts, c0, reached0, hit0, ()), dt, steps=steps, save_every=save_every,
                 stop_when_done=stop_when_done, summary_only=summary_only, limit=limit)


_rollout_jit = jax.jit(_rollout_impl, static_argnames=(
    "steps", "save_every", "stop_when_done", "method", "summary_only"))


def rollout(f: CADField, starts, dt=0.02, steps=2000, *, goal_tol=None, save_every=1,
            stop_when_done=True, integrator="rk4", summary_only=False, chunk_size=None,
            progress=None, mesh=None, safe=True) -> Rollout:
    """Integrate dx/dt = V(x) from `starts (N, d)` (a 2-D `CADField` or a 3-D
    `CADField3`); the same options and `Rollout` as `jaxfield.rollout`, `mesh`
    included (the starts split over its devices, the field replicated). Jitted."""
    if steps < 0 or save_every < 1 or steps % save_every:
        raise CADError(f"steps ({steps}) must be >= 0 and a multiple of save_every "
                       f"({save_every}) >= 1")
    if not dt > 0:
        raise CADError(f"dt must be positive, got {dt}")
    if integrator not in _METHODS:
        raise CADError(f"integrator must be one of {tuple(_METHODS)}, got {integrator!r}")
    x, lead = f._points(starts)
    if len(lead) != 1:
        raise CADError(f"starts must have shape (N, {f.dim}), got {tuple(jnp.shape(starts))}")
    tol = 0.25 * f.goal_radius if goal_tol is None else jnp.asarray(goal_tol, f.dtype)
    cap, limit = step_plan(steps, save_every, bool(stop_when_done), bool(summary_only))
    kw = dict(steps=cap, save_every=save_every, stop_when_done=bool(stop_when_done),
              method=integrator, summary_only=bool(summary_only))
    dt_a = jnp.asarray(dt, f.dtype)
    n = x.shape[0]

    def run(b):
        return run_batch(_rollout_jit, _rollout_impl, mesh, f, b, (dt_a, tol, limit), kw, steps)

    if chunk_size is None or chunk_size >= n:
        out = run(x)
        if progress is not None:
            progress(n, n)
        return out
    parts = []
    for lo in range(0, n, chunk_size):
        b = x[lo:lo + chunk_size]
        if b.shape[0] < chunk_size:
            b = jnp.concatenate([b, jnp.full((chunk_size - b.shape[0], f.dim), jnp.nan, x.dtype)])
        parts.append(run(b))
        if progress is not None:
            progress(min(n, lo + chunk_size), n)
    return _concat(parts, n)
