"""Issue 8 targets: unicycle disc robot following the field, and the car-like robot
through the approximation scheme.

1. Tracking: 500 random start poses (uniform positions in the inflated map, uniform
   headings) on the office map, a 6 x 6 maze and 50-obstacle clutter; the field is
   built on the map inflated by `radius + margin` (`nh.Unicycle.inflation`); reports
   the fraction that reach the goal, input bounds, and the exact (shapely) minimum
   distance of every trajectory's polyline to the obstacles against the radius.
2. Approximation: 50 random queries (start pose, goal heading) on the office map and
   the maze with Reeds-Shepp steering (turning radius `r_min`) and with sinusoidal
   steering; feasibility (lateral slip along the samples, curvature) and the exact
   collision check; per-query time (holonomic path + approximation).
3. Feedback versus open-loop replay under actuation noise and heading errors (figure).

Prints one JSON object (and writes it to experiments/wheeled_targets.json):

    python experiments/wheeled_targets.py [--quick] [--figures docs/img]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import shapely

import jax

import jaxfield as jf
from jaxfield import nonholonomic as nh
from jaxfield.nonholonomic._tracking import REFINE  # nh.track's default substep levels

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from maps import maze, random_clutter, sample_free  # noqa: E402


def bare(env):
    return jf.Environment(env.free, env.goal)


MAPS = {
    "office": lambda: bare(jf.example_environment()),
    "maze": lambda: bare(maze(0)),
    "clutter50": lambda: bare(random_clutter(0, 50)),
}


def goal_component(env):
    """The connected component of the free space that holds the goal (an inflated map
    may split; starts are drawn from the goal's component only)."""
    free = env.free
    if free.geom_type == "Polygon":
        return env
    for part in free.geoms:
        if part.contains(shapely.Point(*env.goal)):
            return jf.Environment(part, env.goal)
    raise ValueError("goal in no component")


def clearance(env, xy):
    line = shapely.LineString(xy)
    if not env.free.covers(line):
        return -1.0
    return float(shapely.distance(line, env.free.boundary))


def tracking(name, n, model, dt, steps, seed=0, refine=REFINE):
    env = MAPS[name]()
    envi = goal_component(env.inflate(model.inflation))
    field = jf.build_field(envi)
    pts = sample_free(envi, n, seed=seed + 1, margin=1e-4)
    rng = np.random.default_rng(seed)
    poses = np.c_[pts, rng.uniform(-np.pi, np.pi, n)]
    t0 = time.perf_counter()
    r = nh.track(field, poses, model, dt=dt, steps=steps, save_every=5, refine=refine)
    jax.block_until_ready(r.reached)
    sec = time.perf_counter() - t0
    P = np.asarray(r.positions)
    clear = np.array([clearance(env, P[i, :, :2]) for i in range(n)])
    out = np.array([np.max(shapely.distance(envi.free, shapely.points(P[i, :, :2])))
                    for i in range(n)])
    u = np.asarray(r.inputs)
    st = np.asarray(r.steps_to_goal)
    res = dict(map=name, n=n, reached=float(np.mean(np.asarray(r.reached))),
               free_area=float(env.free.area), field_domain_area=float(envi.free.area),
               collisions=int(np.sum(clear < model.radius)),
               min_clearance=float(clear.min()), radius=model.radius,
               margin=model.margin, max_excursion=float(out.max()),
               max_abs_v=float(np.abs(u[..., 0]).max()),
               max_abs_omega=float(np.abs(u[..., 1]).max()),
               median_time_to_goal_s=float(np.median(st[st >= 0]) * dt) if np.any(st >= 0)
               else None,
               seconds_incl_compile=sec, refine=list(refine),
               model=dict(radius=model.radius, align=model.align, margin=model.margin))
    return res, (env, envi, field, r)


def approximation(name, n, steering, r_min, radius, seed=0):
    env = MAPS[name]()
    envi = goal_component(env.inflate(radius + 0.1))
    field = jf.build_field(envi)
    pts = sample_free(envi, n, seed=seed + 7, margin=1e-4)
    rng = np.random.default_rng(seed)
    goal = np.asarray(field.geometry.goal, np.float64)
    # warm the holonomic-path rollout (compile) outside the timing
    nh.holonomic_path(field, np.r_[pts[0], 0.0], np.r_[goal, 0.0])
    times, man, lengths, fails, lat, curv, clears = [], [], [], [], [], [], []
    for i in range(n):
        s = np.r_[pts[i], rng.uniform(-np.pi, np.pi)]
        g = np.r_[goal, rng.uniform(-np.pi, np.pi)]
        t0 = time.perf_counter()
        try:
            fp = nh.approximate_path(field, s, g, steering=steering, env=env, r_min=r_min,
                                     radius=radius)
        except jf.JaxfieldError as e:
            fails.append(f"{i}: {e}")
            continue
        times.append(time.perf_counter() - t0)
        f = nh.check_feasible(fp.poses)
        lat.append(f.lateral)
        curv.append(f.curvature)
        clears.append(clearance(env, fp.poses[:, :2]))
        man.append(fp.maneuvers)
        lengths.append(fp.length)
    clears = np.array(clears)
    return dict(map=name, steering=steering, n=n, feasible=len(times), failures=fails,
                r_min=r_min if steering == "reeds-shepp" else None, radius=radius,
                collisions=int(np.sum(clears < radius)), min_clearance=float(clears.min()),
                max_lateral_slip_m=float(np.max(lat)),
                max_curvature=float(np.max(curv)) if steering == "reeds-shepp" else None,
                median_seconds=float(np.median(times)), max_seconds=float(np.max(times)),
                median_maneuvers=float(np.median(man)), max_maneuvers=int(np.max(man)),
                median_length=float(np.median(lengths)))


def feedback_vs_replay(model, figdir=None):
    env = MAPS["office"]()
    envi = env.inflate(model.inflation)
    field = jf.build_field(envi)
    pts = sample_free(envi, 64, seed=21, margin=5e-3)
    th = np.asarray(nh.heading_of(field, pts))
    poses = np.c_[pts, th]
    dt, steps = 0.02, 6000
    # one substep level, as when the committed replay figures were measured
    nominal = nh.track(field, poses, model, dt=dt, steps=steps, refine=(8,))
    rng = np.random.default_rng(3)
    perturbed = poses + np.c_[np.zeros((64, 2)), rng.uniform(-0.6, 0.6, 64)]
    noise = (0.05, 0.3)
    closed = nh.track(field, perturbed, model, dt=dt, steps=steps, noise=noise, seed=5,
                      refine=(8,))
    opened = np.asarray(nh.replay(perturbed, nominal.inputs, dt, noise=noise, seed=5))
    goal = np.asarray(field.geometry.goal)
    tol = 0.25 * float(field.geometry.goal_radius)
    oc = np.array([clearance(env, opened[i, :, :2]) for i in range(64)])
    cc = np.array([clearance(env, np.asarray(closed.positions[i, :, :2])) for i in range(64)])
    res = dict(n=64, noise=noise, heading_error_max=0.6,
               closed_loop_reached=float(np.mean(np.asarray(closed.reached))),
               closed_loop_collisions=int(np.sum(cc < model.radius)),
               open_loop_reached=float(np.mean(np.linalg.norm(opened[:, -1, :2] - goal, axis=1)
                                               <= tol)),
               open_loop_collisions=int(np.sum(oc < model.radius)))
    if figdir is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
        for ax, title, paths in ((axes[0], "open-loop replay", opened),
                                 (axes[1], "closed-loop feedback (nh.track)",
                                  np.asarray(closed.positions))):
            for poly in [env.free] if env.free.geom_type == "Polygon" else env.free.geoms:
                ax.fill(*poly.exterior.xy, color="#eeeeee", zorder=0)
                for hole in poly.interiors:
                    ax.fill(*hole.xy, color="#555555", zorder=1)
            for p in paths[:32]:
                ax.plot(p[:, 0], p[:, 1], lw=0.8)
            ax.plot(*goal, "r*", ms=12)
            ax.set_title(title)
            ax.set_aspect("equal")
        fig.suptitle(f"actuation noise sigma_v={noise[0]}, sigma_omega={noise[1]}, "
                     "initial heading errors up to 0.6 rad")
        fig.tight_layout()
        fig.savefig(Path(figdir) / "wheeled_feedback_vs_replay.png", dpi=110)
    return res


def tracking_figure(env, envi, field, r, path, n=40):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 6))
    for poly in [env.free] if env.free.geom_type == "Polygon" else env.free.geoms:
        ax.fill(*poly.exterior.xy, color="#eeeeee", zorder=0)
        for hole in poly.interiors:
            ax.fill(*hole.xy, color="#555555", zorder=1)
    for poly in [envi.free] if envi.free.geom_type == "Polygon" else envi.free.geoms:
        ax.plot(*poly.exterior.xy, "k:", lw=0.5)
        for hole in poly.interiors:
            ax.plot(*hole.xy, "k:", lw=0.5)
    P = np.asarray(r.positions)
    for p in P[:n]:
        ax.plot(p[:, 0], p[:, 1], lw=0.8)
        ax.quiver(p[0, 0], p[0, 1], np.cos(p[0, 2]), np.sin(p[0, 2]), scale=30, width=0.003)
    ax.plot(*np.asarray(field.geometry.goal), "r*", ms=12)
    ax.set_aspect("equal")
    ax.set_title("unicycle disc robot, random start headings (dotted: inflated map)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="50 starts, 10 queries")
    ap.add_argument("--figures", default=None, help="folder for the PNG figures")
    ap.add_argument("--only", default="track,approx,replay")
    ap.add_argument("--maps", default=",".join(MAPS))
    ap.add_argument("--refine", type=int, nargs="*", default=list(REFINE),
                    help="nh.track's substep levels (default: the library's, %(default)s)")
    a = ap.parse_args(argv)
    n_track = 50 if a.quick else 500
    n_query = 10 if a.quick else 50
    model = nh.Unicycle(v_max=1.0, omega_max=4.0, radius=0.15)
    out = dict(model=dict(v_max=model.v_max, omega_max=model.omega_max, radius=model.radius,
                          align=model.align, gain=model.gain, margin=model.margin),
               machine=dict(devices=str(jax.devices())))
    only = a.only.split(",")
    if "track" in only:
        out["tracking"] = []
        for name in a.maps.split(","):
            # 50-obstacle clutter: inflating by 0.29 m cuts the goal's component down
            # to 3 % of the free space; a smaller disc and a tighter margin keep it whole
            m = nh.Unicycle(v_max=1.0, omega_max=4.0, radius=0.1, align=np.pi / 8) \
                if name == "clutter50" else model
            res, extra = tracking(name, n_track, m, dt=0.02, steps=10000,
                                  refine=tuple(a.refine))
            print(json.dumps(res), flush=True)
            out["tracking"].append(res)
            if a.figures and name == "office":
                tracking_figure(*extra, Path(a.figures) / "wheeled_tracking_office.png")
    if "approx" in only:
        out["approximation"] = []
        for name in ("office", "maze"):
            for steering in ("reeds-shepp", "sinusoidal"):
                res = approximation(name, n_query, steering, r_min=0.5, radius=0.1)
                print(json.dumps(res), flush=True)
                out["approximation"].append(res)
    if "replay" in only:
        out["feedback_vs_replay"] = feedback_vs_replay(model, a.figures)
        print(json.dumps(out["feedback_vs_replay"]), flush=True)
    text = json.dumps(out, indent=1)
    if not a.quick:
        Path(__file__).with_name(f"wheeled_targets_{'_'.join(only)}.json").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
