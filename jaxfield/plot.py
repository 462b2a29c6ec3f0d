"""matplotlib figures of fields, cells, obstacles and trajectories (2-D, host side).

Every `plot_*` function draws on a matplotlib `Axes` you pass in and returns the
artist it made; [`figure`][jaxfield.plot.figure] builds the two-panel figure of
the paper's figure 6 (left: cells, plan and trajectories; right: the field's
streamlines) on a `matplotlib.figure.Figure` with an Agg canvas, so it never
touches pyplot's global state and works without a display.

```python
import jaxfield as jf
from jaxfield.plot import figure, save_figure

env = jf.example_environment("office")
field = jf.build_field(env)
r = jf.rollout(field, env.starts, dt=0.02, steps=2000)
save_figure(figure(field, r, title="office"), "field.png")
```

Nothing here is jitted; the field is sampled once with `jaxfield.evaluate` on a
grid (200 x 120 for a 20 x 12 map by default).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "plot_cells",
    "plot_obstacles",
    "plot_grid",
    "plot_field",
    "plot_trajectories",
    "plot_goal",
    "figure",
    "save_figure",
    "plot_slice",
    "plot_projection",
    "plot_boxes_3d",
    "plot_trajectories_3d",
    "figure_nd",
    "compare_figure",
]

# one palette for every panel
CELL_FACE = "#e3ecf7"
CELL_EDGE = "#8497b0"
GOAL_CELL_FACE = "#fbe3a0"
UNREACHABLE_FACE = "#d0d0d0"
EXIT_FACE = "#e07b24"
OBSTACLE = "#33363b"
STREAM = "#1d4e89"
REACHED = "#2a7fbf"
FAILED = "#d62728"
GOAL = "#ffd21f"


def _parts(field_or_complex: Any, plan: Any = None):
    """(complex, plan, environment, goal) of a Field or a CellComplex."""
    info = getattr(field_or_complex, "info", None)
    if info is not None:  # a Field
        cx = info.complex
        plan = info.plan if plan is None else plan
        env = info.environment
        goal = np.asarray(field_or_complex.goal)
    else:
        cx, env = field_or_complex, None
        goal = None if plan is None else np.asarray(plan.goal)
    if cx is None:
        raise ValueError("this field carries no cell complex to plot (was it packed by hand?)")
    if cx.dim != 2:
        raise ValueError(f"plots are 2-D only, this complex is {cx.dim}-D")
    return cx, plan, env, goal


def _bounds(field_or_env: Any) -> np.ndarray:
    b = getattr(field_or_env, "bounds", None)
    if b is None:
        info = getattr(field_or_env, "info", None)
        b = None if info is None else info.bounds
        if b is None and info is not None and info.complex is not None:
            b = info.complex.bounds
    return np.asarray(b, dtype=np.float64)


def _free_geometry(obj: Any):
    """The free space (shapely) of an Environment, a Field or a shapely geometry."""
    import shapely

    if hasattr(obj, "geom_type"):
        return obj
    if hasattr(obj, "free"):
        return obj.free
    info = getattr(obj, "info", None)
    if info is not None:
        if info.environment is not None:
            return info.environment.free
        if info.complex is not None:  # no map stored: the union of the cells
            return shapely.union_all(info.complex.polygons())
    raise ValueError(f"cannot find a free space in {type(obj).__name__}")


def _polygon_path(polys):
    """One matplotlib Path for shapely polygons (exteriors and holes, even-odd fill)."""
    from matplotlib.path import Path

    verts, codes = [], []
    for poly in polys:
        for ring in (poly.exterior, *poly.interiors):
            xy = np.asarray(ring.coords)[:, :2]
            if len(xy) < 3:
                continue
            verts.append(xy)
            c = np.full(len(xy), Path.LINETO, dtype=Path.code_type)
            c[0], c[-1] = Path.MOVETO, Path.CLOSEPOLY
            codes.append(c)
    if not verts:
        return Path(np.zeros((1, 2)), [Path.MOVETO])
    return Path(np.concatenate(verts), np.concatenate(codes))


def _limits(ax, bounds, pad=0.02):
    lo, hi = bounds
    m = pad * float(np.max(hi - lo))
    ax.set_xlim(lo[0] - m, hi[0] + m)
    ax.set_ylim(lo[1] - m, hi[1] + m)
    ax.set_aspect("equal")


def plot_obstacles(ax, env, *, color: str = OBSTACLE, bounds=None, alpha: float = 1.0):
    """Fill everything of the bounding box that is not free space (walls, obstacles) dark.

    `env`: an `Environment`, a `Field` (its environment, else the union of its cells)
    or a shapely (Multi)Polygon. `alpha` < 1 lets an underlay (`plot_grid`) show
    through. Returns the `PathPatch`.
    """
    import shapely
    from matplotlib.patches import PathPatch

    free = _free_geometry(env)
    if bounds is None:
        xmin, ymin, xmax, ymax = free.bounds
    else:
        (xmin, ymin), (xmax, ymax) = np.asarray(bounds, dtype=np.float64)
    m = 0.02 * max(xmax - xmin, ymax - ymin)
    solid = shapely.box(xmin - m, ymin - m, xmax + m, ymax + m).difference(free)
    polys = [g for g in getattr(solid, "geoms", [solid]) if g.geom_type == "Polygon"]
    patch = PathPatch(
        _polygon_path(polys), facecolor=color, edgecolor=color, linewidth=0.6, zorder=3,
        alpha=alpha,
    )
    ax.add_patch(patch)
    _limits(ax, np.array([[xmin, ymin], [xmax, ymax]]), pad=0.0)
    return patch


def _occupancy_grid(obj: Any):
    """The `OccupancyGrid` of a grid, an Environment or a Field, or None."""
    if hasattr(obj, "free_space") and hasattr(obj, "values"):
        return obj
    env = obj
    info = getattr(obj, "info", None)
    if info is not None:
        env = info.environment
    return getattr(env, "grid", None)


def plot_grid(
    ax,
    obj,
    *,
    free_color: str = "#ffffff",
    occupied_color: str = "#1b1d20",
    unknown_color: str = "#9aa7b8",
    zorder: float = 0.0,
    alpha: float = 1.0,
):
    """Draw an occupancy grid as an image in world coordinates (an underlay).

    `obj`: an [`OccupancyGrid`][jaxfield.OccupancyGrid], or an `Environment` /
    `Field` built from one (`Environment.from_occupancy`, a `.yaml` / `.map` file;
    a saved field keeps its grid). Free cells are `free_color`, occupied cells
    `occupied_color`, unknown cells `unknown_color`, and cells between (ROS `scale`
    mode values 1..99) are mixed from the free and occupied colours. The image is
    placed by the grid's resolution and origin, rotated by its yaw. Returns the
    `AxesImage`; raises `ValueError` if `obj` carries no grid.
    """
    from matplotlib.colors import to_rgb
    from matplotlib.transforms import Affine2D

    grid = _occupancy_grid(obj)
    if grid is None:
        raise ValueError(f"{type(obj).__name__} carries no occupancy grid to draw")
    vals = np.asarray(grid.values, dtype=np.float64)
    t = np.clip(vals / 100.0, 0.0, 1.0)[..., None]
    rgb = (1.0 - t) * np.asarray(to_rgb(free_color)) + t * np.asarray(to_rgb(occupied_color))
    rgb[vals < 0] = to_rgb(unknown_color)
    # a cell that is not free stays dark even if its value rounds to 0 (scale mode)
    rgb[(vals == 0) & ~np.asarray(grid.free)] = to_rgb(unknown_color)
    h, w = grid.shape
    x0, y0, yaw = grid.origin
    r = grid.resolution
    im = ax.imshow(rgb, extent=(0.0, w * r, 0.0, h * r), origin="upper",
                   interpolation="nearest", zorder=zorder, alpha=alpha)
    im.set_transform(Affine2D().rotate(yaw).translate(x0, y0) + ax.transData)
    (lo, hi) = grid.extent
    ax.update_datalim([lo, hi])
    return im


def plot_cells(
    ax,
    field_or_complex,
    plan=None,
    *,
    fill: bool = True,
    edge_color: str = CELL_EDGE,
    exit_color: str = EXIT_FACE,
    linewidth: float = 0.5,
):
    """Draw the cells lightly filled with thin edges, the plan's exit faces highlighted
    and the goal cell tinted (unreachable cells grey).

    `field_or_complex`: a `Field` (its complex and plan) or a `CellComplex` (then pass
    `plan` to see exit faces and the goal cell). Returns the cells' `PolyCollection`.
    """
    from matplotlib.collections import LineCollection, PolyCollection

    cx, plan, _, _ = _parts(field_or_complex, plan)
    faces = np.array([CELL_FACE] * cx.n_cells, dtype=object)
    if plan is not None:
        faces[~np.asarray(plan.reachable, dtype=bool)] = UNREACHABLE_FACE
        faces[int(plan.goal_cell)] = GOAL_CELL_FACE
    cells = PolyCollection(
        [np.asarray(v) for v in cx.vertices],
        facecolors=list(faces) if fill else "none",
        edgecolors=edge_color,
        linewidths=linewidth,
        zorder=1,
    )
    ax.add_collection(cells)
    if plan is not None:
        segs = [
            cx.face_vertices[c][int(plan.exit_face[c])]
            for c in range(cx.n_cells)
            if plan.exit_face[c] >= 0
        ]
        if segs:
            ax.add_collection(
                LineCollection(segs, colors=exit_color, linewidths=2.4 * linewidth + 0.2, zorder=2)
            )
    _limits(ax, cx.bounds)
    return cells


def _grid(bounds, resolution: int):
    lo, hi = bounds
    span = hi - lo
    n = np.maximum(2, np.round(resolution * span / np.max(span)).astype(int))
    # sample a hair inside the box: points exactly on the outer wall are outside
    eps = 1e-6 * span
    xs = np.linspace(lo[0] + eps[0], hi[0] - eps[0], n[0])
    ys = np.linspace(lo[1] + eps[1], hi[1] - eps[1], n[1])
    return xs, ys


def plot_field(
    ax,
    field,
    density: float = 1.6,
    *,
    kind: str = "stream",
    resolution: int = 200,
    color: str = STREAM,
    linewidth: float = 0.6,
):
    """Streamlines (`kind="stream"`, `ax.streamplot`) or arrows (`kind="quiver"`) of the field.

    The field is evaluated once with `jaxfield.evaluate` on a grid with `resolution`
    points along the longer side of the bounds; NaN rows (outside the free space,
    unreachable cells) are masked, so no streamline enters an obstacle. Returns the
    `StreamplotSet` or `Quiver`.
    """
    from ._field.evaluate import evaluate

    if kind not in ("stream", "quiver"):
        raise ValueError(f"kind must be 'stream' or 'quiver', got {kind!r}")
    if field.dim != 2:
        raise ValueError(f"plots are 2-D only, this field is {field.dim}-D")
    bounds = _bounds(field)
    xs, ys = _grid(bounds, resolution)
    if kind == "quiver":  # ~40 arrows along the long side stay readable
        step = max(1, len(xs) // 40) if len(xs) >= len(ys) else max(1, len(ys) // 40)
        xs, ys = xs[step // 2 :: step], ys[step // 2 :: step]
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx, gy], axis=-1)
    v = np.asarray(evaluate(field, pts), dtype=np.float64)
    bad = ~np.all(np.isfinite(v), axis=-1)
    u = np.ma.masked_array(v[..., 0], mask=bad)
    w = np.ma.masked_array(v[..., 1], mask=bad)
    if kind == "quiver":
        out = ax.quiver(gx, gy, u, w, color=color, angles="xy", pivot="mid", width=0.0025, zorder=2)
    else:
        out = ax.streamplot(
            xs,
            ys,
            u.filled(np.nan),
            w.filled(np.nan),
            density=density,
            color=color,
            linewidth=linewidth,
            arrowsize=0.7,
            zorder=2,
        )
    _limits(ax, bounds)
    return out


def plot_trajectories(
    ax,
    rollout,
    *,
    reached=None,
    max_trajectories: int | None = None,
    color: str = REACHED,
    failed_color: str = FAILED,
    linewidth: float = 0.7,
    alpha: float = 0.75,
    starts: bool = True,
):
    """Draw trajectories: reached ones in `color`, the others in `failed_color`.

    `rollout`: a `Rollout`, or an `(N, T, 2)` positions array (then `reached` may be
    given as `(N,)` bool). The frozen tail after a trajectory reaches the goal is not
    drawn; start points are dots. Returns the `LineCollection`.
    """
    from matplotlib.collections import LineCollection

    pos = np.asarray(getattr(rollout, "positions", rollout), dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise ValueError(f"positions must have shape (N, T, 2), got {pos.shape}")
    if reached is None:
        reached = getattr(rollout, "reached", None)
    reached = (
        np.ones(len(pos), dtype=bool) if reached is None else np.asarray(reached, dtype=bool)
    )
    if max_trajectories is not None:
        pos, reached = pos[:max_trajectories], reached[:max_trajectories]
    lines, colors = [], []
    for p, ok in zip(pos, reached):
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) == 0:
            continue
        moving = np.flatnonzero(np.any(p[1:] != p[:-1], axis=1))
        p = p[: (moving[-1] + 2 if moving.size else 1)]
        lines.append(p)
        colors.append(color if ok else failed_color)
    lc = LineCollection(lines, colors=colors, linewidths=linewidth, alpha=alpha, zorder=4)
    ax.add_collection(lc)
    if starts and lines:
        s = np.array([ln[0] for ln in lines])
        ax.scatter(s[:, 0], s[:, 1], s=5, c=colors, zorder=5, linewidths=0)
    return lc


def plot_goal(ax, goal, *, size: float = 220.0):
    """The goal as a star."""
    g = np.asarray(goal, dtype=np.float64).reshape(-1)
    return ax.scatter(
        [g[0]], [g[1]], marker="*", s=size, c=GOAL, edgecolors="black", linewidths=0.8, zorder=6
    )


def figure(
    field,
    rollout=None,
    *,
    title: str | None = None,
    density: float = 1.6,
    resolution: int = 200,
    panel_width: float = 6.4,
):
    """Two panels like figure 6 of the paper, as a `matplotlib.figure.Figure` (Agg canvas).

    Left: obstacles, cells (exit faces highlighted, goal cell tinted), the
    trajectories of `rollout` if given, and the goal star. Right: obstacles and the
    field's streamlines over faint cell edges. A field built from an occupancy grid
    (its environment keeps the grid, also through `save_field` / `load_field`) is
    drawn over the grid (`plot_grid`), with translucent obstacles so occupied,
    unknown and left-out cells stay distinguishable. Save with
    `save_figure(fig, path)` or `fig.savefig`.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cx, plan, _, goal = _parts(field)
    bounds = _bounds(field)
    span = bounds[1] - bounds[0]
    aspect = float(span[1] / span[0]) if span[0] > 0 else 1.0
    fig = Figure(figsize=(2 * panel_width, panel_width * aspect + (1.0 if title else 0.7)))
    FigureCanvasAgg(fig)
    fig.set_layout_engine("constrained")
    left, right = fig.subplots(1, 2)
    grid = _occupancy_grid(field)
    # over a grid underlay the obstacles are translucent: occupied and unknown cells
    # (and free cells the environment left out) stay distinguishable
    shade = 1.0 if grid is None else 0.35

    if grid is not None:
        plot_grid(left, grid)
    plot_cells(left, field)
    plot_obstacles(left, field, bounds=bounds, alpha=shade)
    if rollout is not None:
        plot_trajectories(left, rollout)
        n = int(np.asarray(rollout.positions).shape[0])
        rate = float(np.mean(np.asarray(rollout.reached))) if n else 0.0
        left.set_title(
            f"{cx.n_cells} cells, exit faces, {n} trajectories ({100 * rate:.1f}% reached)",
            fontsize=10,
        )
    else:
        left.set_title(f"{cx.n_cells} cells and exit faces", fontsize=10)
    plot_goal(left, goal)

    if grid is not None:
        plot_grid(right, grid)
    plot_cells(right, field, fill=False, edge_color="#c5cfdc", exit_color="#c5cfdc", linewidth=0.4)
    if plan is not None and not np.all(plan.reachable):  # NaN there: say so in grey
        from matplotlib.collections import PolyCollection

        grey = [np.asarray(cx.vertices[c]) for c in np.flatnonzero(~np.asarray(plan.reachable))]
        right.add_collection(PolyCollection(grey, facecolors=UNREACHABLE_FACE, edgecolors="none"))
    plot_field(right, field, density=density, resolution=resolution)
    plot_obstacles(right, field, bounds=bounds, alpha=shade)
    plot_goal(right, goal)
    right.set_title("feedback vector field (streamlines)", fontsize=10)

    for ax in (left, right):
        _limits(ax, bounds)
        ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=12)
    return fig


