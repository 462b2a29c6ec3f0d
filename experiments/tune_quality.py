"""Tuning the field for path quality, certified, on held-out starts (issue 5).

For each map and decomposition method: build the default field, tune it with
`jaxfield.tune` on 256 random training starts for each objective, certify the
iterates, and report on 1,000 *different* random starts, for the default field
and each tuned one: total bending, squared curvature, median length over the
exact shortest path (visibility graph, `_shortest.py`), time to goal,
double-integrator control effort, success rate, collisions (shapely), the
certificate and the tuning wall time. Two references bound what any field can
do: the exact shortest path's bending, and the bending of the shortest path
inside the planned corridor (string pulling through the plan's exit faces: the
best path of the decomposition's plan, which tuning does not change). Prints one JSON object per run and writes
them all (plus a Markdown table) to --out.

    python experiments/tune_quality.py                       # everything (long)
    python experiments/tune_quality.py --maps u_trap,maze --methods convex --steps 100
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import jax  # noqa: E402
import shapely  # noqa: E402

import jaxfield as jf  # noqa: E402
from jaxfield.cli import _auto_steps, _collisions  # noqa: E402
from maps import maze, random_clutter, sample_free, spiral, u_trap  # noqa: E402
from _shortest import ShortestPaths, corridor_path, polyline_bending, polyline_length  # noqa: E402

MAPS = {
    "office": lambda: jf.example_environment(),
    "maze": lambda: maze(seed=0),
    "clutter50": lambda: random_clutter(seed=0, n_obstacles=50),
    "clutter400": lambda: random_clutter(seed=0, n_obstacles=400),
    "u_trap": lambda: u_trap(),
    "spiral": lambda: spiral(seed=0),
}


def evaluate_field(field, env, starts, shortest, dt):
    steps = _auto_steps(field, dt)
    r = jf.rollout(field, starts, dt=dt, steps=steps)
    m = jf.losses.metrics(r, field)
    pos = np.asarray(r.positions)
    bad, _ = _collisions(env.free, pos)
    flat = pos.reshape(-1, 2)
    out_states = ~shapely.covers(env.free, shapely.points(flat)).reshape(pos.shape[:2])
    # a trajectory whose states are all in the free space can still have a chord
    # (straight segment between consecutive RK4 states) clipping an obstacle corner
    depth = 0.0
    for k in np.flatnonzero(bad & ~out_states.any(axis=1)):
        outside = shapely.difference(shapely.LineString(pos[k]), env.free)
        # the deepest point of a clipped chord lies inside it, not at its ends
        pts = shapely.get_coordinates(shapely.segmentize(outside, 1e-4 * env.diameter))
        if len(pts):
            depth = max(depth, float(np.max(shapely.distance(env.free, shapely.points(pts)))))
    # path length plus the straight remainder to the goal (trajectories stop within
    # the goal tolerance; the shortest path runs to the goal itself)
    ratio = m["length"] / shortest
    return r, dict(
        bending=float(np.mean(m["bending"])),
        curvature=float(np.mean(m["curvature"])),
        length_over_shortest_median=float(np.median(ratio[m["reached"]])) if m["reached"].any() else None,
        length_over_shortest_p90=float(np.percentile(ratio[m["reached"]], 90)) if m["reached"].any() else None,
        time_to_goal=float(np.mean(m["time_to_goal"])),
        control_effort=float(np.mean(m["control_effort"])),
        success=float(np.mean(m["reached"])),
        collisions=int(bad.sum()),
        states_outside=int(out_states.any(axis=1).sum()),
        max_chord_clip=depth,
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", default=",".join(MAPS))
    p.add_argument("--methods", default="triangles,convex")
    p.add_argument("--objectives", default="bending,length,control_effort")
    p.add_argument("--steps", type=int, default=200, help="Adam steps")
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--train", type=int, default=256)
    p.add_argument("--test", type=int, default=1000)
    p.add_argument("--horizon", type=int, default=400)
    p.add_argument("--dt", type=float, default=0.02, help="dt of the held-out RK4 rollouts")
    p.add_argument("--certify-every", type=int, default=1,
                   help="certify every k-th iterate (1: all) and the returned field")
    p.add_argument("--figures", default=str(HERE.parent / "docs" / "img"),
                   help="folder for before/after figures ('' for none)")
    p.add_argument("--out", default=str(HERE / "results" / "tune_quality.json"))
    p.add_argument("--report", nargs="+", metavar="JSON",
                   help="only print the Markdown table of these result files")
    args = p.parse_args(argv)
    if args.report:
        runs = sum((json.loads(Path(f).read_text())["runs"] for f in args.report), [])
        print(table(runs))
        return
    runs = []
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():  # resume / extend: keep earlier runs of other configurations
        runs = json.loads(out.read_text()).get("runs", [])
    for name in args.maps.split(","):
        env = MAPS[name]()
        t = time.perf_counter()
        shortest = None
        test = sample_free(env, args.test, seed=2)
        train = sample_free(env, args.train, seed=1)
        sp = ShortestPaths(env.free, env.goal)
        shortest = sp.lengths(test)
        sp_bending = float(np.mean([sp.bending(x) for x in test]))
        sp_s = time.perf_counter() - t
        for method in args.methods.split(","):
            field = jf.build_field(env, method=method)
            r0, base = evaluate_field(field, env, test, shortest, args.dt)
            cert0 = jf.certify(field)
            base.update(certified=bool(cert0.ok))
            corr = [corridor_path(field, x) for x in test]
            floor = dict(corridor_bending=float(np.mean([polyline_bending(c) for c in corr])),
                         corridor_length_over_shortest_median=float(np.median(
                             np.array([polyline_length(c) for c in corr]) / shortest)))
            for obj in args.objectives.split(","):
                key = dict(map=name, method=method, objective=obj)
                runs = [r for r in runs if {k: r[k] for k in key} != key]
                failures, checked = [], [0]

                def check(k, f, value):
                    if k % args.certify_every == 0 or k == args.steps:
                        checked[0] += 1
                        c = jf.certify(f)
                        if not c.ok:
                            failures.append((k, c.summary(3)))

                t0 = time.perf_counter()
                tuned, hist = jf.tune(field, train, loss=obj, steps=args.steps,
                                      learning_rate=args.lr, horizon=args.horizon,
                                      key=jax.random.PRNGKey(0), progress=True, callback=check)
                tune_s = time.perf_counter() - t0
                cert = jf.certify(tuned)
                r1, after = evaluate_field(tuned, env, test, shortest, args.dt)
                after.update(certified=bool(cert.ok))
                run = dict(key, cells=field.n_cells, train=len(train), test=len(test),
                           adam_steps=args.steps, horizon=hist.horizon, dt_train=hist.dt,
                           tune_seconds=tune_s, first_step_seconds=float(hist.seconds[0]),
                           iterates_certified=checked[0], iterate_failures=failures,
                           loss_first=float(hist.loss[0]), loss_best=float(hist.loss[hist.best_step]),
                           nonfinite_gradients=int(hist.nonfinite_gradients.sum()),
                           steps_with_nonfinite_gradients=int((hist.nonfinite_gradients > 0).sum()),
                           default=base, tuned=after, shortest_path_seconds=sp_s,
                           shortest_path_bending=sp_bending, **floor)
                for m in ("bending", "curvature", "control_effort", "time_to_goal"):
                    run[f"{m}_reduction"] = 1 - after[m] / base[m] if base[m] else None
                print(json.dumps(run), flush=True)
                runs.append(run)
                out.write_text(json.dumps(dict(runs=runs, table=table(runs)), indent=1))
                if args.figures and method == "convex" and obj == "bending":
                    from jaxfield.plot import compare_figure, save_figure

                    k = min(60, len(test))
                    rb = jax.tree_util.tree_map(lambda a: a[:k] if a.ndim else a, r0)
                    ra = jax.tree_util.tree_map(lambda a: a[:k] if a.ndim else a, r1)
                    fig = compare_figure(field, tuned, (rb, ra), stats=(
                        f"bending {base['bending']:.2f} rad", f"bending {after['bending']:.2f} rad"),
                        title=f"{name} ({method}): tuned for total bending, held-out starts")
                    save_figure(fig, os.path.join(args.figures, f"tune_{name}.png"), dpi=90)
    print(table(runs))


def table(runs) -> str:
    head = ("| map | method | cells | objective | bending (default → tuned) [shortest path's, "
            "corridor path's] | curvature | "
            "length / shortest (median) | time to goal | control effort | success "
            "| collisions: polylines (states; chord depth) | certified (iterates) | tune s |")
    lines = [head, "|" + "---|" * 13]
    for r in runs:
        b, a = r["default"], r["tuned"]
        f = lambda k, fmt="{:.3g}": f"{fmt.format(b[k])} → {fmt.format(a[k])}"  # noqa: E731
        lines.append(
            f"| {r['map']} | {r['method']} | {r['cells']} | {r['objective']} | "
            f"{f('bending')} ({-100 * r['bending_reduction']:+.0f}%) "
            f"[{r.get('shortest_path_bending', float('nan')):.3g}, "
            f"{r.get('corridor_bending', float('nan')):.3g}] | "
            f"{f('curvature')} ({-100 * r['curvature_reduction']:+.0f}%) | "
            f"{f('length_over_shortest_median', '{:.3f}')} | {f('time_to_goal')} | "
            f"{f('control_effort')} ({-100 * r['control_effort_reduction']:+.0f}%) | "
            f"{100 * b['success']:.0f}% → {100 * a['success']:.0f}% | "
            f"{b['collisions']} → {a['collisions']} ({a['states_outside']} states; chords "
            f"≤ {a['max_chord_clip']:.1e}) | {a['certified']} "
            f"({r['iterates_certified']}, {len(r['iterate_failures'])} failed) | "
            f"{r['tune_seconds']:.0f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
