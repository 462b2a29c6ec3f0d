"""Benchmark: jaxfield side by side with the tools a user would otherwise pick.

Prints ONE JSON object to stdout and writes a Markdown table (`--table`,
default `experiments/peers.md`); progress lines go to stderr. Every figure comes
from this one run on this one machine.

Per map (maze, clutter of 400 obstacles, floor plan, U-trap, spiral; `--maps`),
with Q start-goal queries (`--queries`, default 128; the goal is the map's goal,
the starts uniform in the free space):

* **jaxfield**: build time (median of 3 rebuilds; the first build in the
  process is reported apart), rollout compile time, steady rollout time of all Q
  queries, amortised per-query time = (build + rollout) / Q, evaluation
  throughput with location at uniform points of the map's box, success, collisions
  (shapely on every segment), path length / exact shortest path;
* **OMPL** RRTConnect + path simplification, and RRT* (asymptotically optimal,
  fixed `--rrtstar-time`), per-query solve time (median), success, collisions of
  the simplified path at the exact segments, path length ratio; the motion
  check resolution is 0.02 in map units, as the issue asks;
* **scikit-fmm**: fast marching distance-to-goal on grids of spacing 0.1 and
  0.02, then normalised gradient descent with bilinear interpolation:
  precompute time and memory, evaluation throughput of the interpolated
  gradient (numpy), success, collisions, path length ratio;
* the **exact shortest path**: visibility graph over the reflex vertices of the
  free space + start + goal (segments tested with shapely), scipy Dijkstra.

On the 10,000-vertex grid map of `bench_evaluate.py` ("triangles", >= 10^4
cells): `jaxfield.locate` vs a shapely `STRtree` query of the cell polygons, and
`evaluate` with known cells vs the floor, on 10^6 points.

The issue's targets are judged from this run alone (`targets` in the JSON, and
a second table in the Markdown).

    pip install -e .[bench]                        # ompl, scikit-fmm
    python experiments/bench_peers.py > peers.json
    python experiments/bench_peers.py --maps u_trap maze --queries 64 --points 200000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests"), HERE]

import numpy as np  # noqa: E402
import shapely  # noqa: E402
from shapely.geometry.polygon import orient  # noqa: E402
from scipy.sparse import csr_matrix  # noqa: E402
from scipy.sparse.csgraph import dijkstra  # noqa: E402
import jax  # noqa: E402

import jaxfield as jf  # noqa: E402
import maps as test_maps  # noqa: E402
from bench_evaluate import floor_blocked, floor_kernel, grid_map, timed  # noqa: E402

MAPS = {
    "maze": lambda: test_maps.maze(0),
    "clutter400": lambda: test_maps.random_clutter(0, n_obstacles=400),
    "floor_plan": lambda: test_maps.rooms_with_doors(0),
    "u_trap": test_maps.u_trap,
    "spiral": lambda: test_maps.spiral(0),
}


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ---------------------------------------------------------------- exact shortest path


def reflex_vertices(free) -> np.ndarray:
    out = []
    for p in getattr(free, "geoms", [free]):
        p = orient(p, 1.0)  # interior on the left of every ring
        for ring in [p.exterior, *p.interiors]:
            v = np.asarray(ring.coords)[:-1]
            a, b = v - np.roll(v, 1, 0), np.roll(v, -1, 0) - v
            cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
            out.append(v[cross < 0])
    return np.concatenate(out)


def _visible(free, a, b):
    """Segments a[i] -> b[i] inside the closed free space."""
    lines = shapely.linestrings(np.stack([a, b], axis=1))
    return shapely.covered_by(lines, free)


class ShortestPaths:
    """Exact shortest-path lengths to one goal: visibility graph + Dijkstra."""

    def __init__(self, free, goal):
        shapely.prepare(free)
        self.free = free
        v = np.concatenate([reflex_vertices(free), np.asarray(goal)[None]])
        n = len(v)
        i, j = np.triu_indices(n, 1)
        ok = _visible(free, v[i], v[j])
        w = np.linalg.norm(v[i] - v[j], axis=1)
        g = csr_matrix((np.r_[w[ok], w[ok]], (np.r_[i[ok], j[ok]], np.r_[j[ok], i[ok]])), (n, n))
        self.v, self.to_goal = v, dijkstra(g, indices=n - 1)

    def length(self, s):
        vis = _visible(self.free, np.repeat(s[None], len(self.v), 0), self.v)
        d = np.linalg.norm(self.v - s, axis=1) + self.to_goal
        return float(np.min(np.where(vis, d, np.inf)))


def path_stats(free, paths, goal, tol, sp_lengths):
    """success (ends within tol), collision (a segment leaves the closed free space),
    length ratio to the exact shortest path (successful paths)."""
    ok, coll, ratio = [], [], []
    for p, ex in zip(paths, sp_lengths):
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) < 2:
            ok.append(False), coll.append(False)
            continue
        reach = bool(np.linalg.norm(p[-1] - goal) <= tol)
        c = not bool(shapely.covered_by(shapely.LineString(p), free))
        ok.append(reach), coll.append(c)
        if reach and np.isfinite(ex) and ex > 0:
            ratio.append((np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
                          + np.linalg.norm(p[-1] - goal)) / ex)
    return dict(success_rate=float(np.mean(ok)), collision_rate=float(np.mean(coll)),
                length_ratio_median=float(np.median(ratio)) if ratio else None,
                length_ratio_max=float(np.max(ratio)) if ratio else None)


# ---------------------------------------------------------------------------- peers


def run_jaxfield(env, starts, sp, args):
    t0 = time.perf_counter()
    field = jf.build_field(env)
    build_first = time.perf_counter() - t0
    # the first build in a process also pays one-time JAX start-up (device and
    # transfer set-up, traced helpers); the rebuilds are what a user pays per map
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        field = jf.build_field(env)
        jax.block_until_ready(field.params.attractor)
        walls.append(time.perf_counter() - t0)
    build = float(np.median(walls))
    rng = np.random.default_rng(3)
    lo, hi = env.bounds
    pts = jax.numpy.asarray(lo + (hi - lo) * rng.random((args.points, 2)), jax.numpy.float32)
    ev = timed(lambda: jf.evaluate(field, pts), 3)
    kw = dict(dt=0.02, steps=args.steps, save_every=1)
    t0 = time.perf_counter()
    r = jf.rollout(field, starts, **kw)
    jax.block_until_ready(r.positions)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = jf.rollout(field, starts, **kw)
    jax.block_until_ready(r.positions)
    steady = time.perf_counter() - t0
    tol = 0.25 * float(field.geometry.goal_radius) * (1 + 1e-5)
    st = path_stats(env.free, list(np.asarray(r.positions, np.float64)), env.goal, tol, sp)
    q = len(starts)
    return dict(n_cells=int(field.n_cells), build_s=build, build_first_in_process_s=build_first,
                rollout_compile_s=max(0, first - steady),
                rollout_all_queries_s=steady, per_query_amortised_s=(build + steady) / q,
                eval_points_per_s=args.points / ev["median_s"], eval_compile_s=ev["compile_s"], **st)


def run_ompl(env, starts, sp, planner, time_limit, simplify, tol):
    from ompl import base as ob, geometric as og

    lo, hi = env.bounds
    space = ob.RealVectorStateSpace(2)
    b = ob.RealVectorBounds(2)
    for k in range(2):
        b.setLow(k, float(lo[k]))
        b.setHigh(k, float(hi[k]))
    space.setBounds(b)
    ss = og.SimpleSetup(space)
    free = env.free
    shapely.prepare(free)
    ss.setStateValidityChecker(lambda s: bool(shapely.contains_xy(free, s[0], s[1])))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.02 / float(space.getMaximumExtent()))
    goal = space.allocState()
    goal[0], goal[1] = float(env.goal[0]), float(env.goal[1])
    times, paths = [], []
    for s in starts:
        start = space.allocState()
        start[0], start[1] = float(s[0]), float(s[1])
        ss.clear()
        ss.setStartAndGoalStates(start, goal, tol)
        ss.setPlanner(getattr(og, planner)(si))
        t0 = time.perf_counter()
        solved = ss.solve(time_limit)
        if solved and simplify:
            ss.simplifySolution()
        times.append(time.perf_counter() - t0)
        if solved and ss.haveExactSolutionPath():
            p = ss.getSolutionPath()
            paths.append(np.array([[p.getState(i)[0], p.getState(i)[1]]
                                   for i in range(p.getStateCount())]))
        else:
            paths.append(np.zeros((0, 2)))
    return dict(planner=planner, simplify=simplify, time_limit_s=time_limit,
                solve_median_s=float(np.median(times)), solve_p90_s=float(np.quantile(times, 0.9)),
                **path_stats(free, paths, env.goal, tol * (1 + 1e-6), sp))


def bilinear_grad(gx, gy, lo, h, p):
    """Bilinear interpolation of the gradient grids at points p (N, 2) (numpy)."""
    f = (p - lo) / h
    i = np.clip(np.floor(f).astype(np.int64), 0, np.array(gx.shape) - 2)
    t = f - i
    out = []
    for g in (gx, gy):
        a, b = g[i[:, 0], i[:, 1]], g[i[:, 0] + 1, i[:, 1]]
        c, d = g[i[:, 0], i[:, 1] + 1], g[i[:, 0] + 1, i[:, 1] + 1]
        out.append((a * (1 - t[:, 0]) + b * t[:, 0]) * (1 - t[:, 1])
                   + (c * (1 - t[:, 0]) + d * t[:, 0]) * t[:, 1])
    return np.stack(out, 1)


def run_fmm(env, starts, sp, h, args, tol):
    import skfmm

    lo, hi = env.bounds
    xs = np.arange(lo[0], hi[0] + h, h)
    ys = np.arange(lo[1], hi[1] + h, h)
    t0 = time.perf_counter()
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    obst = ~shapely.contains_xy(env.free, X, Y)
    phi = np.ma.MaskedArray(np.hypot(X - env.goal[0], Y - env.goal[1]) - h, obst)
    dist = skfmm.distance(phi, dx=h)
    d = np.ma.filled(dist, np.nanmax(dist) + 10 * h).astype(np.float32)
    gx, gy = np.gradient(d, h)
    pre = time.perf_counter() - t0
    mem = d.nbytes + gx.nbytes + gy.nbytes + obst.nbytes
    rng = np.random.default_rng(3)
    pts = lo + (hi - lo) * rng.random((args.points, 2))
    t0 = time.perf_counter()
    bilinear_grad(gx, gy, lo, h, pts)
    ev = time.perf_counter() - t0
    x = np.array(starts, np.float64)
    paths = [x.copy()]
    done = np.zeros(len(x), bool)
    for _ in range(args.steps):
        g = bilinear_grad(gx, gy, lo, h, x)
        n = np.linalg.norm(g, axis=1, keepdims=True)
        step = np.where(n > 0, g / np.where(n > 0, n, 1), 0)
        x = np.where(done[:, None], x, x - 0.02 * step)
        done |= np.linalg.norm(x - env.goal, axis=1) <= tol
        paths.append(x.copy())
        if done.all():
            break
    P = np.stack(paths, 1)
    return dict(h=h, grid=list(d.shape), precompute_s=pre, memory_mb=mem / 2**20,
                eval_points_per_s=args.points / ev,
                **path_stats(env.free, list(P), env.goal, tol * (1 + 1e-6), sp))


def location_and_floor(args):
    env = grid_map(10_000, seed=0)
    field = jf.build_field(env, method="triangles")
    cx = field.info.complex
    from bench_evaluate import eval_points

    pts, cells, _ = eval_points(env, field, args.points, 1)
    host = np.asarray(pts, np.float64)
    tree = shapely.STRtree(cx.polygons())
    t0 = time.perf_counter()
    geoms = shapely.points(host)
    pi, ci = tree.query(geoms, predicate="intersects")
    shp = time.perf_counter() - t0
    loc = timed(lambda: jf.locate(field, pts), 3)
    ev = timed(lambda: jf.evaluate(field, pts), 3)
    kn = timed(lambda: jf.evaluate(field, pts, cells=cells), 3)
    fl = timed(lambda: floor_blocked(field.geometry.normals, field.geometry.offsets, pts, cells), 3)
    fl1 = timed(lambda: floor_kernel(field.geometry.normals, field.geometry.offsets, pts, cells), 3)
    n = args.points
    return dict(map="grid_map(10000) triangles", n_cells=int(field.n_cells), n_points=n,
                shapely_strtree_points_per_s=n / shp,
                jaxfield_locate_points_per_s=n / loc["median_s"],
                jaxfield_locate_plus_evaluate_points_per_s=n / ev["median_s"],
                locate_speedup_over_shapely=shp / loc["median_s"],
                located_evaluate_speedup_over_shapely_locate_only=shp / ev["median_s"],
                known_cells_points_per_s=n / kn["median_s"], floor_points_per_s=n / fl["median_s"],
                ratio_known_to_floor=kn["median_s"] / fl["median_s"],
                floor_one_vmap_points_per_s=n / fl1["median_s"],
                ratio_known_to_floor_one_vmap=kn["median_s"] / fl1["median_s"],
                compile_s=dict(locate=loc["compile_s"], evaluate=ev["compile_s"]))


def table(res) -> str:
    rows = ["| map | tool | precompute / build | per query | success | collisions | length / shortest |",
            "|---|---|---|---|---|---|---|"]
    f = lambda x, k=3: "-" if x is None else f"{x:.{k}g}"  # noqa: E731
    for name, m in res["maps"].items():
        j = m["jaxfield"]
        rows.append(f"| {name} | jaxfield ({j['n_cells']} cells) | {f(j['build_s'])} s "
                    f"(+ compile {f(j['rollout_compile_s'], 2)} s) | {f(j['per_query_amortised_s'])} s "
                    f"amortised; {f(j['eval_points_per_s'] / 1e6)} Mpt/s eval | "
                    f"{j['success_rate']:.2f} | {j['collision_rate']:.2f} | "
                    f"{f(j['length_ratio_median'])} |")
        for o in m.get("ompl", []):
            rows.append(f"| {name} | OMPL {o['planner']}{' + simplify' if o['simplify'] else ''} | - "
                        f"| {f(o['solve_median_s'])} s median | {o['success_rate']:.2f} | "
                        f"{o['collision_rate']:.2f} | {f(o['length_ratio_median'])} |")
        for s in m.get("fmm", []):
            rows.append(f"| {name} | scikit-fmm h={s['h']} | {f(s['precompute_s'])} s, "
                        f"{f(s['memory_mb'])} MB | {f(s['eval_points_per_s'] / 1e6)} Mpt/s eval | "
                        f"{s['success_rate']:.2f} | {s['collision_rate']:.2f} | "
                        f"{f(s['length_ratio_median'])} |")
    loc = res.get("location")
    if loc:
        rows += ["", f"Location on {loc['map']} ({loc['n_cells']} cells, {loc['n_points']} points): "
                 f"shapely STRtree {loc['shapely_strtree_points_per_s'] / 1e6:.2f} M/s, "
                 f"jaxfield.locate {loc['jaxfield_locate_points_per_s'] / 1e6:.2f} M/s "
                 f"({loc['locate_speedup_over_shapely']:.1f}x), locate + evaluate "
                 f"{loc['jaxfield_locate_plus_evaluate_points_per_s'] / 1e6:.2f} M/s; known cells "
                 f"{loc['known_cells_points_per_s'] / 1e6:.2f} M/s vs floor "
                 f"{loc['floor_points_per_s'] / 1e6:.2f} M/s (ratio {loc['ratio_known_to_floor']:.2f}; "
                 f"{loc['ratio_known_to_floor_one_vmap']:.2f} against the floor as one vmap, "
                 f"{loc['floor_one_vmap_points_per_s'] / 1e6:.2f} M/s)."]
    return "\n".join(rows) + "\n"


def targets(res) -> dict:
    """Issue 4's targets, each as measured / wanted / met, from this run only."""
    out = {}
    for name, m in res["maps"].items():
        j, t = m["jaxfield"], {}
        rrt = [o for o in m.get("ompl", []) if o["planner"] == "RRTConnect"]
        if rrt:
            t["per_query_below_rrtconnect"] = (j["per_query_amortised_s"], rrt[0]["solve_median_s"],
                                               j["per_query_amortised_s"] < rrt[0]["solve_median_s"])
        t["success_100pct"] = (j["success_rate"], 1.0, j["success_rate"] == 1.0)
        t["no_collision"] = (j["collision_rate"], 0.0, j["collision_rate"] == 0.0)
        fine = [s for s in m.get("fmm", []) if s["h"] == 0.02]
        if fine:
            s = fine[0]
            t["eval_ge_fmm_h002"] = (j["eval_points_per_s"], s["eval_points_per_s"],
                                     j["eval_points_per_s"] >= s["eval_points_per_s"])
            t["build_5x_faster_than_fmm_h002"] = (j["build_s"], s["precompute_s"] / 5,
                                                  j["build_s"] * 5 <= s["precompute_s"])
        out[name] = t
    loc = res.get("location")
    if loc:
        out["location"] = {
            "known_cells_ge_15M": (loc["known_cells_points_per_s"], 15e6, loc["known_cells_points_per_s"] >= 15e6),
            "known_to_floor_le_1.3": (loc["ratio_known_to_floor"], 1.3, loc["ratio_known_to_floor"] <= 1.3),
            "locate_plus_eval_ge_5M": (loc["jaxfield_locate_plus_evaluate_points_per_s"], 5e6,
                                       loc["jaxfield_locate_plus_evaluate_points_per_s"] >= 5e6),
            "locate_10x_shapely": (loc["locate_speedup_over_shapely"], 10.0, loc["locate_speedup_over_shapely"] >= 10),
        }
    return out