def compare_figure(before, after, rollouts=None, *, labels=("default field", "tuned field"),
                   title: str | None = None, density: float = 1.4, resolution: int = 160,
                   panel_width: float = 5.2, stats=None):
    """Before/after figure of tuning, every panel on the same axes limits.

    Top: the streamlines of `before` and `after` over faint cell edges. Bottom
    (when `rollouts = (r_before, r_after)` from the same starts is given): both
    sets of trajectories on one panel (before in orange, after in blue) and the
    after ones alone. `stats`: optional `(text_before, text_after)` panel captions.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    bounds = _bounds(after)
    span = bounds[1] - bounds[0]
    aspect = float(span[1] / span[0]) if span[0] > 0 else 1.0
    rows = 1 if rollouts is None else 2
    fig = Figure(figsize=(2 * panel_width, rows * panel_width * aspect + (1.0 if title else 0.6)))
    FigureCanvasAgg(fig)
    fig.set_layout_engine("constrained")
    axes = np.atleast_2d(fig.subplots(rows, 2))
    for k, (f, label) in enumerate(zip((before, after), labels)):
        ax = axes[0, k]
        plot_cells(ax, f, fill=False, edge_color="#c5cfdc", exit_color="#c5cfdc", linewidth=0.4)
        plot_field(ax, f, density=density, resolution=resolution,
                   color=STREAM if k else "#b5561b")
        plot_obstacles(ax, f, bounds=bounds)
        plot_goal(ax, _parts(f)[3])
        cap = label if stats is None else f"{label}: {stats[k]}"
        ax.set_title(cap, fontsize=9)
    if rollouts is not None:
        rb, ra = rollouts
        ax = axes[1, 0]
        plot_obstacles(ax, after, bounds=bounds)
        plot_trajectories(ax, rb, color="#e07b24", linewidth=0.6, alpha=0.6, starts=False)
        plot_trajectories(ax, ra, color=REACHED, linewidth=0.6, alpha=0.8)
        plot_goal(ax, _parts(after)[3])
        ax.set_title(f"the same starts: {labels[0]} (orange), {labels[1]} (blue)", fontsize=9)
        ax = axes[1, 1]
        plot_cells(ax, after, fill=False, edge_color="#c5cfdc", exit_color="#e8b48a", linewidth=0.4)
        plot_obstacles(ax, after, bounds=bounds)
        plot_trajectories(ax, ra, linewidth=0.6)
        plot_goal(ax, _parts(after)[3])
        ax.set_title(f"{labels[1]}: trajectories", fontsize=9)
    for ax in axes.ravel():
        _limits(ax, bounds)
        ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def save_figure(fig, path, *, dpi: int = 110, colors: int | None = 256) -> None:
    """Save `fig` to `path`; a `.png` is written as a palette image of `colors` colours
    (about 3x smaller than matplotlib's RGBA PNG, no visible change for these flat
    figures; `colors=None` keeps RGBA). Other suffixes go to `fig.savefig` as they are.
    """
    import io
    import os

    path = os.fspath(path)
    if colors is None or not path.lower().endswith(".png"):
        fig.savefig(path, dpi=dpi)
        return
    from PIL import Image  # a dependency of matplotlib

    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    buf.seek(0)
    with Image.open(buf) as im:
        # fast octree keeps small areas of rare colours (the goal star); median cut drops them
        pal = im.convert("RGB").quantize(colors=colors, method=Image.Quantize.FASTOCTREE)
    pal.save(path, optimize=True)


# ---------------------------------------------------------------- d > 2
def _slice_points(field, axes, at, resolution):
    bounds = np.asarray(field.info.bounds if field.info.bounds is not None else field.info.complex.bounds)
    i, j = axes
    at = np.asarray(field.goal if at is None else at, dtype=np.float64).copy()
    xs = np.linspace(bounds[0, i], bounds[1, i], resolution)
    ys = np.linspace(bounds[0, j], bounds[1, j], resolution)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.broadcast_to(at, gx.shape + (len(at),)).copy()
    pts[..., i], pts[..., j] = gx, gy
    return xs, ys, pts


def plot_slice(ax, field, axes=(0, 1), at=None, *, resolution: int = 120, density: float = 1.2,
               color: str = STREAM, linewidth: float = 0.6, free_color: str = CELL_FACE):
    """A 2-D slice of a d-dimensional field: the plane through `at` (default: the
    goal) spanned by coordinate `axes`, the free part shaded and the in-plane
    components of the field drawn as streamlines (the out-of-plane components
    are dropped, so a streamline is a projection, not a trajectory).
    Returns the `StreamplotSet`."""
    from ._field.evaluate import evaluate

    i, j = axes
    xs, ys, pts = _slice_points(field, axes, at, resolution)
    v = np.asarray(evaluate(field, pts), dtype=np.float64)
    bad = ~np.all(np.isfinite(v), axis=-1)
    ax.pcolormesh(xs, ys, np.where(bad, np.nan, 1.0), cmap=_one_colour(free_color), shading="auto",
                  zorder=0)
    u = np.where(bad, np.nan, v[..., i])
    w = np.where(bad, np.nan, v[..., j])
    out = ax.streamplot(xs, ys, u, w, density=density, color=color, linewidth=linewidth, arrowsize=0.7,
                        zorder=2)
    ax.set_xlabel(f"x{i}")
    ax.set_ylabel(f"x{j}")
    ax.set_aspect("equal")
    return out


def _one_colour(c):
    from matplotlib.colors import ListedColormap

    return ListedColormap([c])


def plot_projection(ax, rollout, axes=(0, 1), *, goal=None, color: str = REACHED,
                    failed_color: str = FAILED, linewidth: float = 0.7, alpha: float = 0.6):
    """Trajectories of a d-dimensional rollout projected on coordinate `axes`
    (failed ones in `failed_color`). Returns the list of lines."""
    pos = np.asarray(rollout.positions if hasattr(rollout, "positions") else rollout)
    reached = (np.asarray(rollout.reached) if hasattr(rollout, "reached")
               else np.ones(len(pos), dtype=bool))
    i, j = axes
    lines = []
    for k in range(len(pos)):
        (ln,) = ax.plot(pos[k, :, i], pos[k, :, j], color=color if reached[k] else failed_color,
                        lw=linewidth, alpha=alpha)
        lines.append(ln)
    if goal is not None:
        ax.scatter([goal[i]], [goal[j]], marker="*", s=180, color=GOAL, edgecolor="k", zorder=5)
    ax.set_xlabel(f"x{i}")
    ax.set_ylabel(f"x{j}")
    return lines


def plot_boxes_3d(ax, boxes, *, color: str = OBSTACLE, alpha: float = 0.25):
    """Axis-aligned `(3, 2)` boxes as translucent cuboids on a 3-D axes
    (`fig.add_subplot(projection="3d")`). Returns the `Poly3DCollection`."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    quads = []
    for b in boxes:
        b = np.asarray(b, dtype=np.float64)
        for k in range(3):
            for s in (0, 1):
                o = [m for m in range(3) if m != k]
                q = np.zeros((4, 3))
                q[:, k] = b[k, s]
                q[:, o[0]] = [b[o[0], 0], b[o[0], 1], b[o[0], 1], b[o[0], 0]]
                q[:, o[1]] = [b[o[1], 0], b[o[1], 0], b[o[1], 1], b[o[1], 1]]
                quads.append(q)
    coll = Poly3DCollection(quads, facecolor=color, edgecolor="k", linewidths=0.2, alpha=alpha)
    ax.add_collection3d(coll)
    return coll


