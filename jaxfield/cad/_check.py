"""`check_field`: the paper's conditions on a CAD field, exact where the
decomposition decides them, by sampling where the field does (host side)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["check_field"]


def check_field(field, *, samples_per_face: int = 16, offset: float = 1e-3) -> dict:
    """Check a `CADField`; returns a dict of named checks, each `{"ok", "how", ...}`.

    Exact (from the decomposition and the plan):

    * `plan`: following successors from every reachable cell reaches the goal cell
      without a cycle, and each exit face is shared with the successor;
    * `exit_points`: every exit's algebraic point lies strictly inside its 1-cell and
      in the interior of the window in the cell's relative coordinates.

    By sampling (`samples_per_face` points per face, `offset` inside the cell):

    * `inward`: next to every curved (section) face and every non-exit vertical face,
      the field points into the cell (grad p . V > 0, resp. the x-component's sign);
    * `exit_window`: on the inner part of every exit window the field is the outward
      face field (to 1e-4);
    * `unit`: the field has norm 1 away from the goal.
    """
    from ._sections import section_value
    import jaxfield as jf

    if getattr(field, "dim", 2) != 2:
        from ._errors import CADError
        raise CADError("check_field implements the 2-D checks only; for a 3-D CADField3 "
                       "see tests/test_cad3.py (sampled checks) and docs/cad.md")
    cad = field.info["cad"]
    succ, exits = field.info["successor"], field.info["exit_face"]
    g = field.info["goal_cell"]
    kind = np.asarray(field.kind)
    out = {}
    bad = []
    for c in range(field.n_cells):
        if kind[c] < 0 or c == g:
            continue
        seen, k = set(), c
        while k != g and k not in seen and k >= 0:
            seen.add(k)
            fc = cad.faces[exits[k]]
            if {fc.left, fc.right} != {k, succ[k]}:
                bad.append(k)
                break
            k = succ[k]
        if k != g:
            bad.append(c)
    out["plan"] = {"ok": not bad, "how": "exact", "bad_cells": sorted(set(bad))}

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

    rng = np.random.default_rng(0)
    (x0, x1), (y0, y1) = cad.box
    p = rng.uniform([x0, y0], [x1, y1], (4096, 2))
    p = p[cad.is_free(p)]
    p = p[np.linalg.norm(p - np.asarray(field.goal), axis=1) > float(field.goal_radius)]
    v = np.asarray(jf.evaluate(field, p))
    n = np.linalg.norm(v, axis=1)
    reach = kind[np.asarray(jf.locate(field, p))] >= 0
    out["unit"] = {"ok": bool(np.all(np.abs(n[reach] - 1) < 1e-4)), "how": "sampled",
                   "samples": int(reach.sum())}
    out["ok"] = all(d["ok"] for d in out.values() if isinstance(d, dict))
    return out
