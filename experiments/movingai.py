"""A MovingAI scenario file answered by jaxfield and by the grid's own planners.

    python experiments/movingai.py MAP SCEN [--queries N] [--out result.json]
    python experiments/movingai.py tests/data/movingai_small.map tests/data/movingai_small.scen
    python experiments/movingai.py --generate random-64-64-20 --dir /tmp/maps   # writes MAP + SCEN

Prints ONE JSON object (progress on stderr). The map is loaded with
`jf.load_environment(MAP, components="all")` and the scenario with
`jf.load_scenarios(SCEN, env)` (starts and goals at cell centres, world units of
the map: one unit per cell for a `.map`). Queries are grouped by goal, in file
order. Every figure below comes from this one run:

* **jaxfield**: one `build_field` for the first goal, then per goal one
  `field.with_goal(goal)` and one `rollout` of that goal's starts (padded to a
  fixed batch so that one compilation serves every goal whose field has the same
  shapes; a goal that lies on a cell face cuts a goal cell, changes the cell
  count and compiles anew). Time per query = (build + with_goal + rollout) / N,
  reported with compilation (`per_query_s`) and warm (`per_query_warm_s`: every
  rollout that compiled is run again and its second time counted), plus the
  with_goal / full-build speedup measured on the first `--compare-builds` goals
  (median of the warm full builds vs median with_goal).
* **A\\* on the 8-connected grid** (`pyastar2d`, a C++ A*; diagonal moves cost 1
  like straight ones in that package and may cut corners, so its paths are not
  octile-optimal): per query.
* **Dijkstra, octile, no corner cutting** (scipy.sparse.csgraph on the grid
  graph, the scenario's own metric): one search per goal, paths from the
  predecessors; its lengths must equal the file's optimal lengths (`max_abs_diff`).
* **scikit-fmm on the grid itself** (cell centres as nodes, blocked cells masked,
  h = resolution): one fast-marching solve per goal, then normalised gradient
  descent with bilinear interpolation from that goal's starts.

Per method: success (the path ends within `--goal-tol` cells of the goal and
never enters a blocked cell), collisions (a saved state or a straight chord
between consecutive states enters the interior of a blocked cell, or leaves the
grid: shapely `covered_by` on the exact union of the free cells), and path
length / the scenario's optimal octile length over the successful queries
(median, 90th percentile, fraction below 1: an any-angle path may beat the
octile optimum). For jaxfield also the chords outside its own (conservative)
free space `env.free`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
import warnings

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.dirname(HERE), HERE]

import numpy as np  # noqa: E402
import shapely  # noqa: E402

import jax  # noqa: E402
import jaxfield as jf  # noqa: E402
from _occupancy_maps import octile_graph  # noqa: E402
from bench_peers import descend  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ------------------------------------------------------------------ grid graph


# ------------------------------------------------------------------ generated maps


def generate(kind: str, out_dir: str, goals: int = 16, per_goal: int = 16, seed: int = 0):
    """Write a seeded MAPF-benchmark-style map and a scenario file with `goals` goals
    of `per_goal` starts each: `random-H-W-P` (P % of the cells blocked at random) or
    `room-H-W-S` (rooms of S x S cells, one-cell walls, a one-cell door in each wall
    between two rooms, as in the MAPF `room-64-64-8` maps)."""
    from scipy import ndimage
    from scipy.sparse.csgraph import dijkstra

    from _occupancy_maps import rooms_and_clutter, write_movingai

    name, h, w, p = kind.split("-")
    h, w, p = int(h), int(w), int(p)
    rng = np.random.default_rng(seed)
    if name == "random":
        occ = rng.random((h, w)) < p / 100.0
    elif name == "room":
        occ, _ = rooms_and_clutter(h + 2, w + 2, room=p + 1, wall=1, door=1, boxes=0, pillars=0,
                                   seed=seed)
        occ = occ[1:-1, 1:-1]
    else:
        raise SystemExit(f"--generate: unknown kind {kind!r} (random-H-W-P or room-H-W-S)")
    os.makedirs(out_dir, exist_ok=True)
    map_path = os.path.join(out_dir, f"{kind}.map")
    write_movingai(map_path, occ)
    free = ~occ
    lab, _ = ndimage.label(free)
    big = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    cells = np.argwhere(lab == big)
    graph = octile_graph(free)
    lines = ["version 1"]
    for gr, gc in cells[rng.choice(len(cells), goals, replace=False)]:
        d = dijkstra(graph, indices=gr * w + gc).reshape(h, w)
        for sr, sc in cells[rng.choice(len(cells), per_goal, replace=False)]:
            if (sr, sc) == (gr, gc):
                continue
            lines.append(f"{int(d[sr, sc] // 4)}\t{kind}.map\t{w}\t{h}\t{sc}\t{sr}\t{gc}\t{gr}\t"
                         f"{d[sr, sc]:.8f}")
    scen_path = os.path.join(out_dir, f"{kind}.scen")
    with open(scen_path, "w", encoding="ascii") as fh:
        fh.write("\n".join(lines) + "\n")
    return map_path, scen_path


# ------------------------------------------------------------------ path statistics


def path_stats(paths, goals, optimal, free_exact, tol, *, own_free=None) -> dict:
    """Success, collisions and length ratios of `paths` (list of (T, 2) arrays)."""
    n = len(paths)
    ok = np.zeros(n, bool)
    coll = np.zeros(n, bool)
    own = np.zeros(n, bool)
    length = np.full(n, np.nan)
    for i, p in enumerate(paths):
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) == 0:
            continue
        if len(p) == 1:
            p = np.concatenate([p, p])
        line = shapely.LineString(p)
        coll[i] = not shapely.covered_by(line, free_exact)
        if own_free is not None:
            own[i] = not shapely.covered_by(line, own_free)
        end = float(np.linalg.norm(p[-1] - goals[i]))
        ok[i] = end <= tol and not coll[i]
        length[i] = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) + end
    ratio = length[ok] / optimal[ok]
    out = dict(
        queries=n,
        success_rate=float(ok.mean()) if n else None,
        collision_rate=float(coll.mean()) if n else None,
        length_ratio_median=float(np.median(ratio)) if ratio.size else None,
        length_ratio_p90=float(np.quantile(ratio, 0.9)) if ratio.size else None,
        length_ratio_below_1=float(np.mean(ratio < 1.0 - 1e-9)) if ratio.size else None,
    )
    if own_free is not None:
        out["outside_own_free_space_rate"] = float(own.mean()) if n else None
    return out


# ------------------------------------------------------------------ jaxfield


def _shape_key(field):
    return tuple(x.shape for x in jax.tree_util.tree_leaves((field.geometry, field.params)))


def run_jaxfield(env, groups, sc, args, free_exact):
    res = env.grid.resolution
    dt = args.dt * res
    opt_max = float(sc.optimal.max())
    steps = int(math.ceil(args.length_factor * opt_max / dt / args.save_every)) * args.save_every
    tol = args.goal_tol * res
    batch = max(len(q) for _, q in groups)
    # one padded size for every goal (at least 8: a rollout of a single trajectory
    # runs ~100x slower than of 8, measured, jax 0.10.2 CPU)
    batch = max(8, 1 << (batch - 1).bit_length())
    kw = dict(dt=dt, steps=steps, save_every=args.save_every, goal_tol=tol)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jf.UnreachableCellsWarning)
        t0 = time.perf_counter()
        base = jf.build_field(env, goal=groups[0][0])
        build_first = time.perf_counter() - t0
        builds = []
        for g, _ in groups[1: 1 + args.compare_builds]:
            t0 = time.perf_counter()
            jf.build_field(env, goal=g)
            builds.append(time.perf_counter() - t0)
        seen = set()
        paths = [None] * len(sc)
        t_goal, t_roll, t_roll_warm, splits, compiles = [], [], [], 0, 0
        cells = []
        for k, (g, q) in enumerate(groups):
            t0 = time.perf_counter()
            field = base.with_goal(g)
            t_goal.append(time.perf_counter() - t0)
            splits += bool(field.info.options["goal_split"]["split"])
            cells.append(int(field.n_cells))
            starts = sc.starts[q]
            pad = np.concatenate([starts, np.repeat(starts[:1], batch - len(q), 0)])
            t0 = time.perf_counter()
            r = jf.rollout(field, pad, **kw)
            jax.block_until_ready(r.positions)
            first = time.perf_counter() - t0
            key = _shape_key(field)
            if key not in seen:
                seen.add(key)
                compiles += 1
                t0 = time.perf_counter()
                r = jf.rollout(field, pad, **kw)
                jax.block_until_ready(r.positions)
                warm = time.perf_counter() - t0
            else:
                warm = first
            t_roll.append(first)
            t_roll_warm.append(warm)
            pos = np.asarray(r.positions, np.float64)
            for i, qi in enumerate(q):
                paths[qi] = pos[i]
            if (k + 1) % max(1, len(groups) // 10) == 0:
                log(f"  jaxfield: {k + 1}/{len(groups)} goals")
    n = len(sc)
    total = build_first + sum(t_goal) + sum(t_roll)
    warm_total = build_first + sum(t_goal) + sum(t_roll_warm)
    st = path_stats(paths, sc.goals, sc.optimal, free_exact, tol, own_free=env.free)
    return dict(
        n_cells_first=int(base.n_cells), n_cells_range=[min(cells), max(cells)],
        goals=len(groups), goal_cells_cut=splits, distinct_shapes_compiled=compiles,
        dt=dt, steps=steps, save_every=args.save_every, batch=batch,
        build_first_s=build_first,
        build_warm_median_s=float(np.median(builds)) if builds else None,
        with_goal_median_s=float(np.median(t_goal)), with_goal_max_s=float(np.max(t_goal)),
        with_goal_speedup_over_build=(float(np.median(builds)) / float(np.median(t_goal))
                                      if builds else None),
        rollout_total_s=float(sum(t_roll)), rollout_warm_total_s=float(sum(t_roll_warm)),
        per_query_s=total / n, per_query_warm_s=warm_total / n, **st)


# ------------------------------------------------------------------ peers


def cell_paths_to_world(grid, rc_paths):
    return [grid.cell_centers(p[:, 0], p[:, 1]) for p in rc_paths]


def run_astar(grid, sc, free_exact, tol):
    import pyastar2d

    weights = np.where(grid.free, 1.0, np.inf).astype(np.float32)
    times, rc = [], []
    for (sx, sy), (gx, gy) in zip(sc.start_cells, sc.goal_cells):
        t0 = time.perf_counter()
        p = pyastar2d.astar_path(weights, (int(sy), int(sx)), (int(gy), int(gx)), allow_diagonal=True)
        times.append(time.perf_counter() - t0)
        rc.append(np.zeros((0, 2), int) if p is None else np.asarray(p))
    paths = cell_paths_to_world(grid, rc)
    return dict(tool="pyastar2d " + getattr(pyastar2d, "__version__", ""),
                per_query_median_s=float(np.median(times)), per_query_s=float(np.mean(times)),
                **path_stats(paths, sc.goals, sc.optimal, free_exact, tol))


def run_dijkstra(grid, groups, sc, free_exact, tol):
    from scipy.sparse.csgraph import dijkstra

    h, w = grid.shape
    t0 = time.perf_counter()
    graph = octile_graph(grid.free)
    t_graph = time.perf_counter() - t0
    rc = [None] * len(sc)
    lengths = np.full(len(sc), np.nan)
    t_all = t_graph
    for g, q in groups:
        gx, gy = sc.goal_cells[q[0]]
        t0 = time.perf_counter()
        dist, pred = dijkstra(graph, indices=int(gy) * w + int(gx), return_predecessors=True)
        for qi in q:
            sx, sy = sc.start_cells[qi]
            v = int(sy) * w + int(sx)
            lengths[qi] = dist[v]
            path = [v]
            while pred[v] >= 0:
                v = int(pred[v])
                path.append(v)
            rc[qi] = np.stack(np.divmod(np.asarray(path), w), 1)
        t_all += time.perf_counter() - t0
    paths = cell_paths_to_world(grid, rc)
    diff = np.abs(lengths * grid.resolution - sc.optimal)
    return dict(tool="scipy.sparse.csgraph.dijkstra", graph_s=t_graph, per_query_s=t_all / len(sc),
                optimal_max_abs_diff=float(np.nanmax(diff)),
                **path_stats(paths, sc.goals, sc.optimal, free_exact, tol))


def _bilinear(g, f):
    """Bilinear interpolation of the node array g (H', W') at fractional node coords f."""
    i = np.clip(np.floor(f).astype(np.int64), 0, np.array(g.shape) - 2)
    t = np.clip(f - i, 0.0, 1.0)
    a, b = g[i[:, 0], i[:, 1]], g[i[:, 0] + 1, i[:, 1]]
    c, d = g[i[:, 0], i[:, 1] + 1], g[i[:, 0] + 1, i[:, 1] + 1]
    return (a * (1 - t[:, 0]) + b * t[:, 0]) * (1 - t[:, 1]) + (c * (1 - t[:, 0]) + d * t[:, 0]) * t[:, 1]


def masked_gradient(d: np.ndarray, free: np.ndarray, h: float):
    """Gradient of `d` on the nodes, from free neighbours only: central differences
    where both neighbours along an axis are free, one-sided where one is, 0 where
    none is (`np.gradient` of a distance filled into the obstacles would point away
    from every wall and stall the descent there)."""
    out = []
    for axis in (0, 1):
        dd = np.moveaxis(d, axis, 0)
        ff = np.moveaxis(free, axis, 0)
        fwd = np.zeros_like(dd)
        bwd = np.zeros_like(dd)
        okf = np.zeros(ff.shape, bool)
        okb = np.zeros(ff.shape, bool)
        fwd[:-1] = (dd[1:] - dd[:-1]) / h
        okf[:-1] = ff[1:] & ff[:-1]
        bwd[1:] = (dd[1:] - dd[:-1]) / h
        okb[1:] = ff[1:] & ff[:-1]
        g = np.where(okf & okb, 0.5 * (fwd + bwd), np.where(okf, fwd, np.where(okb, bwd, 0.0)))
        out.append(np.moveaxis(g, 0, axis))
    return out


def run_fmm(grid, groups, sc, free_exact, tol, dt, steps, refine: int = 1):
    """scikit-fmm on the grid itself (`refine` = 1: node (i, j) = centre of column i,
    row j from the bottom; `refine` = k: each cell split into k x k nodes, h =
    resolution / k), blocked cells masked; descent on the normalised gradient."""
    import skfmm

    res = grid.resolution
    h = res / refine
    free = np.flipud(grid.free).T  # [i = column, j = row from the bottom]
    free = np.kron(free, np.ones((refine, refine), dtype=bool)) if refine > 1 else free
    x0, y0 = grid.origin[:2]
    if grid.origin[2] != 0.0:
        raise SystemExit("scikit-fmm peer: maps with yaw are not supported here")
    org = np.array([x0, y0])
    ij = np.stack(np.meshgrid(np.arange(free.shape[0]), np.arange(free.shape[1]), indexing="ij"), -1)
    centre = org + h * (ij + 0.5)
    paths = [None] * len(sc)
    t_all = 0.0
    for g, q in groups:
        t0 = time.perf_counter()
        phi = np.ma.MaskedArray(np.hypot(centre[..., 0] - g[0], centre[..., 1] - g[1]) - 0.5 * res, ~free)
        dist = skfmm.distance(phi, dx=h)
        gx, gy = masked_gradient(np.ma.filled(dist, 0.0), free, h)

        def grad(x, gx=gx, gy=gy):
            f = (x - org) / h - 0.5
            return np.stack([_bilinear(gx, f), _bilinear(gy, f)], 1)

        P, _ = descend(grad, sc.starts[q], g, dt, steps, tol)
        t_all += time.perf_counter() - t0
        for i, qi in enumerate(q):
            paths[qi] = P[i]
    return dict(tool="scikit-fmm", h=h, nodes=list(free.shape), per_query_s=t_all / len(sc),
                **path_stats(paths, sc.goals, sc.optimal, free_exact, tol))


# ------------------------------------------------------------------ main


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("map", nargs="?")
    ap.add_argument("scen", nargs="?")
    ap.add_argument("--queries", type=int, default=None, help="first N queries (default all)")
    ap.add_argument("--dt", type=float, default=0.1, help="rollout step, in cells (0.1)")
    ap.add_argument("--save-every", type=int, default=4)
    ap.add_argument("--length-factor", type=float, default=2.5,
                    help="steps = factor * longest optimal length / dt (2.5)")
    ap.add_argument("--goal-tol", type=float, default=0.25, help="success radius, in cells (0.25)")
    ap.add_argument("--compare-builds", type=int, default=5,
                    help="full builds timed for the with_goal speedup (5)")
    ap.add_argument("--no-astar", action="store_true")
    ap.add_argument("--no-fmm", action="store_true")
    ap.add_argument("--fmm-refine", type=int, nargs="*", default=[1, 4],
                    help="scikit-fmm nodes per cell and axis (1 = the grid itself; default 1 4)")
    ap.add_argument("--no-dijkstra", action="store_true")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--generate", default=None, metavar="KIND",
                    help="write a map + scenario (random-H-W-P, room-H-W-S) and run on them")
    ap.add_argument("--dir", default=os.path.join(HERE, "results", "maps"))
    ap.add_argument("--goals", type=int, default=16, help="goals of a generated scenario")
    ap.add_argument("--per-goal", type=int, default=16, help="starts per goal of a generated scenario")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.generate:
        args.map, args.scen = generate(args.generate, args.dir, args.goals, args.per_goal, args.seed)
        log(f"wrote {args.map} and {args.scen}")
    if not (args.map and args.scen):
        ap.error("give MAP and SCEN, or --generate KIND")

    t0 = time.perf_counter()
    env = jf.load_environment(args.map, components="all")
    t_env = time.perf_counter() - t0
    sc = jf.load_scenarios(args.scen, env)
    if args.queries:
        sc = sc.subset(np.arange(min(args.queries, len(sc))))
    grid = env.grid
    free_exact = grid.free_space(components="all")
    shapely.prepare(free_exact)
    # queries grouped by goal, groups in order of first appearance
    order, groups = {}, []
    for i, gc in enumerate(map(tuple, sc.goal_cells)):
        if gc not in order:
            order[gc] = len(groups)
            groups.append((sc.goals[i], []))
        groups[order[gc]][1].append(i)
    groups = [(g, np.asarray(q)) for g, q in groups]
    log(f"{args.map}: {grid.shape[1]} x {grid.shape[0]} cells, {len(sc)} queries, {len(groups)} goals")
    res = grid.resolution
    tol = args.goal_tol * res
    out = dict(benchmark="movingai", command=" ".join([os.path.basename(sys.executable), *sys.argv]),
               map=os.path.basename(args.map), scen=os.path.basename(args.scen),
               grid=[int(grid.shape[1]), int(grid.shape[0])], resolution=res,
               free_cells=int(grid.free.sum()), queries=len(sc), goals=len(groups),
               queries_per_goal_median=float(np.median([len(q) for _, q in groups])),
               environment_s=t_env,
               env_vertices=int(shapely.get_num_coordinates(env.free)),
               machine=dict(jax=jax.__version__, backend=jax.default_backend(),
                            cpu_count=os.cpu_count(), platform=platform.platform()))
    log("jaxfield ...")
    out["jaxfield"] = run_jaxfield(env, groups, sc, args, free_exact)
    log(f"  {out['jaxfield']}")
    if not args.no_astar:
        log("A* (pyastar2d) ...")
        out["astar"] = run_astar(grid, sc, free_exact, tol)
        log(f"  {out['astar']}")
    if not args.no_dijkstra:
        log("Dijkstra octile (scipy) ...")
        out["dijkstra"] = run_dijkstra(grid, groups, sc, free_exact, tol)
        log(f"  {out['dijkstra']}")
    if not args.no_fmm:
        log("scikit-fmm ...")
        j = out["jaxfield"]
        out["fmm"] = [run_fmm(grid, groups, sc, free_exact, tol, j["dt"], j["steps"], k)
                      for k in args.fmm_refine]
        log(f"  {out['fmm']}")
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