def targets_table(t) -> str:
    rows = ["| where | target | measured | wanted | met |", "|---|---|---|---|---|"]
    for where, d in t.items():
        for k, (got, want, ok) in d.items():
            rows.append(f"| {where} | {k} | {got:.4g} | {want:.4g} | {'yes' if ok else '**no**'} |")
    return "\n".join(rows) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--maps", nargs="*", default=list(MAPS))
    ap.add_argument("--queries", type=int, default=128)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--rrt-time", type=float, default=1.0)
    ap.add_argument("--rrtstar-time", type=float, default=0.25)
    ap.add_argument("--ompl-queries", type=int, default=None, help="OMPL queries (default all)")
    ap.add_argument("--no-ompl", action="store_true")
    ap.add_argument("--no-fmm", action="store_true")
    ap.add_argument("--no-location", action="store_true")
    ap.add_argument("--table", default=os.path.join(HERE, "peers.md"))
    args = ap.parse_args(argv)
    res = dict(benchmark="bench_peers", command=" ".join([os.path.basename(sys.executable), *sys.argv]),
               machine=dict(jax=jax.__version__, cpu_count=os.cpu_count()), maps={})
    for name in args.maps:
        env = MAPS[name]()
        starts = test_maps.sample_free(env, args.queries, 11)
        t0 = time.perf_counter()
        sp = ShortestPaths(env.free, env.goal)
        sp_len = np.array([sp.length(s) for s in starts])
        m = dict(shortest_path_s=time.perf_counter() - t0, n_reflex=int(len(sp.v) - 1))
        log(f"{name}: shortest paths in {m['shortest_path_s']:.2f} s")
        m["jaxfield"] = run_jaxfield(env, starts, sp_len, args)
        log(f"  jaxfield {m['jaxfield']}")
        tol = 0.25 * float(jf.build_field(env).geometry.goal_radius)
        if not args.no_ompl:
            qo = starts[: args.ompl_queries]
            m["ompl"] = [run_ompl(env, qo, sp_len, "RRTConnect", args.rrt_time, True, tol),
                         run_ompl(env, qo, sp_len, "RRTstar", args.rrtstar_time, False, tol)]
            log(f"  ompl {m['ompl']}")
        if not args.no_fmm:
            m["fmm"] = [run_fmm(env, starts, sp_len, h, args, tol) for h in (0.1, 0.02)]
            log(f"  fmm {m['fmm']}")
        res["maps"][name] = m
    if not args.no_location:
        res["location"] = location_and_floor(args)
        log(f"location {res['location']}")
    res["targets"] = targets(res)
    md = table(res) + "\n" + targets_table(res["targets"])
    with open(args.table, "w") as fh:
        fh.write(f"`{res['command']}`\n\n" + md)
    json.dump(res, sys.stdout, indent=2, default=float)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
