"""The paper's Figure 9 observation: the decomposition alone changes the paths.

One map (the embedded "office" environment), the three decompositions ("convex",
"triangles", "trapezoids"), the paper's default fields (perpendicular face fields,
attractors at the exit-face centroids), the same seeded starts. Every field is
certified first (`jf.certify`). For each decomposition: cells, reach rate,
collisions (shapely), mean path length, mean ratio of path length to the straight
distance start-goal, mean total turning (rad), time to goal; and for each pair of
decompositions, per start, the relative path-length difference and the Hausdorff
distance between the two trajectories of the same start.

Writes the figure (3 panels: cells, exit faces and trajectories) and prints ONE
JSON object to stdout.

    python experiments/decomposition_effect.py                       # 300 starts
    python experiments/decomposition_effect.py --starts 100 --out docs/img
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402
import shapely  # noqa: E402

import jaxfield as jf  # noqa: E402

METHODS = ("convex", "triangles", "trapezoids")


def sample(env, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = env.bounds
    out = []
    while len(out) < n:
        p = lo + (hi - lo) * rng.random((4 * n, 2))
        ok = shapely.contains_xy(env.free, p[:, 0], p[:, 1])
        d = shapely.distance(env.free.boundary, shapely.points(p))
        out.extend(p[ok & (d > 0.01 * env.diameter)])
    return np.array(out[:n])


def trim(path, goal, tol):
    """The trajectory up to its first point within tol of the goal."""
    d = np.linalg.norm(path - goal, axis=1)
    k = int(np.argmax(d <= tol)) if np.any(d <= tol) else len(path) - 1
    return path[: k + 1]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--map", default="office")
    ap.add_argument("--out", default="docs/img")
    args = ap.parse_args(argv)
    env = jf.example_environment(args.map)
    starts = sample(env, args.starts, args.seed)
    goal = np.asarray(env.goal)
    res, paths, fields = {}, {}, {}
    for m in METHODS:
        field = jf.build_field(env, method=m)
        cert = jf.certify(field)
        r = jf.rollout(field, starts, dt=0.01, steps=20000, save_every=4)
        P = np.asarray(r.positions, dtype=np.float64)
        tol = 0.25 * float(field.geometry.goal_radius)
        inside = shapely.intersects_xy(env.free, P[..., 0], P[..., 1]).all(axis=1)
        tr = [trim(p, goal, tol) for p in P]
        L = np.array([np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in tr])
        straight = np.linalg.norm(starts - goal, axis=1)
        turn = []
        for p in tr:
            v = np.diff(p, axis=0)
            v = v[np.linalg.norm(v, axis=1) > 1e-9]
            a = np.arctan2(v[:, 1], v[:, 0])
            turn.append(np.abs(np.angle(np.exp(1j * np.diff(a)))).sum())
        steps = np.asarray(r.steps_to_goal)
        paths[m], fields[m] = tr, field
        res[m] = dict(
            n_cells=field.n_cells, certified=cert.ok, min_margin=cert.min_margin,
            reached=float(np.asarray(r.reached).mean()), collisions=int((~inside).sum()),
            mean_path_length=float(L.mean()), median_path_length=float(np.median(L)),
            mean_length_over_straight=float(np.mean(L / straight)),
            mean_total_turning_rad=float(np.mean(turn)),
            mean_time_to_goal=float(np.mean(steps[steps >= 0]) * 0.01),
        )
        print(f"{m}: {field.n_cells} cells, reached {res[m]['reached']:.3f}, mean length "
              f"{L.mean():.3f}", file=sys.stderr)
    pairs = {}
    for a, b in itertools.combinations(METHODS, 2):
        La = np.array([np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in paths[a]])
        Lb = np.array([np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in paths[b]])
        rel = np.abs(La - Lb) / np.maximum(np.minimum(La, Lb), 1e-9)
        def lines(ps):
            return np.array([shapely.LineString(p) if len(p) > 1 else shapely.Point(p[0]) for p in ps])

        hd = shapely.hausdorff_distance(lines(paths[a]), lines(paths[b]))
        pairs[f"{a}-{b}"] = dict(
            mean_rel_length_diff=float(rel.mean()), p90_rel_length_diff=float(np.percentile(rel, 90)),
            mean_hausdorff=float(np.mean(hd)), p90_hausdorff=float(np.percentile(hd, 90)),
            max_hausdorff=float(np.max(hd)))
    os.makedirs(args.out, exist_ok=True)
    fig_path = os.path.join(args.out, "decomposition_effect.png")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxfield.plot import plot_cells, plot_obstacles

    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2))
    show = np.random.default_rng(1).choice(len(starts), min(40, len(starts)), replace=False)
    for ax, m in zip(axes, METHODS):
        plot_obstacles(ax, env)
        plot_cells(ax, fields[m])
        for k in show:
            p = paths[m][k]
            ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=0.8, alpha=0.8)
            ax.plot(*p[0], ".", color="k", ms=3)
        ax.plot(*goal, "*", color="red", ms=12)
        ax.set_title(f"{m}: {res[m]['n_cells']} cells, mean path {res[m]['mean_path_length']:.2f}")
        ax.set_aspect("equal")
        ax.set_xticks([]), ax.set_yticks([])
    fig.suptitle("Same map, same starts, perpendicular face fields: only the decomposition differs")
    fig.tight_layout()
    fig.savefig(fig_path, dpi=110)
    out = dict(experiment="decomposition_effect", command=" ".join(["python"] + sys.argv), map=args.map,
               n_starts=len(starts), seed=args.seed, methods=res, pairs=pairs, figure=fig_path)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
