"""A planar 3-link arm among polygonal obstacles: a sampled configuration-space
complex (`jf.decompose_sampled`), its field, 500 rollouts checked with the
exact collision checker (shapely), and a figure of the arm moving.

    python experiments/nd_arm.py            # JSON on stdout, figure docs/img/nd_arm.png
    python experiments/nd_arm.py --quick

The complex is built with a checker whose obstacles are inflated by
`margin = (L1 + L2 + L3) * sqrt(3) * resolution`: a configuration within
`resolution` (Euclidean, radians) of a checked one moves no point of the arm
farther than that, so every configuration of a kept simplex is collision-free
for the true obstacles. The rollouts are then judged with the exact checker
(true obstacles, no margin), on every saved configuration.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
import shapely  # noqa: E402
import jax  # noqa: E402

import jaxfield as jf  # noqa: E402

LENGTHS = np.array([1.0, 0.8, 0.6])
OBSTACLES = [
    shapely.box(1.3, -0.5, 1.8, 0.2),
    shapely.Polygon([(-1.6, 0.9), (-0.9, 1.5), (-1.3, 1.9), (-2.0, 1.4)]),
    shapely.Point(0.3, -1.7).buffer(0.35),
]


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def joints(q):
    q = np.asarray(q, dtype=np.float64)
    a = np.cumsum(q, axis=-1)
    steps = np.stack([LENGTHS * np.cos(a), LENGTHS * np.sin(a)], -1)
    base = np.zeros(q.shape[:-1] + (1, 2))
    return np.concatenate([base, np.cumsum(steps, -2)], -2)


def checker(margin=0.0):
    obs = shapely.union_all(OBSTACLES)
    if margin > 0:
        obs = obs.buffer(margin)
    shapely.prepare(obs)

    def is_free(q):
        return ~shapely.intersects(obs, shapely.linestrings(joints(q)))

    return is_free


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--samples", type=int, default=None)
    ap.add_argument("--resolution", type=float, default=0.05)
    ap.add_argument("--figure", default="docs/img/nd_arm.png")
    ap.add_argument("--animation", default="docs/img/nd_arm.gif",
                    help="GIF of the arm along its longest rollout ('' for none)")
    args = ap.parse_args()
    n_samples = args.samples or (1500 if args.quick else 5000)
    res = args.resolution
    margin = float(LENGTHS.sum() * np.sqrt(3) * res)
    exact, safe = checker(), checker(margin)
    bounds = np.array([[-np.pi, np.pi]] * 3)
    t0 = time.perf_counter()
    cx, info = jf.decompose_sampled(safe, bounds, n_samples=n_samples, resolution=res, key=0, return_info=True)
    t_dec = time.perf_counter() - t0
    log(f"complex: {cx.n_cells} simplices kept of {info['simplices']} in {t_dec:.1f} s")
    # the goal: the centroid of the roomiest simplex near the wanted configuration
    # (its distance to the cell's faces sets the goal radius, and dt must stay below it)
    want = np.array([0.6, 0.9, 0.9])
    cen = cx.centroids
    inr = np.array([np.min(cx.offsets[c] - cx.normals[c] @ cen[c]) for c in range(cx.n_cells)])
    near = np.linalg.norm(cen - want, axis=1) < 0.5
    goal = cen[np.flatnonzero(near)[np.argmax(inr[near])]]
    assert safe(goal[None])[0], "goal configuration not free"
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always", jf.UnreachableCellsWarning)
        field = jf.build_field(cx, goal=goal)
    t_build = time.perf_counter() - t0
    reach = field.info.plan.reachable
    rng = np.random.default_rng(1)
    q = bounds[:, 0] + rng.random((40000, 3)) * 2 * np.pi
    q = q[exact(q)]
    c = np.asarray(jf.locate(field, q))
    covered = (c >= 0) & reach[np.maximum(c, 0)]
    n_starts = 100 if args.quick else 500
    starts = q[covered][:n_starts]
    t0 = time.perf_counter()
    dt = float(min(0.01, 0.5 * float(field.geometry.goal_radius)))
    r = jf.rollout(field, starts, dt=dt, steps=int(30 / dt))
    jax.block_until_ready(r.positions)
    t_roll = time.perf_counter() - t0
    P = np.asarray(r.positions)
    ok = exact(P.reshape(-1, 3)).reshape(P.shape[:2])
    reached = np.asarray(r.reached)
    out = dict(
        benchmark="nd_arm", command=" ".join(sys.argv), lengths=LENGTHS.tolist(), resolution=res,
        margin=margin, decompose=dict(info, seconds=t_dec, n_cells=cx.n_cells),
        build_field_s=t_build, unreachable_cells=int((~reach).sum()), warnings=[str(x.message) for x in w],
        coverage=dict(free_configurations_sampled=int(len(q)), in_reachable_cells=int(covered.sum()),
                      fraction=float(covered.mean())),
        rollout=dict(starts=int(len(starts)), dt=dt, steps=int(30 / dt), goal=goal.tolist(),
                     goal_radius=float(field.geometry.goal_radius), wall_s_incl_compile=t_roll,
                     reached=int(reached.sum()), success_rate=float(reached.mean()),
                     configurations_checked=int(P.shape[0] * P.shape[1]),
                     trajectories_with_collision=int((~ok.all(1)).sum())),
    )
    t0 = time.perf_counter()
    cert = jf.certify(field)
    out["certify"] = dict(ok=bool(cert.ok), seconds=time.perf_counter() - t0,
                          violations=len(cert.violations), min_margin=cert.min_margin)
    log(f"certify ok={cert.ok} in {out['certify']['seconds']:.1f} s")
    log(f"success {reached.mean() * 100:.1f}%, collisions {out['rollout']['trajectories_with_collision']}, "
        f"coverage {covered.mean() * 100:.1f}%")
    if args.figure:
        from matplotlib.figure import Figure
        from jaxfield.plot import plot_projection, save_figure

        fig = Figure(figsize=(11, 4.5))
        ax = fig.add_subplot(1, 2, 1)
        for o in OBSTACLES:
            x, y = o.exterior.xy
            ax.fill(x, y, color="#33363b")
        k = int(np.argmax(np.asarray(r.steps_to_goal)))
        traj = P[k][: max(2, int(np.asarray(r.steps_to_goal)[k]) + 1)]
        for i, qq in enumerate(traj[:: max(1, len(traj) // 12)]):
            j = joints(qq)
            ax.plot(j[:, 0], j[:, 1], "-o", ms=2.5, lw=1.5, color=(0.1 + 0.8 * i / 13, 0.3, 0.8 - 0.6 * i / 13))
        jg = joints(goal)
        ax.plot(jg[:, 0], jg[:, 1], "-o", ms=3, lw=2.5, color="#ffd21f", mec="k")
        ax.set_aspect("equal")
        ax.set_xlim(-2.6, 2.6)
        ax.set_ylim(-2.6, 2.6)
        ax.set_title("arm along its longest rollout (blue to red), goal in yellow")
        ax2 = fig.add_subplot(1, 2, 2)
        sub = jax.tree_util.tree_map(lambda a: a[:80] if getattr(a, "ndim", 0) >= 1 else a, r)
        plot_projection(ax2, sub, (0, 1), goal=goal, linewidth=0.6)
        ax2.set_title("80 rollouts, projected on (q0, q1)")
        fig.tight_layout()
        save_figure(fig, args.figure)
        out["figure"] = args.figure
    if args.animation:
        out["animation"] = animate(P, r, goal, args.animation)
    print(json.dumps(out, indent=1, default=float))


def animate(P, r, goal, path, frames=60):
    """A GIF of the arm along its longest rollout (matplotlib + pillow)."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.figure import Figure

    k = int(np.argmax(np.asarray(r.steps_to_goal)))
    traj = P[k][: max(2, int(np.asarray(r.steps_to_goal)[k]) + 1)]
    idx = np.unique(np.linspace(0, len(traj) - 1, frames).round().astype(int))
    fig = Figure(figsize=(4.5, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    for o in OBSTACLES:
        x, y = o.exterior.xy
        ax.fill(x, y, color="#33363b")
    jg = joints(goal)
    ax.plot(jg[:, 0], jg[:, 1], "-o", ms=3, lw=2, color="#ffd21f", mec="k", alpha=0.8)
    (arm,) = ax.plot([], [], "-o", ms=4, lw=2.5, color="#1f5fbf")
    tip = joints(traj[idx])[:, -1]
    (trace,) = ax.plot([], [], "-", lw=1, color="#bf3f1f")
    ax.set_aspect("equal")
    ax.set_xlim(-2.6, 2.6)
    ax.set_ylim(-2.6, 2.6)
    title = ax.set_title("")

    def draw(i):
        j = joints(traj[idx[i]])
        arm.set_data(j[:, 0], j[:, 1])
        trace.set_data(tip[: i + 1, 0], tip[: i + 1, 1])
        title.set_text(f"3-link arm following the field, step {idx[i]} / {len(traj) - 1}")
        return arm, trace, title

    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    FuncAnimation(fig, draw, frames=len(idx), blit=False).save(path, writer=PillowWriter(fps=12))
    return path


if __name__ == "__main__":
    main()