def plot_trajectories_3d(ax, rollout, *, goal=None, color: str = REACHED, failed_color: str = FAILED,
                         linewidth: float = 0.8, alpha: float = 0.8):
    """3-D trajectories (first three coordinates) on a 3-D axes. Returns the lines."""
    pos = np.asarray(rollout.positions if hasattr(rollout, "positions") else rollout)
    reached = (np.asarray(rollout.reached) if hasattr(rollout, "reached")
               else np.ones(len(pos), dtype=bool))
    lines = []
    for k in range(len(pos)):
        (ln,) = ax.plot(pos[k, :, 0], pos[k, :, 1], pos[k, :, 2],
                        color=color if reached[k] else failed_color, lw=linewidth, alpha=alpha)
        lines.append(ln)
    if goal is not None:
        ax.scatter([goal[0]], [goal[1]], [goal[2]], marker="*", s=200, color=GOAL, edgecolor="k")
    return lines


def figure_nd(field, rollout=None, *, boxes=None, axes=((0, 1), (0, 2), (1, 2)), title: str | None = None,
              resolution: int = 100):
    """A figure for a d-dimensional field (d >= 3): for 3-D, the trajectories among
    the `boxes` in 3-D, then one slice through the goal per pair of `axes`
    with the trajectories projected on it. Returns a matplotlib `Figure` (Agg)."""
    from matplotlib.figure import Figure

    n = len(axes) + (1 if field.dim == 3 and rollout is not None else 0)
    fig = Figure(figsize=(4.2 * n, 4.2))
    k = 1
    goal = np.asarray(field.goal)
    if field.dim == 3 and rollout is not None:
        ax = fig.add_subplot(1, n, 1, projection="3d")
        if boxes is not None:
            plot_boxes_3d(ax, boxes)
        plot_trajectories_3d(ax, rollout, goal=goal)
        b = np.asarray(field.info.bounds)
        ax.set_xlim(b[0, 0], b[1, 0])
        ax.set_ylim(b[0, 1], b[1, 1])
        ax.set_zlim(b[0, 2], b[1, 2])
        ax.set_title("trajectories")
        k = 2
    for a in axes:
        ax = fig.add_subplot(1, n, k)
        plot_slice(ax, field, a, resolution=resolution)
        if rollout is not None:
            plot_projection(ax, rollout, a, goal=goal, linewidth=0.5, alpha=0.35)
        ax.set_title(f"slice x{a[0]}-x{a[1]} through the goal")
        k += 1
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
