"""`check_field`: the paper's conditions on a CAD field (2-D `CADField` or 3-D
`CADField3`), exact where the decomposition decides them, by sampling where the
field does (host side)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["check_field"]


def check_field(field, *, samples_per_face: int = 16, offset: float = 1e-3) -> dict:
    """Check a `CADField` or `CADField3`; returns a dict of named checks, each
    `{"ok", "how", ...}`, and `"ok"` (all of them).

    Exact (from the decomposition and the plan):

    * `plan`: following successors from every reachable cell reaches the goal cell
      without a cycle, and each exit face is shared with the successor;
    * `exit_points`: every exit's algebraic point lies strictly inside its face and
      in the interior of the window in the cell's relative coordinates. In 3-D the
      face is a sector of the stack over a base 1-cell: the point's relative
      coordinates and window bounds are recomputed from the 60-digit stack and fibre
      points (and must lie strictly inside), and the field's stored float target and
      window must equal them to 64 ulp with the target strictly inside the stored
      window and on the exit side (`target[e] = side`).

    By sampling (`samples_per_face` points per face, `offset` inside the cell; in 3-D
    a grid of about sqrt(samples_per_face)^2 points on every piece of a cell's
    boundary):

    * `inward`: 2-D: next to every curved (section) face and every non-exit vertical
      face, the field points into the cell (grad p . V > 0, resp. the x-component's
      sign). 3-D: next to every obstacle surface bounding a cell (its z-bounds, and
      the obstacle sectors of its lateral faces) grad p . V > 0; next to every box
      wall and every non-exit face (free sectors of the stacks over the base 1-cells
      on its lateral sides: planes x = c and surfaces over base sections y = r(x))
      V . n > 0 with n the inward normal;
    * `exit_window`: on the inner part of every exit window the field is the outward
      face field (to 1e-4);
    * `unit`: the field has norm 1 away from the goal.
    """
    from ._sections import section_value
    import jaxfield as jf

    if getattr(field, "dim", 2) == 3:
        return _check3(field, samples_per_face, offset)
    cad = field.info["cad"]
    succ, exits = field.info["successor"], field.info["exit_face"]
    g = field.info["goal_cell"]
    kind = np.asarray(field.kind)
    out = {"plan": _check_plan(field, cad, succ, exits, g, kind)}

    bad = []
    for c in range(field.n_cells):
        e = exits[c]
        if e < 0:
            continue
        fc = cad.faces[e]
        lo, hi = np.asarray(field.window[c, 1])
        t = float(field.target[c, 1])
        if not (fc.y[0] < fc.point[1] < fc.y[1] and lo < t < hi):
            bad.append(c)
    out["exit_points"] = {"ok": not bad, "how": "exact", "bad_cells": bad}

    sec = jax.jit(jax.vmap(section_value, in_axes=(0, 0, None)))
    cf = cad.coeff_arrays()
    P = np.polynomial.polynomial
    pts, cells, normal, kinds = [], [], [], []
    ts = (np.arange(samples_per_face) + 0.5) / samples_per_face
    for cell in cad.cells:
        c = cell.id
        if kind[c] < 0:
            continue
        cyl = cad.cylinders[cell.k]
        xs = cyl.a + ts * (cyl.b - cyl.a)
        for j, sgn in ((cell.lo, 1.0), (cell.hi, -1.0)):
            s = cyl.sections[j]
            if s.poly < 0:
                continue
            ys = np.asarray(sec(jnp.asarray(xs, field.dtype),
                                jnp.full(len(xs), int(field.cyl_sections[cell.k, j])), field.tab))
            q = np.stack([xs, ys + sgn * offset], 1)
            gx = P.polyval2d(q[:, 0], q[:, 1], P.polyder(cf[s.poly], axis=0))
            gy = P.polyval2d(q[:, 0], q[:, 1], P.polyder(cf[s.poly], axis=1))
            pts.append(q)
            cells += [c] * len(q)
            normal.append(np.stack([gx, gy], 1))
            kinds += ["section"] * len(q)
        e = exits[c]
        for side, xe, rng in ((0, cyl.a, cell.left), (1, cyl.b, cell.right)):
            fb = cad.fibres[cell.k + side]
            for m in range(rng[0], rng[1]):
                is_exit = e >= 0 and cad.faces[e].fibre == cell.k + side and cad.faces[e].index == m
                if is_exit:
                    continue
                t0, t1 = float(fb.points[m]), float(fb.points[m + 1])
                ys = t0 + (0.05 + 0.9 * ts) * (t1 - t0)
                q = np.stack([np.full_like(ys, xe + (offset if side == 0 else -offset)), ys], 1)
                pts.append(q)
                cells += [c] * len(q)
                normal.append(np.tile([1.0 if side == 0 else -1.0, 0.0], (len(q), 1)))
                kinds += ["vertical"] * len(q)
    pts, normal = np.concatenate(pts), np.concatenate(normal)
    v = np.asarray(jf.evaluate(field, pts, cells=np.asarray(cells)))
    dot = np.sum(v * normal, axis=1)
    # a vertical face's samples near its ends may lie where the field turns toward a
    # neighbouring face's region: only the sign of the normal component is required
    viol = ~(dot > 0)
    out["inward"] = {"ok": not viol.any(), "how": "sampled", "samples": int(len(dot)),
                     "violations": int(viol.sum()),
                     "where": pts[viol][:10].tolist()}

    q, cw, want = [], [], []
    for c in range(field.n_cells):
        e = exits[c]
        if e < 0:
            continue
        fc = cad.faces[e]
        out_dir = 1.0 if fc.left == c else -1.0
        mid, half = 0.5 * (fc.y[0] + fc.y[1]), 0.5 * (fc.y[1] - fc.y[0])
        # d_n = 0 within (1 - alpha) of the way from p_a (the midpoint) to the ends
        ys = mid + half * 0.9 * (1 - float(field.alpha)) * (2 * ts - 1)
        q.append(np.stack([np.full_like(ys, fc.point[0]), ys], 1))
        cw += [c] * len(ys)
        want.append(np.tile([out_dir, 0.0], (len(ys), 1)))
    q, want = np.concatenate(q), np.concatenate(want)
    v = np.asarray(jf.evaluate(field, q, cells=np.asarray(cw)))
    err = np.abs(v - want).max(axis=1)
    out["exit_window"] = {"ok": bool((err < 1e-4).all()), "how": "sampled",
                          "samples": int(len(err)), "max_error": float(err.max())}

    out["unit"] = _check_unit(field, cad, kind)
    out["ok"] = all(d["ok"] for d in out.values() if isinstance(d, dict))
    return out


# ------------------------------------------------------- shared (2-D, 3-D) ---

def _check_plan(field, cad, succ, exits, g, kind) -> dict:
    """Successor chains from every reachable cell reach the goal cell without a
    cycle, each step through its exit face, shared with the successor (exact)."""
    bad = []
    for c in range(field.n_cells):
        if kind[c] < 0 or c == g:
            continue
        seen, k = set(), c
        while k != g and k not in seen and k >= 0:
            seen.add(k)
            if exits[k] < 0 or succ[k] < 0:
                bad.append(k)
                break
            fc = cad.faces[exits[k]]
            if {fc.left, fc.right} != {k, succ[k]}:
                bad.append(k)
                break
            k = int(succ[k])
        if k != g:
            bad.append(c)
    return {"ok": not bad, "how": "exact", "bad_cells": sorted(set(bad))}


def _check_unit(field, cad, kind, n: int = 4096) -> dict:
    """Norm 1 at uniform free points of reachable cells away from the goal ball."""
    import jaxfield as jf

    rng = np.random.default_rng(0)
    b = np.asarray(cad.box, float)
    p = rng.uniform(b[:, 0], b[:, 1], (n, b.shape[0]))
    p = p[cad.is_free(p)]
    p = p[np.linalg.norm(p - np.asarray(field.goal), axis=1) > float(field.goal_radius)]
    v = np.asarray(jf.evaluate(field, p))
    nrm = np.linalg.norm(v, axis=1)
    reach = kind[np.asarray(jf.locate(field, p))] >= 0
    return {"ok": bool(np.all(np.abs(nrm[reach] - 1) < 1e-4)), "how": f"sampled ({n} points)",
            "samples": int(reach.sum())}


# -------------------------------------------------------------------- 3-D ---

_CHUNK = 2048  # fixed batch: one compilation per field shape


def _chunked(fn, *arrays):
    """`fn(*chunk)` over fixed-size chunks (the last padded with its first row)."""
    n = arrays[0].shape[0]
    outs = []
    for s in range(0, n, _CHUNK):
        part = [a[s:s + _CHUNK] for a in arrays]
        m = part[0].shape[0]
        if m < _CHUNK:
            part = [np.concatenate([a, np.repeat(a[:1], _CHUNK - m, axis=0)]) for a in part]
        res = fn(*part)
        outs.append(jax.tree_util.tree_map(lambda r: np.asarray(r)[:m], res))
    return jax.tree_util.tree_map(lambda *r: np.concatenate(r), *outs)


def _lift_fn():
    from ._field3 import bounds3

    def one(f, c, h1, sx, h2, sy, off):
        """Point at relative (h1, h2) of cell c shifted by `sign * min(off, w / 100)` in
        x and y (h = 0 / 1 give the bounds exactly); the cell's bounds there."""
        k = f.cell_k[c]
        a, b = f.crit[k], f.crit[k + 1]
        w1 = b - a
        x = jnp.where(h1 == 0, a, jnp.where(h1 == 1, b, a + h1 * w1))
        x = x + sx * jnp.minimum(off, 0.01 * w1)
        zero = jnp.zeros_like(x)
        lo, hi, _, _ = bounds3(f, jnp.stack([x, zero, zero]), c)
        w2 = hi[1] - lo[1]
        y = jnp.where(h2 == 0, lo[1], jnp.where(h2 == 1, hi[1], lo[1] + h2 * w2))
        y = y + sy * jnp.minimum(off, 0.01 * w2)
        lo, hi, dlo, dhi = bounds3(f, jnp.stack([x, y, zero]), c)
        return x, y, dlo[1, 0], dhi[1, 0]

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0, None)))


