"""Figures of docs/wheeled-robots.md that the target scripts do not draw:
a Reeds-Shepp and a sinusoidal approximation of the field's integral curve on the
office map, and the curvature of the field's integral curves (nh.field_curvature)
against a car's 1 / r_min.

    python experiments/wheeled_figures.py docs/img
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import shapely  # noqa: E402

import jaxfield as jf  # noqa: E402
from jaxfield import nonholonomic as nh  # noqa: E402


def draw_map(ax, env):
    free = env.free
    for poly in [free] if free.geom_type == "Polygon" else free.geoms:
        ax.fill(*poly.exterior.xy, color="#eeeeee", zorder=0)
        for hole in poly.interiors:
            ax.fill(*hole.xy, color="#555555", zorder=1)
    ax.set_aspect("equal")


def main(out="docs/img"):
    out = Path(out)
    env = jf.Environment(jf.example_environment().free, jf.example_environment().goal)
    radius = 0.1
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from wheeled_targets import goal_component

    envi = goal_component(env.inflate(radius + 0.1))
    field = jf.build_field(envi)
    goal = np.asarray(field.geometry.goal, np.float64)
    start = np.array([1.2, 10.8, -np.pi / 2])
    if not envi.free.contains(shapely.Point(start[:2])):
        raise SystemExit(f"start {start[:2]} is not in the goal's component")
    gpose = np.r_[goal, np.pi]
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
    for ax, steering in zip(axes, ("reeds-shepp", "sinusoidal")):
        fp = nh.approximate_path(field, start, gpose, steering=steering, env=env, r_min=0.5,
                                 radius=radius)
        draw_map(ax, env)
        H = fp.holonomic
        ax.plot(H[:, 0], H[:, 1], "k--", lw=0.8, label="holonomic path (integral curve)")
        P = fp.poses
        d = np.r_[fp.directions, fp.directions[-1:]]
        ax.scatter(P[d > 0, 0], P[d > 0, 1], s=0.6, c="tab:red", label="forward")
        ax.scatter(P[d < 0, 0], P[d < 0, 1], s=0.6, c="tab:blue", label="reverse")
        ax.set_title(f"{steering}: {fp.pieces} pieces, {fp.maneuvers} cusps, "
                     f"length {fp.length:.1f} m")
        ax.legend(loc="lower right", fontsize=7, markerscale=8)
    fig.tight_layout()
    fig.savefig(out / "wheeled_approximation_office.png", dpi=110)

    # curvature of the integral curves over the free space
    lo, hi = envi.bounds
    xs = np.linspace(lo[0], hi[0], 400)
    ys = np.linspace(lo[1], hi[1], 240)
    X, Y = np.meshgrid(xs, ys)
    pts = np.c_[X.ravel(), Y.ravel()]
    k = np.abs(np.asarray(nh.field_curvature(field, pts), np.float64)).reshape(X.shape)
    chk = nh.curvature_check(field, 0.5, n=20000)
    fig, ax = plt.subplots(figsize=(10, 5.6))
    draw_map(ax, env)
    im = ax.pcolormesh(X, Y, np.log10(np.maximum(k, 1e-3)), shading="auto", cmap="magma",
                       vmin=-2, vmax=2, zorder=2)
    ax.contour(X, Y, k, levels=[1 / 0.5], colors="cyan", linewidths=0.6, zorder=3)
    fig.colorbar(im, ax=ax, label="log10 |kappa| (1/m)")
    ax.set_title(f"curvature of the field's integral curves; cyan: |kappa| = 1/r_min "
                 f"(r_min = 0.5): max {chk.max_curvature:.0f} 1/m, "
                 f"{100 * chk.fraction_over:.1f}% of the free space above")
    fig.tight_layout()
    fig.savefig(out / "wheeled_curvature_office.png", dpi=110)
    print(dict(max_curvature=chk.max_curvature, fraction_over=chk.fraction_over, ok=chk.ok))


if __name__ == "__main__":
    main(*sys.argv[1:])
