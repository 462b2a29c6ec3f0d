"""Benchmark: many goals on one decomposition (issue 17): `field.with_goal(goal)`
against a full `build_field(env, goal=goal)`, measured interleaved in one run.

Maps: seeded 64 x 64 grids in the style of the MAPF benchmark maps
(`random-64-64-10`, `random-64-64-20`: that share of the cells blocked at random;
`room-64-64-8`: 8 x 8 rooms with one-cell doors), goals at free cell centres as a
`.scen` file puts them (many lie on a cell face: then a goal cell is cut from the
cells around it); and the 10,000-vertex map of `bench_evaluate.py` with goals
uniform in its free space. Per map: median wall time of the full builds and of
the `with_goal` calls (each goal once; the first call of each kind is left out),
their ratio (the target: >= 20), the share of goals for which a goal cell was
cut, and the time of `Environment.with_goal` (validates the goal only) next to
re-validating the whole environment (`Environment(free, goal)`).

Both plans are timed (`--plans`, default both): the 2-D default `plan="auto"`
(geodesic: a full build also splits the cells along the new goal's routes,
which `with_goal` does not redo, and computes the exact geodesic distance, which
`with_goal` does redo) and the paper's `plan="dijkstra"`.

    python experiments/bench_with_goal.py > with_goal.json
    python experiments/bench_with_goal.py --goals 10
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import warnings

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.dirname(HERE), HERE]

import numpy as np  # noqa: E402

import jax  # noqa: E402
import jaxfield as jf  # noqa: E402
from bench_evaluate import grid_map, sample_free  # noqa: E402


def mapf_grid(kind: str, seed: int = 0) -> np.ndarray:
    from _occupancy_maps import rooms_and_clutter

    name, h, w, p = kind.split("-")
    h, w, p = int(h), int(w), int(p)
    if name == "random":
        return np.random.default_rng(seed).random((h, w)) < p / 100.0
    occ, _ = rooms_and_clutter(h + 2, w + 2, room=p + 1, wall=1, door=1, boxes=0, pillars=0,
                               seed=seed)
    return occ[1:-1, 1:-1]


def cell_goals(env, n: int, seed: int) -> np.ndarray:
    """Centres of free cells of the environment's grid, inside its free space."""
    g = env.grid
    rows, cols = np.nonzero(g.free)
    pts = g.cell_centers(rows, cols)
    pts = pts[env.contains(pts)]
    return pts[np.random.default_rng(seed).choice(len(pts), min(n, len(pts)), replace=False)]


def run(env, goals, name, plan="auto") -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jf.UnreachableCellsWarning)
        base = jf.build_field(env, goal=goals[0], plan=plan)
        jax.block_until_ready(base.params.attractor)
        jf.build_field(env, goal=goals[1], plan=plan)  # warm-up of both paths
        base.with_goal(goals[1])
        tb, tw, cut = [], [], 0
        for g in goals[2:]:
            t0 = time.perf_counter()
            f = jf.build_field(env, goal=g, plan=plan)
            jax.block_until_ready(f.params.attractor)
            tb.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            w = base.with_goal(g)
            jax.block_until_ready(w.params.attractor)
            tw.append(time.perf_counter() - t0)
            cut += bool(w.info.options["goal_split"]["split"])
    te, tv = [], []
    for g in goals[2:6]:
        t0 = time.perf_counter()
        env.with_goal(g)
        te.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jf.Environment(env.free, g)
        tv.append(time.perf_counter() - t0)
    b, w = statistics.median(tb), statistics.median(tw)
    out = dict(map=name, plan=plan, plan_method=base.info.plan.method, n_cells=int(base.n_cells),
               goals=len(tb), goal_cells_cut=cut,
               build_median_s=b, with_goal_median_s=w, with_goal_max_s=max(tw),
               speedup=b / w, target_20x=bool(b / w >= 20),
               env_with_goal_median_s=statistics.median(te),
               env_revalidate_median_s=statistics.median(tv))
    print(f"{name} ({plan}): {out['n_cells']} cells, build {b * 1e3:.1f} ms, with_goal {w * 1e3:.2f} ms "
          f"({out['speedup']:.1f}x), {cut}/{len(tb)} goals cut a goal cell", file=sys.stderr)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--goals", type=int, default=24, help="goals per map (24)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plans", nargs="+", default=["auto", "dijkstra"],
                    help="plans to time (auto = the 2-D default, geodesic; dijkstra)")
    args = ap.parse_args(argv)
    res = dict(benchmark="bench_with_goal", command=" ".join([os.path.basename(sys.executable), *sys.argv]),
               machine=dict(jax=jax.__version__, cpu_count=os.cpu_count()), maps=[])
    for plan in args.plans:
        for kind in ("random-64-64-10", "random-64-64-20", "room-64-64-8"):
            env = jf.Environment.from_occupancy(mapf_grid(kind, args.seed))
            res["maps"].append(run(env, cell_goals(env, args.goals + 2, args.seed + 1), kind, plan))
        env = grid_map(10_000, seed=args.seed)
        goals = sample_free(env, args.goals // 2 + 2, args.seed + 2)
        res["maps"].append(run(env, goals, "grid_map(10000)", plan))
    res["all_20x"] = all(m["target_20x"] for m in res["maps"])
    for plan in args.plans:
        res[f"all_20x_{plan}"] = all(m["target_20x"] for m in res["maps"] if m["plan"] == plan)
    json.dump(res, sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