_LIFT = None


def _obstacle_np(cad):
    """Float coefficient matrices (A, B, C) of every obstacle A z^2 + B z + C."""
    out = []
    for o in cad.obstacles:
        out.append((float(o.A), np.array([[float(v) for v in r] for r in o.B]),
                    np.array([[float(v) for v in r] for r in o.C]), o.deg))
    return out


def _zroot_np(obs, box_z, poly, s, x, y):
    """z of a z-bound / stack label `(poly, s)` at points (x, y) (float64, the
    discriminant clamped at 0 as in the field; walls: the box's z-bounds)."""
    from ._decompose3 import WALL_HI, WALL_LO

    if poly == WALL_LO:
        return np.full_like(x, box_z[0])
    if poly == WALL_HI:
        return np.full_like(x, box_z[1])
    A, Bm, Cm, deg = obs[poly]
    P = np.polynomial.polynomial
    B, C = P.polyval2d(x, y, Bm), P.polyval2d(x, y, Cm)
    if deg == 1:
        return -C / B
    D = np.maximum(B * B - 4 * A * C, 0.0)
    return (-B + s * np.sqrt(D)) / (2 * A)


def _grad_np(coeffs, q):
    """grad p at points q `(N, 3)` for coefficients `(Dx, Dy, Dz)`."""
    P = np.polynomial.polynomial
    return np.stack([P.polyval3d(q[:, 0], q[:, 1], q[:, 2], P.polyder(coeffs, axis=a))
                     for a in range(3)], 1)


