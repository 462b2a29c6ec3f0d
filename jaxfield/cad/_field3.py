"""The smooth feedback field of paper section V-C on a 3-D CAD (device side).

`build_field(cad3, goal)` returns a `CADField3` pytree; `jf.evaluate`, `jf.locate`
and `jf.rollout` dispatch to its `_jf_*` methods. Same formulas as the 2-D field
(`_field.blend` is shared), with three levels:

* relative heights `h_1 = (x - a) / (b - a)`, `h_2 = (y - l_2(x)) / (u_2(x) - l_2(x))`
  (base sections: Chebyshev fits + safeguarded Newton, `_sections`),
  `h_3 = (z - l_3(x, y)) / (u_3(x, y) - l_3(x, y))` (z-sections: closed-form roots
  of `A z^2 + B(x, y) z + C(x, y)`, derivatives by the implicit function theorem
  `dz/dx = -p_x / p_z`, `dz/dy = -p_y / p_z`, `jax.custom_jvp`); Jh is lower
  triangular;
* the exit face is a free 2-cell of the stack over a base 1-cell: a face over a
  base section (level 2, normal mostly along y) or a piece of the plane x = c
  (level 1). Its window bounds in h_2 (for an x-face: constants, as in 2-D) and in
  h_3 (the z-bounds of the exit sector, functions of (x, y): the stack point's
  obstacle root, extended off its base 1-cell with the discriminant clamped at 0,
  in the cell's relative height) give the satisfaction functions, measured from
  the window's midpoint at the point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from dataclasses import field as dc_field

import jax
import jax.numpy as jnp
import mpmath
import numpy as np

from .._field.types import float_dtype
from ._algebra import section_near
from ._decompose import BOX_BOTTOM, BOX_TOP
from ._decompose3 import CAD3, WALL_LO, goal_cell3
from ._errors import CADError
from ._field import (
    KIND_GOAL,
    KIND_MID,
    KIND_UNREACHABLE,
    CADInfo,
    _CADFieldAPI,
    _plan,
    blend,
)
from ._sections import (
    SectionTable,
    cylinder_basis,
    fit_sections,
    pack_table,
    poly_eval,
    section_value_row,
)

__all__ = ["CADField3", "bounds3", "build_field3", "locate_point3", "vector_at3", "zsection"]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class CADField3(_CADFieldAPI):
    """A packed 3-D CAD field (pytree; `info` static host metadata).

    Attributes (C free 3-cells, K base cylinders, BC base 2-cells, P obstacles):
        tab: `SectionTable` of the base sections (level 2 bounds).
        crit: `(K + 1,)` critical x values with the box sides.
        cyl_sections: `(K, M)` base section rows per cylinder (padded with the top).
        base_cell: `(K, M - 1)` base 2-cell id of each base sector (-1 padding).
        zpoly, zs, zconst: `(BC, MZ)` z-sections of each base cell's stack: obstacle
            (-1 a wall / padding, value `zconst`), root label.
        zcell: `(BC, MZ - 1)` free 3-cell of each sector, -1 otherwise.
        oA, oB, oC: obstacles `A z^2 + B(x, y) z + C(x, y)`: `(P,)`, `(P, Dx, Dy)` x2.
        cell_k, cell_lo, cell_hi: `(C,)` base cylinder and base section rows.
        cell_zpoly, cell_zs, cell_zconst: `(C, 2)` lower / upper z-bound.
        kind, exit_dim, exit_side, target `(C, 3)`, scale `(C, 3, 2)`,
        window `(C, 3, 2)` (constant bounds; level 3 computed from win_z*),
        window_on `(C, 3, 2)`, has_window, win_zpoly / win_zs `(C, 2)`: the exit
        sector's lower / upper z-bound (used where window_on[:, 2] is set),
        neighbors `(C, Nn)`, successor `(C,)` (planned next cell, -1 in the goal
        cell and unreachable ones: the rollout redoes steps whose RK4 stages leave
        the plan), goal, goal_radius, alpha, kappa, box `(3, 2)`.
    """

    tab: SectionTable
    crit: jax.Array
    cyl_sections: jax.Array
    base_cell: jax.Array
    zpoly: jax.Array
    zs: jax.Array
    zconst: jax.Array
    zcell: jax.Array
    oA: jax.Array
    oB: jax.Array
    oC: jax.Array
    cell_k: jax.Array
    cell_lo: jax.Array
    cell_hi: jax.Array
    cell_zpoly: jax.Array
    cell_zs: jax.Array
    cell_zconst: jax.Array
    kind: jax.Array
    exit_dim: jax.Array
    exit_side: jax.Array
    target: jax.Array
    scale: jax.Array
    window: jax.Array
    window_on: jax.Array
    has_window: jax.Array
    win_zpoly: jax.Array
    win_zs: jax.Array
    neighbors: jax.Array
    successor: jax.Array
    goal: jax.Array
    goal_radius: jax.Array
    alpha: jax.Array
    kappa: jax.Array
    box: jax.Array
    info: CADInfo = dc_field(metadata={"static": True}, default_factory=CADInfo)

    # one-point kernels (used by the shared rollout in `_field`)
    def locate_one(self, x):
        return locate_point3(self, x)

    def vector_one(self, x, c):
        return vector_at3(self, x, c)


# ---------------------------------------------------------------- kernel ----

def _zsec_impl(x, y, A, Bc, Cc, s):
    """(z, dz/dx, dz/dy) of the root `(-B + s sqrt(D)) / 2A` of `A z^2 + B z + C`
    (`-C / B` when A = 0) at (x, y); D is clamped at 0 (then z = -B / 2A). The
    derivatives are the implicit-function ones `-p_x / p_z`, `-p_y / p_z`, capped
    where p_z is tiny (at the silhouettes, where they are unbounded)."""
    B, Bx, By = poly_eval(Bc, x, y)
    C, Cx, Cy = poly_eval(Cc, x, y)
    quad = A != 0
    As = jnp.where(quad, A, 1.0)
    D = B * B - 4 * A * C
    pos = D > 0
    sq = jnp.where(pos, jnp.sqrt(jnp.where(pos, D, 1.0)), 0.0)
    Bs = jnp.where(B != 0, B, 1.0)
    z = jnp.where(quad, (-B + s * sq) / (2 * As), -C / Bs)
    px, py = Bx * z + Cx, By * z + Cy
    pz = jnp.where(quad, s * sq, B)  # = 2 A z + B at the root
    eps = 1e-6 * (1 + jnp.abs(px) + jnp.abs(py))
    pzs = jnp.where(jnp.abs(pz) > eps, pz, jnp.where(pz >= 0, eps, -eps))
    zx, zy = -px / pzs, -py / pzs
    # off the section's base cell (D < 0) the clamped root is -B / 2A
    zx = jnp.where(quad & ~pos, -Bx / (2 * As), zx)
    zy = jnp.where(quad & ~pos, -By / (2 * As), zy)
    return z, zx, zy


@jax.custom_jvp
def zsection(x, y, A, Bc, Cc, s):
    """A z-section at (x, y), differentiable in (x, y) by the implicit function
    theorem (the obstacle data get no derivative)."""
    return _zsec_impl(x, y, A, Bc, Cc, s)[0]


@zsection.defjvp
def _zsection_jvp(primals, tangents):
    x, y, A, Bc, Cc, s = primals
    z, zx, zy = _zsec_impl(x, y, A, Bc, Cc, s)
    return z, zx * tangents[0] + zy * tangents[1]


def _zbound(f: CADField3, poly, s, const, x):
    """(z, z_x, z_y) of a z-bound (obstacle `poly` >= 0 with label s, else `const`)."""
    i = jnp.maximum(poly, 0)
    A, Bc, Cc = f.oA[i], f.oB[i], f.oC[i]
    z = zsection(x[0], x[1], A, Bc, Cc, s)
    _, zx, zy = _zsec_impl(x[0], x[1], A, Bc, Cc, s)
    wall = poly < 0
    zero = jnp.zeros_like(z)
    return (jnp.where(wall, const, z), jnp.where(wall, zero, zx), jnp.where(wall, zero, zy))


def _obstacle_values(f: CADField3, x):
    def one(A, Bc, Cc):
        B = poly_eval(Bc, x[0], x[1])[0]
        C = poly_eval(Cc, x[0], x[1])[0]
        return (A * x[2] + B) * x[2] + C
    return jax.vmap(one)(f.oA, f.oB, f.oC)


def locate_point3(f: CADField3, x):
    """Free 3-cell of one point: base cylinder by the critical values, base sector
    by counting the (Newton-refined) base sections below y, z-sector by counting
    the closed-form z-sections below z; -1 outside the open box or where an
    obstacle polynomial is <= 0."""
    K, M = f.cyl_sections.shape
    n = f.tab.cheb.shape[1]
    dx, dy = f.tab.coeffs.shape[1:]
    k = jnp.clip(jnp.sum(x[0] >= f.crit[1:-1]), 0, K - 1)
    basis = cylinder_basis(x[0], f.crit[k], f.crit[k + 1], n)
    rows = f.tab.packed[f.cyl_sections[k]]
    ys = jax.vmap(lambda r: section_value_row(x[0], r, n, dx, dy, basis))(rows)
    j = jnp.clip(jnp.sum(ys[1:] < x[1]), 0, M - 2)
    bc = jnp.maximum(f.base_cell[k, j], 0)
    zs = jax.vmap(lambda p, s, c: _zbound(f, p, s, c, x)[0])(f.zpoly[bc], f.zs[bc],
                                                              f.zconst[bc])
    m = jnp.clip(jnp.sum(zs[1:] < x[2]), 0, f.zcell.shape[1] - 1)
    cell = f.zcell[bc, m]
    inside = jnp.all((x > f.box[:, 0]) & (x < f.box[:, 1]))
    ok = inside & jnp.all(_obstacle_values(f, x) > 0) & (f.base_cell[k, j] >= 0)
    return jnp.where(ok, cell, -1).astype(jnp.int32)


def bounds3(f: CADField3, x, c):
    """The bounds of cell c at x per level: `lo, hi (3,)` and their derivatives
    `dlo, dhi (3, 2)` with respect to (x, y) (level 1: the interval ends; level 2:
    base sections, derivative in x by the implicit function theorem; level 3:
    z-sections, `(-p_x / p_z, -p_y / p_z)`)."""
    k = f.cell_k[c]
    a, b = f.crit[k], f.crit[k + 1]
    n = f.tab.cheb.shape[1]
    dx, dy = f.tab.coeffs.shape[1:]
    basis = cylinder_basis(x[0], a, b, n)
    one = (jnp.ones_like(x[0]),)
    lo_row, hi_row = f.tab.packed[f.cell_lo[c]], f.tab.packed[f.cell_hi[c]]
    l2, dl2 = jax.jvp(lambda t: section_value_row(t, lo_row, n, dx, dy, basis), (x[0],), one)
    u2, du2 = jax.jvp(lambda t: section_value_row(t, hi_row, n, dx, dy, basis), (x[0],), one)
    l3, l3x, l3y = _zbound(f, f.cell_zpoly[c, 0], f.cell_zs[c, 0], f.cell_zconst[c, 0], x)
    u3, u3x, u3y = _zbound(f, f.cell_zpoly[c, 1], f.cell_zs[c, 1], f.cell_zconst[c, 1], x)
    zero = jnp.zeros_like(a)
    lo = jnp.stack([a, l2, l3])
    hi = jnp.stack([b, u2, u3])
    dlo = jnp.stack([jnp.stack([zero, zero]), jnp.stack([dl2, zero]), jnp.stack([l3x, l3y])])
    dhi = jnp.stack([jnp.stack([zero, zero]), jnp.stack([du2, zero]), jnp.stack([u3x, u3y])])
    return lo, hi, dlo, dhi


def rel3(f: CADField3, x, c):
    """Relative heights h `(3,)`, lower-triangular Jacobian `(3, 3)` and the z-bounds
    `(l3, w3)` of cell c at x."""
    lo, hi, dlo, dhi = bounds3(f, x, c)
    w = hi - lo
    ok = w > 0
    ws = jnp.where(ok, w, 1.0)
    h = jnp.where(ok, (x - lo) / ws, 0.0)
    zero = jnp.zeros_like(w[0])
    # d h_j / d x_m = -(dl_j/dx_m + h_j (du_j/dx_m - dl_j/dx_m)) / w_j, m < j
    j10 = -(dlo[1, 0] + h[1] * (dhi[1, 0] - dlo[1, 0])) / ws[1]
    j20 = -(dlo[2, 0] + h[2] * (dhi[2, 0] - dlo[2, 0])) / ws[2]
    j21 = -(dlo[2, 1] + h[2] * (dhi[2, 1] - dlo[2, 1])) / ws[2]
    J = jnp.stack([jnp.stack([1 / ws[0], zero, zero]),
                   jnp.stack([j10, 1 / ws[1], zero]),
                   jnp.stack([j20, j21, 1 / ws[2]])])
    return h, J, lo[2], ws[2]


def vector_at3(f: CADField3, x, c):
    """The field at one point `x (3,)` of cell `c` (-1 = none): `(3,)`, NaN outside."""
    valid = (c >= 0) & (c < f.n_cells)
    c = jnp.where(valid, c, 0)
    kind = f.kind[c]
    valid = valid & (kind >= 0)
    h, J, l3, w3 = rel3(f, x, c)
    won = f.window_on[c]
    etas = []
    for side in (0, 1):
        zw = _zbound(f, f.win_zpoly[c, side], f.win_zs[c, side], 0.0, x)[0]
        etas.append(jnp.where(won[2, side], (zw - l3) / w3, float(side)))
    window = f.window[c].at[2].set(jnp.stack(etas))
    mid = 0.5 * (window[:, 0] + window[:, 1])
    cd = {"kind": kind, "e": f.exit_dim[c], "side": f.exit_side[c], "win": f.has_window[c],
          "target": f.target[c], "scale": f.scale[c], "window": window, "window_on": won}
    return blend(x, h, J, cd, mid, valid, f.alpha, f.kappa, f.goal, f.goal_radius)


# ---------------------------------------------------------------- build -----

def _coef_pad(m, dx, dy):
    out = np.zeros((dx, dy))
    for i, row in enumerate(m):
        for j, v in enumerate(row):
            out[i, j] = float(v)
    return out


def build_field3(cad: CAD3, goal, *, goal_radius=None, alpha: float = 0.5,
                 kappa: float = 1.0, n_cheb: int = 24, dtype=None) -> CADField3:
    """The smooth feedback field on a 3-D CAD converging to `goal` (host)."""
    t0 = time.perf_counter()
    if not 0 < alpha < 1:
        raise CADError(f"alpha must lie in (0, 1), got {alpha}")
    goal = np.asarray(goal, float).reshape(-1)
    if goal.shape != (3,):
        raise CADError(f"goal must have shape (3,), got {goal.shape}")
    g = goal_cell3(cad, goal)
    dtype = float_dtype() if dtype is None else jnp.dtype(dtype)
    base = cad.base
    arrays, sid, fit_err = fit_sections(base, n_cheb)
    succ, exit_face, dist = _plan(cad, g)
    (x0, x1), (y0, y1), (z0, z1) = cad.box

    K = len(base.cylinders)
    M = max(len(s) for s in sid)
    cyl_sections = np.zeros((K, M), np.int32)
    base_cell = np.full((K, M - 1), -1, np.int32)
    keys = []
    for k, ids in enumerate(sid):
        cyl_sections[k, :len(ids)] = ids
        cyl_sections[k, len(ids):] = ids[-1]
        for j in range(len(ids) - 1):
            base_cell[k, j] = len(keys)
            keys.append((k, j))
    MZ = max(len(cad.stacks[key].sections) for key in keys)
    BC = len(keys)
    zpoly = np.full((BC, MZ), -1, np.int32)
    zs = np.zeros((BC, MZ))
    zconst = np.full((BC, MZ), z1)
    zcell = np.full((BC, MZ - 1), -1, np.int32)
    for b_, key in enumerate(keys):
        st = cad.stacks[key]
        for u, sec in enumerate(st.sections):
            if sec.poly >= 0:
                zpoly[b_, u], zs[b_, u] = sec.poly, sec.s
            else:
                zconst[b_, u] = z0 if sec.poly == WALL_LO else z1
        zcell[b_, :len(st.sector_cell)] = st.sector_cell
    obs = cad.obstacles
    dx = max(max(len(o.B), len(o.C)) for o in obs)
    dy = max(max(len(o.B[0]), len(o.C[0])) for o in obs)
    oA = np.array([float(o.A) for o in obs])
    oB = np.stack([_coef_pad(o.B, dx, dy) for o in obs])
    oC = np.stack([_coef_pad(o.C, dx, dy) for o in obs])

    C = len(cad.cells)

    def zdesc(zsec):
        if zsec.poly >= 0:
            return zsec.poly, zsec.s, 0.0
        return -1, 0, (z0 if zsec.poly == WALL_LO else z1)

    cell_k = np.array([c.k for c in cad.cells], np.int32)
    cell_lo = np.array([sid[c.k][c.j] for c in cad.cells], np.int32)
    cell_hi = np.array([sid[c.k][c.j + 1] for c in cad.cells], np.int32)
    cz = [[zdesc(c.zlo), zdesc(c.zhi)] for c in cad.cells]
    cell_zpoly = np.array([[t[0] for t in r] for r in cz], np.int32)
    cell_zs = np.array([[t[1] for t in r] for r in cz], float)
    cell_zconst = np.array([[t[2] for t in r] for r in cz], float)
    kind = np.where(np.isfinite(dist), KIND_MID, KIND_UNREACHABLE).astype(np.int32)
    kind[g] = KIND_GOAL
    exit_dim = np.full(C, -1, np.int32)
    exit_side = np.full(C, -1, np.int32)
    target = np.full((C, 3), 0.5)
    scale = np.ones((C, 3, 2))
    window = np.zeros((C, 3, 2))
    window[:, :, 1] = 1
    window_on = np.zeros((C, 3, 2), bool)
    win_zpoly = np.full((C, 2), -1, np.int32)
    win_zs = np.zeros((C, 2))
    for c in cad.cells:
        f_id = exit_face[c.id]
        if f_id < 0:
            continue
        fc = cad.faces[f_id]
        edge = cad.edges[fc.edge]
        side = 1 if fc.left == c.id else 0
        e = fc.level
        i_lo, i_hi = c.runs[edge.id]
        m = fc.m
        pts = edge.points
        za = (pts[m] + pts[m + 1]) / 2
        t = np.zeros(3)
        t[2] = float((za - pts[i_lo]) / (pts[i_hi] - pts[i_lo]))
        window[c.id, 2] = (float((pts[m] - pts[i_lo]) / (pts[i_hi] - pts[i_lo])),
                           float((pts[m + 1] - pts[i_lo]) / (pts[i_hi] - pts[i_lo])))
        window_on[c.id, 2] = (m > i_lo, m + 1 < i_hi)
        for sd, idx in ((0, m), (1, m + 1)):
            if window_on[c.id, 2, sd]:
                win_zpoly[c.id, sd], win_zs[c.id, sd] = edge.labels[idx][0]
        cyl = base.cylinders[c.k]
        if e == 1:  # a face over a base section: the whole x-interval
            t[0] = (float(edge.sample[0]) - cyl.a) / (cyl.b - cyl.a)
            t[1] = side
        else:  # a piece of the plane x = crit: the base face may be a window in y
            t[0] = side
            fib = base.fibres[c.k + 1 if side == 1 else c.k]
            end = "right" if side == 1 else "left"
            rlo, rhi = getattr(cyl.sections[c.j], end), getattr(cyl.sections[c.j + 1], end)
            tp = fib.points
            q = edge.q
            den = tp[rhi] - tp[rlo]
            window[c.id, 1] = (float((tp[q] - tp[rlo]) / den), float((tp[q + 1] - tp[rlo]) / den))
            window_on[c.id, 1] = (q > rlo, q + 1 < rhi)
            t[1] = 0.5 * (window[c.id, 1, 0] + window[c.id, 1, 1])
        exit_dim[c.id], exit_side[c.id] = e, side
        target[c.id] = t
        for j in range(3):
            if j != e:
                scale[c.id, j] = (t[j], 1 - t[j])
    has_window = window_on.any(axis=(1, 2))
    nb = max([len(c.neighbors) for c in cad.cells] + [1])
    neighbors = np.full((C, nb), -1, np.int32)
    for c in cad.cells:
        for m_, (_, _, _, o) in enumerate(c.neighbors):
            neighbors[c.id, m_] = o

    # the goal cell: target and scales from the goal's relative coordinates (60 digits)
    gc = cad.cells[g]
    cyl = base.cylinders[gc.k]
    gx, gy = mpmath.mpf(goal[0]), mpmath.mpf(goal[1])
    b2 = []
    for sec in (cyl.sections[gc.j], cyl.sections[gc.j + 1]):
        if sec.poly == BOX_BOTTOM:
            b2.append(y0)
        elif sec.poly == BOX_TOP:
            b2.append(y1)
        else:
            b2.append(float(section_near(base._C[sec.poly], gx, sec.branch,
                                         mpmath.mpf(y0), mpmath.mpf(y1))))
    b3 = [float(cad._zval(gc.zlo, gx, gy)), float(cad._zval(gc.zhi, gx, gy))]
    lo = np.array([cyl.a, b2[0], b3[0]])
    hi = np.array([cyl.b, b2[1], b3[1]])
    hg = (goal - lo) / (hi - lo)
    target[g] = hg
    scale[g] = np.stack([hg, 1 - hg], axis=1)
    room = float(min(np.min(goal - lo), np.min(hi - goal)))
    r = 0.25 * room if goal_radius is None else float(goal_radius)

    tab = SectionTable(*(jnp.asarray(arrays[k], dt) for k, dt in (
        ("poly", jnp.int32), ("const", dtype), ("ab", dtype), ("cheb", dtype),
        ("guard", dtype), ("coeffs", dtype))))
    tab = pack_table(tab)
    j_ = lambda a, dt=dtype: jnp.asarray(a, dt)
    i_ = lambda a: jnp.asarray(a, jnp.int32)
    crit = np.array([fb.x for fb in base.fibres])
    info = CADInfo({"cad": cad, "n_cells": C, "goal_cell": g, "successor": succ.tolist(),
                    "exit_face": exit_face.tolist(), "max_fit_error": fit_err,
                    "build_seconds": time.perf_counter() - t0,
                    "windows": int(has_window.sum())})
    return CADField3(tab, j_(crit), i_(cyl_sections), i_(base_cell), i_(zpoly), j_(zs),
                     j_(zconst), i_(zcell), j_(oA), j_(oB), j_(oC), i_(cell_k), i_(cell_lo),
                     i_(cell_hi), i_(cell_zpoly), j_(cell_zs), j_(cell_zconst), i_(kind),
                     i_(exit_dim), i_(exit_side), j_(target), j_(scale), j_(window),
                     jnp.asarray(window_on), jnp.asarray(has_window), i_(win_zpoly),
                     j_(win_zs), i_(neighbors), i_(succ), j_(goal), j_(r), j_(alpha), j_(kappa),
                     j_([[x0, x1], [y0, y1], [z0, z1]]), info)
