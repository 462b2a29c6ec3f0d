"""Matplotlib figure of a CAD, its field and trajectories (host side)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot"]


def plot(cad, field=None, *, ax=None, trajectories=None, density=1.2, n_quiver=0,
         show_faces=True, cmap="tab20"):
    """Draw the free 2-cells of `cad` (coloured), the critical lines, the obstacles,
    the windows each cell exits through and, with a `field`, its streamlines; optional
    `trajectories (N, T, 2)`. Returns the matplotlib Axes."""
    import matplotlib.pyplot as plt
    import jax
    import jax.numpy as jnp

    import jaxfield as jf

    from ._sections import section_value

    if getattr(cad, "dim", 2) != 2:
        from ._errors import CADError
        raise CADError("jf.cad.plot draws 2-D decompositions; for 3-D see "
                       "experiments/cad3_example.py")

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 7))
    (x0, x1), (y0, y1) = cad.box
    colors = plt.get_cmap(cmap)
    if field is not None:
        tab = field.tab
        sec = jax.jit(jax.vmap(section_value, in_axes=(0, None, None)))
        for cell in cad.cells:
            cyl = cad.cylinders[cell.k]
            xs = np.linspace(cyl.a, cyl.b, 60)[1:-1]
            xj = jnp.asarray(xs, field.dtype)
            lo = np.asarray(sec(xj, field.cyl_sections[cell.k, cell.lo], tab))
            hi = np.asarray(sec(xj, field.cyl_sections[cell.k, cell.hi], tab))
            ax.fill_between(xs, lo, hi, color=colors(cell.id % 20), alpha=0.35, lw=0)
    # obstacles: the sign of the polynomials on a grid
    gx, gy = np.meshgrid(np.linspace(x0, x1, 500), np.linspace(y0, y1, 500))
    free = cad.is_free(np.stack([gx.ravel(), gy.ravel()], 1)).reshape(gx.shape)
    ax.contourf(gx, gy, ~free, levels=[0.5, 1.5], colors=["0.25"])
    for xc in cad.critical:
        ax.axvline(xc, color="0.5", lw=0.6, ls="--")
    if show_faces and field is not None:
        for c in range(field.n_cells):
            e = field.info["exit_face"][c]
            if e < 0:
                continue
            fc = cad.faces[e]
            ax.plot([fc.point[0]] * 2, fc.y, color="crimson" if bool(field.has_window[c])
                    else "k", lw=2.2, solid_capstyle="butt")
    if field is not None:
        nx = 160
        sx, sy = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, nx))
        v = np.asarray(jf.evaluate(field, np.stack([sx.ravel(), sy.ravel()], 1)))
        u = np.nan_to_num(v[:, 0]).reshape(sx.shape)
        w = np.nan_to_num(v[:, 1]).reshape(sx.shape)
        ax.streamplot(sx, sy, u, w, density=density, color="0.15", linewidth=0.6,
                      arrowsize=0.7)
        ax.plot(*np.asarray(field.goal), marker="*", ms=16, color="gold", mec="k")
    if trajectories is not None:
        for t in np.asarray(trajectories):
            ax.plot(t[:, 0], t[:, 1], color="tab:blue", lw=1.2)
            ax.plot(t[0, 0], t[0, 1], "o", color="tab:blue", ms=3)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    return ax