def _check3(field, samples_per_face: int, offset: float) -> dict:
    import jaxfield as jf
    from ._decompose import BOX_BOTTOM, BOX_TOP

    global _LIFT
    if _LIFT is None:
        _LIFT = _lift_fn()
    cad = field.info["cad"]
    base = cad.base
    succ = np.asarray(field.successor)
    exits = field.info["exit_face"]
    g = field.info["goal_cell"]
    kind = np.asarray(field.kind)
    out = {"plan": _check_plan(field, cad, succ, exits, g, kind)}
    out["exit_points"] = _exit_points3(field, cad, exits)

    n1 = max(2, int(round(np.sqrt(samples_per_face))))
    ts = (np.arange(n1) + 0.5) / n1
    us = 0.05 + 0.9 * ts  # inner 90% of a piece
    obs = _obstacle_np(cad)
    coeffs = cad.coeff_arrays()
    zb = cad.box[2]
    edge_of = {(e.kind, e.k, e.q): e for e in cad.edges}
    K = len(base.cylinders)
    alpha = float(field.alpha)

    def lift(c, h1, sx, h2, sy):
        n = len(h1)
        r = _chunked(lambda *a: _LIFT(field, *a, offset), np.full(n, c, np.int32),
                     *(np.asarray(v, field.dtype) for v in (h1, sx, h2, sy)))
        return tuple(np.asarray(v, float) for v in r)

    def zbound(zs, x, y):
        return _zroot_np(obs, zb, zs.poly, zs.s, x, y)

    # ---- inward: (point, cell, normal, kind) on every piece of every cell's boundary
    pts, cells, normals, kinds = [], [], [], []

    def add(q, c, nrm, what):
        pts.append(q)
        cells.extend([c] * len(q))
        normals.append(nrm)
        kinds.extend([what] * len(q))

    def lateral(cell, edge, x, y, n_lat, fc_exit):
        """Samples over every sector of the cell's run over `edge`, at (x, y) next to
        the lateral side; `n_lat (N, 3)` the side's inward normal."""
        i_lo, i_hi = cell.runs[edge.id]
        z_lo, z_hi = zbound(cell.zlo, x, y), zbound(cell.zhi, x, y)
        for m in range(i_lo, i_hi):
            if fc_exit is not None and fc_exit.edge == edge.id and fc_exit.m == m:
                continue
            lo = z_lo if m == i_lo else _zroot_np(obs, zb, *edge.labels[m][0], x, y)
            hi = z_hi if m + 1 == i_hi else _zroot_np(obs, zb, *edge.labels[m + 1][0], x, y)
            # every in-face sample row x every z in the sector's inner part
            zz = lo[:, None] + us[None, :] * (hi - lo)[:, None]
            q = np.stack([np.repeat(x, n1), np.repeat(y, n1), zz.reshape(-1)], 1)
            if edge.free[m]:
                add(q, cell.id, np.repeat(n_lat, n1, axis=0), "face")
            else:  # an obstacle surface on the side (e.g. a cylinder along z)
                vals = cad.poly_values(q)
                i = np.argmin(vals, axis=1)
                grads = np.stack([_grad_np(coeffs[p], q[n:n + 1])[0] for n, p in enumerate(i)])
                add(q, cell.id, grads, "obstacle")

    for cell in cad.cells:
        c = cell.id
        if kind[c] < 0:
            continue
        cyl = base.cylinders[cell.k]
        e = exits[c]
        fc_exit = cad.faces[e] if e >= 0 else None
        # z-bounds: obstacle surfaces (grad p) or the box's z-walls (+-e_z)
        H1, H2 = (a.reshape(-1) for a in np.meshgrid(us, us, indexing="ij"))
        x, y, _, _ = lift(c, H1, 0 * H1, H2, 0 * H2)
        for zs, sgn in ((cell.zlo, 1.0), (cell.zhi, -1.0)):
            zv = zbound(zs, x, y)
            w3 = zbound(cell.zhi, x, y) - zbound(cell.zlo, x, y)
            q = np.stack([x, y, zv + sgn * np.minimum(offset, 0.01 * w3)], 1)
            if zs.poly >= 0:
                add(q, c, _grad_np(coeffs[zs.poly], q), "obstacle")
            else:
                add(q, c, np.tile([0.0, 0.0, sgn], (len(q), 1)), "wall")
        # level 2: surfaces over the base sections y = r(x) (or the y-walls)
        for jj, h2, sgn in ((cell.j, 0.0, 1.0), (cell.j + 1, 1.0, -1.0)):
            x, y, dl, du = lift(c, us, 0 * us, np.full(n1, h2), np.full(n1, sgn))
            sec = cyl.sections[jj]
            if sec.poly in (BOX_BOTTOM, BOX_TOP):  # a y-wall: the whole cell height
                zl, zh = zbound(cell.zlo, x, y), zbound(cell.zhi, x, y)
                zz = (zl[:, None] + us[None, :] * (zh - zl)[:, None]).reshape(-1)
                q = np.stack([np.repeat(x, n1), np.repeat(y, n1), zz], 1)
                add(q, c, np.tile([0.0, sgn, 0.0], (len(q), 1)), "wall")
                continue
            slope = dl if sgn > 0 else du
            n_lat = sgn * np.stack([-slope, np.ones_like(slope), np.zeros_like(slope)], 1)
            lateral(cell, edge_of[("sec", cell.k, jj)], x, y, n_lat, fc_exit)
        # level 1: planes x = a, x = b (the box's x-walls at the ends)
        for side, sgn in ((0, 1.0), (1, -1.0)):
            kf = cell.k + side
            end = "left" if side == 0 else "right"
            rlo, rhi = getattr(cyl.sections[cell.j], end), getattr(cyl.sections[cell.j + 1], end)
            if kf in (0, K):
                x, y, _, _ = lift(c, np.full(n1, float(side)), np.full(n1, sgn), us, 0 * us)
                zl, zh = zbound(cell.zlo, x, y), zbound(cell.zhi, x, y)
                zz = (zl[:, None] + us[None, :] * (zh - zl)[:, None]).reshape(-1)
                q = np.stack([np.repeat(x, n1), np.repeat(y, n1), zz], 1)
                add(q, c, np.tile([sgn, 0.0, 0.0], (len(q), 1)), "wall")
                continue
            tp = base.fibres[kf].points
            den = tp[rhi] - tp[rlo]
            for qq in range(rlo, rhi):
                t0, t1 = float((tp[qq] - tp[rlo]) / den), float((tp[qq + 1] - tp[rlo]) / den)
                x, y, _, _ = lift(c, np.full(n1, float(side)), np.full(n1, sgn),
                                  t0 + us * (t1 - t0), 0 * us)
                n_lat = np.tile([sgn, 0.0, 0.0], (n1, 1))
                lateral(cell, edge_of[("fib", kf, qq)], x, y, n_lat, fc_exit)

    n_in = sum(len(p) for p in pts)

    # ---- exit_window: the inner part of every exit window, on the face
    wq, wc, want = [], [], []
    inner = 0.9 * (1 - alpha) * (2 * ts - 1)  # relative to the window's half-width
    for cell in cad.cells:
        c = cell.id
        e = exits[c]
        if e < 0 or kind[c] < 0:
            continue
        fc = cad.faces[e]
        edge = cad.edges[fc.edge]
        sd = 1 if fc.left == c else 0
        cyl = base.cylinders[cell.k]
        if fc.level == 1:  # over a base section: the whole x-interval, y = r(x)
            x, y, _, _ = lift(c, us, 0 * us, np.full(n1, float(sd)), 0 * us)
        else:  # the plane x = a / b: a y-window between the fibre's points
            end = "right" if sd == 1 else "left"
            rlo, rhi = getattr(cyl.sections[cell.j], end), getattr(cyl.sections[cell.j + 1], end)
            tp = base.fibres[cell.k + sd].points
            den = tp[rhi] - tp[rlo]
            t0 = float((tp[edge.q] - tp[rlo]) / den)
            t1 = float((tp[edge.q + 1] - tp[rlo]) / den)
            x, y, _, _ = lift(c, np.full(n1, float(sd)), 0 * us,
                              0.5 * (t0 + t1) + 0.5 * (t1 - t0) * inner, 0 * us)
        i_lo, i_hi = cell.runs[edge.id]
        m = fc.m
        zlo = zbound(cell.zlo, x, y) if m == i_lo else _zroot_np(obs, zb, *edge.labels[m][0], x, y)
        zhi = (zbound(cell.zhi, x, y) if m + 1 == i_hi
               else _zroot_np(obs, zb, *edge.labels[m + 1][0], x, y))
        zz = (0.5 * (zlo + zhi))[:, None] + 0.5 * (zhi - zlo)[:, None] * inner[None, :]
        wq.append(np.stack([np.repeat(x, n1), np.repeat(y, n1), zz.reshape(-1)], 1))
        wc += [c] * (n1 * n1)
        d = np.zeros(3)
        d[fc.level] = 1.0 if sd == 1 else -1.0
        want.append(np.tile(d, (n1 * n1, 1)))

    allq = np.concatenate(pts + wq)
    allc = np.asarray(cells + wc, np.int32)
    v = _chunked(lambda p, cc: jf.evaluate(field, p, cells=cc), allq.astype(field.dtype), allc)
    v = np.asarray(v, float)
    vin, vw = v[:n_in], v[n_in:]
    P, N = allq[:n_in], np.concatenate(normals)
    dot = np.sum(vin * N, axis=1)
    viol = ~(dot > 0)
    kinds = np.asarray(kinds)
    out["inward"] = {"ok": not viol.any(),
                     "how": f"sampled ({n1}x{n1} points per boundary piece, {offset:g} inside)",
                     "samples": int(len(dot)), "violations": int(viol.sum()),
                     "by_kind": {k: int((kinds == k).sum()) for k in ("obstacle", "face", "wall")},
                     "where": P[viol][:10].tolist(),
                     "cells": sorted(set(np.asarray(cells)[viol].tolist()))}
    want = np.concatenate(want) if want else np.zeros((0, 3))
    err = np.abs(vw - want).max(axis=1) if len(vw) else np.zeros(0)
    out["exit_window"] = {"ok": bool(np.all(err < 1e-4)),
                          "how": f"sampled ({n1}x{n1} points per window, on the face)",
                          "samples": int(len(err)),
                          "max_error": float(err.max()) if len(err) else 0.0,
                          "bad_cells": sorted(set(np.asarray(wc)[err >= 1e-4].tolist()))}
    out["unit"] = _check_unit(field, cad, kind)
    out["ok"] = all(d["ok"] for d in out.values() if isinstance(d, dict))
    return out


