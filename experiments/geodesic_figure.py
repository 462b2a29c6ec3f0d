"""The distance map and the default field against the paper's (docs/img/geodesic_office.png).

Three panels on the office map: the exact geodesic distance to the goal
(`jf.geodesic_distance` on a grid, with contours), trajectories of the default
field (2-D: the geodesic field) and of the paper's construction
(`plan="dijkstra"`) from the same random starts. Prints a JSON object with the
facts the docs quote: per field the cells, certify, reached, and the median /
90th percentile / max of trajectory length (chords + last state to the goal)
over the exact shortest path.

    python experiments/geodesic_figure.py [--out docs/img] [--starts 60]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxfield as jf  # noqa: E402
import maps  # noqa: E402
from jaxfield.plot import plot_goal, plot_obstacles, plot_trajectories, save_figure  # noqa: E402
from path_quality import lengths  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "img"))
    ap.add_argument("--starts", type=int, default=60)
    a = ap.parse_args(argv)
    env = jf.example_environment("office")
    starts = maps.sample_free(env, a.starts, 3)
    fields = {"default (geodesic)": jf.build_field(env),
              "paper (plan=\"dijkstra\")": jf.build_field(env, plan="dijkstra")}
    lo, hi = np.asarray(env.free.bounds).reshape(2, 2)
    dt = float(np.linalg.norm(hi - lo)) / 400

    fig, axs = plt.subplots(1, 3, figsize=(17, 4.4))
    # the distance map
    xs, ys = np.linspace(lo[0], hi[0], 400), np.linspace(lo[1], hi[1], 240)
    X, Y = np.meshgrid(xs, ys)
    D = np.asarray(jf.geodesic_distance(env, np.c_[X.ravel(), Y.ravel()])).reshape(X.shape)
    im = axs[0].imshow(np.where(np.isfinite(D), D, np.nan), origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]),
                       cmap="viridis", interpolation="nearest")
    axs[0].contour(X, Y, np.where(np.isfinite(D), D, np.nan), levels=np.arange(0, np.nanmax(D), 1.0),
                   colors="white", linewidths=0.4)
    plot_obstacles(axs[0], env)
    plot_goal(axs[0], env.goal)
    fig.colorbar(im, ax=axs[0], fraction=0.03, label="geodesic distance to the goal (m)")
    axs[0].set_title("exact shortest-path distance\n(contours every 1 m)")
    facts = {}
    shortest = np.asarray(jf.geodesic_distance(env, starts))
    for ax, (name, field) in zip(axs[1:], fields.items()):
        r = jf.rollout(field, starts, dt=dt, steps=8000)
        ratio = lengths(r.positions, np.asarray(env.goal)) / shortest
        facts[name] = dict(cells=int(field.n_cells), certify=bool(jf.certify(field).ok),
                           reached=float(np.mean(np.asarray(r.reached))),
                           median=round(float(np.median(ratio)), 4),
                           p90=round(float(np.quantile(ratio, 0.9)), 4), max=round(float(ratio.max()), 4))
        plot_obstacles(ax, env)
        plot_trajectories(ax, r)
        plot_goal(ax, env.goal)
        ax.set_title(f"{name}: {field.n_cells} cells\nlength / shortest: median "
                     f"{facts[name]['median']:.3f}, p90 {facts[name]['p90']:.3f}")
    for ax in axs:
        ax.set_aspect("equal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    fig.tight_layout()
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "geodesic_office.png")
    save_figure(fig, path)
    print(json.dumps(dict(figure=os.path.relpath(path), starts=a.starts, fields=facts)))


if __name__ == "__main__":
    main()