def _exit_points3(field, cad, exits) -> dict:
    """The exit's algebraic point in its face and window (60 digits), and the stored
    float target / window equal to those values (64 ulp), target strictly inside."""
    base = cad.base
    tgt = np.asarray(field.target, float)
    win = np.asarray(field.window, float)
    e_dim, e_side = np.asarray(field.exit_dim), np.asarray(field.exit_side)
    tol = 64 * float(jnp.finfo(field.dtype).eps)
    bad = []
    for cell in cad.cells:
        c = cell.id
        fid = exits[c]
        if fid < 0:
            continue
        fc = cad.faces[fid]
        edge = cad.edges[fc.edge]
        sd = 1 if fc.left == c else 0
        ok = c in (fc.left, fc.right) and edge.id in cell.runs and edge.free[fc.m]
        if ok:
            i_lo, i_hi = cell.runs[edge.id]
            m, pz = fc.m, edge.points
            za = fc.mp_point[2]
            den = pz[i_hi] - pz[i_lo]
            t = [None, None, (za - pz[i_lo]) / den]
            w = {2: ((pz[m] - pz[i_lo]) / den, (pz[m + 1] - pz[i_lo]) / den)}
            ok = i_lo <= m and m + 1 <= i_hi and pz[m] < za < pz[m + 1]
            cyl = base.cylinders[cell.k]
            a, b = base._xs[cell.k][1], base._xs[cell.k + 1][1]
            ex, ey = fc.mp_point[0], fc.mp_point[1]
            if fc.level == 1:  # over a base section: x inside the interval
                t[0] = (ex - a) / (b - a)
                t[1] = sd
                w[0] = (0, 1)
                ok = ok and a < ex < b and edge.kind == "sec"
            else:  # on x = a / b: y inside the fibre segment, inside the window
                t[0] = sd
                end = "right" if sd == 1 else "left"
                rlo = getattr(cyl.sections[cell.j], end)
                rhi = getattr(cyl.sections[cell.j + 1], end)
                tp = base.fibres[cell.k + sd].points
                q = edge.q
                dn = tp[rhi] - tp[rlo]
                t[1] = (ey - tp[rlo]) / dn
                w[1] = ((tp[q] - tp[rlo]) / dn, (tp[q + 1] - tp[rlo]) / dn)
                ok = (ok and edge.kind == "fib" and ex == (b if sd == 1 else a)
                      and rlo <= q < q + 1 <= rhi and tp[q] < ey < tp[q + 1])
            for j, (lo, hi) in w.items():
                ok = ok and lo < t[j] < hi  # exact: strictly inside the window
                ok = ok and abs(float(tgt[c, j]) - float(t[j])) <= tol
                ok = ok and win[c, j, 0] < tgt[c, j] < win[c, j, 1]
                if j > fc.level:
                    ok = ok and (abs(win[c, j, 0] - float(lo)) <= tol
                                 and abs(win[c, j, 1] - float(hi)) <= tol)
            ok = (ok and int(e_dim[c]) == fc.level and int(e_side[c]) == sd
                  and tgt[c, fc.level] == sd)
        if not ok:
            bad.append(c)
    return {"ok": not bad, "how": "exact (60-digit face points; stored float targets "
            "and windows to 64 ulp)", "bad_cells": bad}
