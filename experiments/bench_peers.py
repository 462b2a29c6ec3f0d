"""Benchmark: jaxfield side by side with the tools a user would otherwise pick.

Prints ONE JSON object to stdout (everything else that writes to stdout, OMPL's
C++ log included, is sent to stderr at the file-descriptor level) and writes a
Markdown table (`--table`, default `experiments/peers.md`); progress lines go to
stderr. Every figure comes from this one run on this one machine.

Per map (maze, clutter of 400 obstacles, floor plan, U-trap, spiral; `--maps`),
with Q start-goal queries (`--queries`, default 128; the goal is the map's goal,
the starts uniform in the free space):

* **jaxfield**: build time (median of 3 warm rebuilds; the first build in the
  process is reported apart), rollout compile time (this process never uses the
  persistent compilation cache: a new map pays it), steady rollout time of all Q
  queries, per-query time **warm** = (build + rollout) / Q and **with compile** =
  (build + compile + rollout) / Q, one query alone (warm), evaluation throughput
  with location at uniform points of the map's box, success, collisions (shapely
  on every segment), path length / exact shortest path;
* **first query in a fresh process** (`--child`, a new Python process per
  figure): jaxfield builds the field and rolls out the first start, timed from
  after the imports (which are reported apart), without the persistent cache, then
  twice with one new cache directory (the first process fills it, the second
  loads from it); each child repeats build + query warm, so `overhead_s` (first
  minus warm) is what that process paid for compilation. OMPL: the raster
  checker's set-up + RRTConnect + simplify on the same first start;
* **OMPL** (2.x Python bindings) RRTConnect + path simplification (1 s limit),
  and RRT* (asymptotically optimal, run to its time limit: 0.1 s and 1 s,
  `--rrtstar-times`), each query planned from scratch: solve time (median, mean,
  p90), success, collisions of the path at the exact segments, path length ratio;
  the motion check resolution is 0.02 in map units (OMPL's discrete motion
  validator). The state validity checker is the fastest we found the bindings to
  allow (`RasterChecker`): a 128-square bitmap of the map's box classified once
  with shapely, a byte lookup per state and `shapely.contains_xy` only in squares
  that meet the boundary, so every answer is exact; its set-up is OMPL's
  precompute. The bindings take a Python callable (or a Python subclass of
  `StateValidityChecker` / `MotionValidator`), so some Python runs per state
  whatever one does; we found no way to hand them compiled code. Measured in the
  same run on the first `--checker-queries` queries, RRTConnect with the per-state
  lambda `shapely.contains_xy` (the earlier checker) and with a vectorised Python
  `MotionValidator` (numpy + the bitmap over each whole segment: slower, most
  motions are rejected after a few states and numpy's per-call overhead
  dominates); `ompl_checkers` gives the speed-up;
* **scikit-fmm**: fast marching distance-to-goal on grids of spacing 0.1 and
  0.02, then normalised gradient descent with bilinear interpolation: precompute
  timed like our build (median of 3 warm calls, the first apart), memory,
  evaluation throughput of the interpolated gradient (numpy, median of 3 after a
  warm-up), descent of all Q queries, success, collisions, path length ratio;
* the **exact shortest path**: visibility graph over the reflex vertices of the
  free space + start + goal (segments tested with shapely), scipy Dijkstra.

On the 10,000-vertex grid map of `bench_evaluate.py` ("triangles", >= 10^4
cells): `jaxfield.locate` vs a shapely `STRtree` query of the cell polygons, and
`evaluate` with known cells vs the floor, on 10^6 points.

The issues' targets are judged from this run alone (`targets` in the JSON, and
a second table in the Markdown).

    pip install -e .[bench]                        # ompl, scikit-fmm
    python experiments/bench_peers.py > experiments/peers.json      # ~25 min on 2 cores
    python experiments/bench_peers.py --maps u_trap maze --queries 32 --points 200000
    python experiments/bench_peers.py --report experiments/peers.json   # the table only
"""

from __future__ import annotations

import time

T_START = time.perf_counter()  # the child's import time is counted from here

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402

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


def _median_of(fn, repeats=3):
    """First call, then the median of `repeats` warm calls (wall clock, blocked)."""
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(out)
    first = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        jax.block_until_ready(out)
        walls.append(time.perf_counter() - t0)
    return out, first, float(np.median(walls))


def run_jaxfield(env, starts, sp, args):
    # the first build in a process also pays one-time JAX start-up (device and
    # transfer set-up, traced helpers); the rebuilds are what a user pays per map
    field, build_first, build = _median_of(lambda: jf.build_field(env), 3)
    rng = np.random.default_rng(3)
    lo, hi = env.bounds
    pts = jax.numpy.asarray(lo + (hi - lo) * rng.random((args.points, 2)), jax.numpy.float32)
    ev = timed(lambda: jf.evaluate(field, pts), 3)
    kw = dict(dt=0.02, steps=args.steps, save_every=1)
    r, first, steady = _median_of(lambda: jf.rollout(field, starts, **kw), 1)
    compile_s = max(0.0, first - steady)
    _, first1, one = _median_of(lambda: jf.rollout(field, starts[:1], **kw).positions, 3)
    tol = 0.25 * float(field.geometry.goal_radius) * (1 + 1e-5)
    st = path_stats(env.free, list(np.asarray(r.positions, np.float64)), env.goal, tol, sp)
    q = len(starts)
    return dict(n_cells=int(field.n_cells), build_s=build, build_first_in_process_s=build_first,
                rollout_compile_s=compile_s, rollout_all_queries_s=steady,
                per_query_amortised_s=(build + steady) / q,
                per_query_amortised_incl_compile_s=(build + compile_s + steady) / q,
                one_query_warm_s=one, one_query_compile_s=max(0.0, first1 - one),
                eval_points_per_s=args.points / ev["median_s"], eval_compile_s=ev["compile_s"], **st)


# ------------------------------------------------------------------ OMPL's state checker


class RasterChecker:
    """Exact point-in-free-space test for OMPL, as fast as Python allows.

    A bitmap of `n` squares along the longer side of the map's box, each square
    classified once with shapely (vectorised): 2 = the closed square meets the
    free space's boundary (an STRtree query of the squares against the boundary);
    otherwise the square lies wholly inside (1) or wholly outside (0) the free
    space, which its centre tells (`contains_xy`). A query state in a square coded
    0 or 1 is answered by one byte lookup, in a boundary square (5-15 % of them)
    by `shapely.contains_xy`, so every answer equals `shapely.contains_xy(free, x,
    y)`. The bitmap's set-up time is OMPL's precompute in the tables.
    """

    def __init__(self, free, lo, hi, n=128):
        t0 = time.perf_counter()
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        h = float(np.max(hi - lo)) / n
        nx, ny = (int(np.ceil((hi[k] - lo[k]) / h)) + 1 for k in range(2))
        X, Y = np.meshgrid(lo[0] + h * np.arange(nx), lo[1] + h * np.arange(ny), indexing="ij")
        X, Y = X.ravel(), Y.ravel()
        shapely.prepare(free)
        code = shapely.contains_xy(free, X + h / 2, Y + h / 2).astype(np.uint8)
        # the boundary as its 2-point segments: each meets few squares
        xy = [np.asarray(r.coords) for r in shapely.get_parts(shapely.get_rings(free))]
        segs = shapely.linestrings(np.concatenate([np.stack([c[:-1], c[1:]], 1) for c in xy]))
        tree = shapely.STRtree(shapely.box(X, Y, X + h, Y + h))
        code[tree.query(segs, predicate="intersects")[1]] = 2
        self.code = code.reshape(nx, ny)
        self.flat = self.code.tobytes()  # bytes indexing: the cheapest lookup in Python
        self.free, self.lo, self.inv, self.nx, self.ny = free, lo, 1.0 / h, nx, ny
        self.x0, self.y0 = float(lo[0]), float(lo[1])
        self.setup_s = time.perf_counter() - t0
        self.boundary_fraction = float(np.mean(code == 2))

    def __call__(self, x, y) -> bool:
        i = int((x - self.x0) * self.inv)
        j = int((y - self.y0) * self.inv)
        if 0 <= i < self.nx and 0 <= j < self.ny:
            c = self.flat[i * self.ny + j]
            if c != 2:
                return c == 1
        return bool(shapely.contains_xy(self.free, x, y))

    def many(self, p) -> np.ndarray:
        """The same test for points `p (M, 2)`, vectorised (numpy + shapely)."""
        ij = np.floor((p - self.lo) * self.inv).astype(np.int64)
        inb = (ij[:, 0] >= 0) & (ij[:, 0] < self.nx) & (ij[:, 1] >= 0) & (ij[:, 1] < self.ny)
        c = np.full(len(p), 2, np.uint8)
        c[inb] = self.code[ij[inb, 0], ij[inb, 1]]
        ok = c == 1
        amb = c == 2
        if amb.any():
            ok[amb] = shapely.contains_xy(self.free, p[amb, 0], p[amb, 1])
        return ok


def _segment_validator(ob, si, raster, resolution):
    """A Python `MotionValidator` checking a whole segment in one vectorised call,
    at the states OMPL's `DiscreteMotionValidator` would test (every `resolution`
    along it, the end state included)."""

    class SegmentValidator(ob.MotionValidator):
        def checkMotion(self, s1, s2, *rest):  # noqa: N802 - OMPL's name
            a = np.array((s1[0], s1[1]))
            b = np.array((s2[0], s2[1]))
            nd = max(1, int(np.ceil(np.linalg.norm(b - a) / resolution)))
            t = np.arange(1, nd + 1) / nd
            return bool(raster.many(a + t[:, None] * (b - a)).all())

    return SegmentValidator(si)


CHECKERS = ("raster", "lambda", "segment")


def run_ompl(env, starts, sp, planner, time_limit, simplify, tol, checker="raster", raster=None,
             return_paths=False):
    """Plan each query from scratch with `planner`; `checker`: "raster" (the
    bitmap with exact fallback, `RasterChecker`), "lambda" (a per-state Python
    lambda calling `shapely.contains_xy`) or "segment" (the raster checker plus a
    vectorised Python motion validator). `return_paths`: also the paths, `(k, 2)`
    arrays (`(0, 2)` where no exact solution was found), under "paths"."""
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
    setup = 0.0
    if checker == "lambda":
        ss.setStateValidityChecker(lambda s: bool(shapely.contains_xy(free, s[0], s[1])))
    else:
        if raster is None:
            raster = RasterChecker(free, lo, hi)
            setup = raster.setup_s
        ss.setStateValidityChecker(lambda s: raster(s[0], s[1]))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.02 / float(space.getMaximumExtent()))
    if checker == "segment":
        mv = _segment_validator(ob, si, raster, 0.02)
        si.setMotionValidator(mv)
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
    q = len(starts)
    extra = dict(paths=paths) if return_paths else {}
    return dict(**extra, planner=planner, simplify=simplify, time_limit_s=time_limit, checker=checker,
                n_queries=q, setup_s=setup, solve_times_s=[float(t) for t in times],
                solve_median_s=float(np.median(times)), solve_mean_s=float(np.mean(times)),
                solve_p90_s=float(np.quantile(times, 0.9)),
                per_query_amortised_incl_setup_s=(setup + float(np.sum(times))) / q,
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


def descend(grad, starts, goal, step, steps, tol):
    """Normalised gradient descent `x <- x - step grad(x) / |grad(x)|` from `starts
    (N, 2)` for at most `steps` steps; a row stops within `tol` of `goal`. Returns
    the states `(N, T, 2)` (stopped rows repeat their last state) and `reached (N,)`."""
    x = np.array(starts, np.float64)
    done = np.linalg.norm(x - goal, axis=1) <= tol
    paths = [x.copy()]
    for _ in range(steps):
        g = grad(x)
        n = np.linalg.norm(g, axis=1, keepdims=True)
        unit = np.where(n > 0, g / np.where(n > 0, n, 1), 0)
        x = np.where(done[:, None], x, x - step * unit)
        done |= np.linalg.norm(x - goal, axis=1) <= tol
        paths.append(x.copy())
        if done.all():
            break
    return np.stack(paths, 1), done


def fmm_precompute(env, h):
    """Distance-to-goal by fast marching on a grid of spacing h, and its gradient."""
    import skfmm

    lo, hi = env.bounds
    xs = np.arange(lo[0], hi[0] + h, h)
    ys = np.arange(lo[1], hi[1] + h, h)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    obst = ~shapely.contains_xy(env.free, X, Y)
    phi = np.ma.MaskedArray(np.hypot(X - env.goal[0], Y - env.goal[1]) - h, obst)
    dist = skfmm.distance(phi, dx=h)
    d = np.ma.filled(dist, np.nanmax(dist) + 10 * h).astype(np.float32)
    gx, gy = np.gradient(d, h)
    return d, gx, gy, obst


def run_fmm(env, starts, sp, h, args, tol):
    lo, hi = env.bounds
    # timed like our build: the first call apart, then the median of 3 warm calls
    (d, gx, gy, obst), pre_first, pre = _median_of(lambda: fmm_precompute(env, h), 3)
    mem = d.nbytes + gx.nbytes + gy.nbytes + obst.nbytes
    rng = np.random.default_rng(3)
    pts = lo + (hi - lo) * rng.random((args.points, 2))
    _, ev_first, ev = _median_of(lambda: bilinear_grad(gx, gy, lo, h, pts), 3)
    t0 = time.perf_counter()
    P, _ = descend(lambda x: bilinear_grad(gx, gy, lo, h, x), starts, env.goal, 0.02,
                   args.steps, tol)
    descent = time.perf_counter() - t0
    q = len(starts)
    return dict(h=h, grid=list(d.shape), precompute_s=pre, precompute_first_s=pre_first,
                memory_mb=mem / 2**20, eval_points_per_s=args.points / ev,
                eval_first_points_per_s=args.points / ev_first,
                descent_all_queries_s=descent, per_query_amortised_s=(pre + descent) / q,
                **path_stats(env.free, list(P), env.goal, tol * (1 + 1e-6), sp))


# ----------------------------------------------------- first query in a fresh process


def child(args) -> dict:
    """Inside a fresh process (`--child`): the first query's latency on one map.

    `jaxfield`: build the field, then roll out the first start (the same
    arguments as the batched rollout), each blocked and timed; the persistent
    compilation cache is off unless `--child-cache DIR` is given. `ompl`: the
    raster checker's set-up, then RRTConnect + simplify on the first start.
    Map construction (tests/maps.py) is not counted; imports are reported apart.
    """
    import_s = time.perf_counter() - T_START
    env = MAPS[args.child_map]()
    start = test_maps.sample_free(env, args.queries, 11)[:1]
    if args.child == "ompl":
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        tol = 0.25 * float(jf.build_field(env).geometry.goal_radius)
        t0 = time.perf_counter()
        o = run_ompl(env, start, np.array([np.inf]), "RRTConnect", args.rrt_time, True, tol)
        total = time.perf_counter() - t0
        return dict(tool="ompl", import_s=import_s, setup_s=o["setup_s"],
                    first_query_s=o["solve_median_s"], latency_s=total, success=o["success_rate"])
    from jaxfield._cache import enable_compilation_cache

    cache = enable_compilation_cache(args.child_cache) if args.child_cache else None
    walls = []
    for _ in range(2):  # the first time, then the same again warm (this process)
        t0 = time.perf_counter()
        field = jf.build_field(env)
        jax.block_until_ready(field.params.attractor)
        t1 = time.perf_counter()
        r = jf.rollout(field, start, dt=0.02, steps=args.steps, save_every=1)
        jax.block_until_ready(r.positions)
        walls.append((t1 - t0, time.perf_counter() - t1))
    (b0, q0), (b1, q1) = walls
    return dict(tool="jaxfield", cache=str(cache) if cache else None, import_s=import_s,
                build_s=b0, first_query_s=q0, latency_s=b0 + q0, build_again_s=b1,
                query_again_s=q1, overhead_s=max(0.0, b0 + q0 - b1 - q1),
                reached=bool(np.asarray(r.reached)[0]))


def fresh_process(name, args, kind, cache=None) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--child", kind, "--child-map", name,
           "--queries", str(args.queries), "--steps", str(args.steps),
           "--rrt-time", str(args.rrt_time)]
    if cache:
        cmd += ["--child-cache", cache]
    env = dict(os.environ)
    for k in ("JAXFIELD_NO_CACHE", "JAXFIELD_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR"):
        env.pop(k, None)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(p.stderr[-2000:])
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = wall
    return out


def first_queries(name, args) -> dict:
    """jaxfield without the cache, then twice with one new cache directory (the
    first fills it, the second reads it); OMPL once."""
    out = {"jaxfield_no_cache": fresh_process(name, args, "jaxfield")}
    with tempfile.TemporaryDirectory() as tmp:
        out["jaxfield_cache_first_process"] = fresh_process(name, args, "jaxfield", tmp)
        out["jaxfield_cache_second_process"] = fresh_process(name, args, "jaxfield", tmp)
    if not args.no_ompl:
        out["ompl"] = fresh_process(name, args, "ompl")
    return out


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


PREAMBLE = """\
How each tool is timed (details in the docstring of `experiments/bench_peers.py`):
jaxfield's build and scikit-fmm's precompute are medians of 3 warm calls; "per
query, warm" excludes compilation, "incl. compile / set-up" adds jaxfield's
rollout compilation (this process never uses the persistent cache) or OMPL's
checker set-up, amortised over the run's queries; "first query, fresh process"
is a new Python process building the field and answering one query (imports not
counted), without the persistent compilation cache and with a warm one
(`jaxfield._cache`), and, in brackets, what that process paid over the same
build + query repeated warm. OMPL plans each query from scratch with an exact
bitmap checker (a byte lookup per state, shapely only in squares that meet the
boundary; the per-state `shapely.contains_xy` lambda and a vectorised segment
validator are timed beside it on the first queries); RRT* runs to its limit.
"""


def _ms(x):
    if x is None:
        return "-"
    return f"{1e3 * x:.3g} ms" if x < 1 else f"{x:.3g} s"


def _s(x):
    return "-" if x is None else f"{x:.3g} s"


def table(res) -> str:
    q = res["queries"]
    rows = [f"| map | tool | precompute / build (warm) | per query, warm | per query incl. "
            f"compile / set-up ({q} queries) | first query, fresh process | success | "
            f"collisions | length / shortest | evaluation |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    f = lambda x, k=3: "-" if x is None else f"{x:.{k}g}"  # noqa: E731
    for name, m in res["maps"].items():
        j, fq = m["jaxfield"], m.get("first_query", {})
        nc, c2 = fq.get("jaxfield_no_cache"), fq.get("jaxfield_cache_second_process")
        first = "-" if nc is None else (
            f"{_s(nc['latency_s'])} ({_s(nc['overhead_s'])} of it compile); persistent cache "
            f"warm: {_s(c2['latency_s'])} ({_s(c2['overhead_s'])})")
        rows.append(
            f"| {name} | jaxfield ({j['n_cells']} cells) | {_ms(j['build_s'])} "
            f"(+ {_s(j['rollout_compile_s'])} compile) | {_ms(j['per_query_amortised_s'])} "
            f"amortised (one query alone {_ms(j['one_query_warm_s'])}) | "
            f"{_ms(j['per_query_amortised_incl_compile_s'])} | {first} | "
            f"{j['success_rate']:.2f} | {j['collision_rate']:.2f} | "
            f"{f(j['length_ratio_median'])} | {f(j['eval_points_per_s'] / 1e6)} Mpt/s |")
        for o in m.get("ompl", []):
            tool = (f"OMPL {o['planner']}{' + simplify' if o['simplify'] else ''}, "
                    f"{o['time_limit_s']:g} s limit, {o['checker']} checker")
            per = (f"{_ms(o['solve_median_s'])} median" if o["planner"] != "RRTstar"
                   else f"{_ms(o['solve_median_s'])} (the limit)")
            ofq = fq.get("ompl") if (o["planner"], o["checker"]) == ("RRTConnect", "raster") \
                else None
            rows.append(
                f"| {name} | {tool} ({o['n_queries']} queries) | "
                f"{_ms(o['setup_s']) if o['setup_s'] else '-'} | {per} | "
                f"{_ms(o['per_query_amortised_incl_setup_s'])} | "
                f"{_s(ofq['latency_s']) if ofq else '-'} | {o['success_rate']:.2f} | "
                f"{o['collision_rate']:.2f} | {f(o['length_ratio_median'])} | - |")
        for s in m.get("fmm", []):
            rows.append(
                f"| {name} | scikit-fmm h={s['h']} | {_ms(s['precompute_s'])}, "
                f"{f(s['memory_mb'])} MB | {_ms(s['per_query_amortised_s'])} amortised "
                f"(descent of all queries) | {_ms((s['precompute_first_s'] + s['descent_all_queries_s']) / q)} "
                f"| - | {s['success_rate']:.2f} | {s['collision_rate']:.2f} | "
                f"{f(s['length_ratio_median'])} | {f(s['eval_points_per_s'] / 1e6)} Mpt/s |")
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


def _pick(m, planner, checker="raster", limit=None):
    for o in m.get("ompl", []):
        if o["planner"] == planner and o["checker"] == checker and (
                limit is None or o["time_limit_s"] == limit):
            return o
    return None


def targets(res) -> dict:
    """The issues' targets (4 and 19), each as measured / wanted / met, from this run only."""
    out = {}
    for name, m in res["maps"].items():
        j, t = m["jaxfield"], {}
        rrt = _pick(m, "RRTConnect")
        if rrt:
            t["per_query_below_rrtconnect_warm"] = (
                j["per_query_amortised_s"], rrt["solve_median_s"],
                j["per_query_amortised_s"] < rrt["solve_median_s"])
            t["per_query_below_rrtconnect_incl_compile"] = (
                j["per_query_amortised_incl_compile_s"], rrt["per_query_amortised_incl_setup_s"],
                j["per_query_amortised_incl_compile_s"] < rrt["per_query_amortised_incl_setup_s"])
            t["one_query_alone_below_rrtconnect_warm"] = (
                j["one_query_warm_s"], rrt["solve_median_s"],
                j["one_query_warm_s"] < rrt["solve_median_s"])
        fq = m.get("first_query", {})
        if "ompl" in fq:
            nc, oc = fq["jaxfield_no_cache"]["latency_s"], fq["ompl"]["latency_s"]
            t["first_query_below_ompl_fresh_process"] = (nc, oc, nc < oc)
        if "jaxfield_no_cache" in fq:
            # what a fresh process pays over a warm one (build + one query), with the
            # persistent cache holding this map's programs (compilation the cache
            # does not remove: tracing, lowering, loading)
            over = fq["jaxfield_cache_second_process"]["overhead_s"]
            t["first_query_overhead_lt_1s_same_map_cache_warm"] = (over, 1.0, over < 1.0)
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


def checker_speed(m) -> dict | None:
    """RRTConnect + simplify per query: the per-state lambda against the raster
    checker and the segment validator, on the same first queries."""
    lam, seg = _pick(m, "RRTConnect", "lambda"), _pick(m, "RRTConnect", "segment")
    ras = _pick(m, "RRTConnect", "raster")
    if not (lam and ras):
        return None
    # the raster checker ran all queries: its median over the same first ones
    ras_med = float(np.median(ras["solve_times_s"][: lam["n_queries"]]))
    return dict(lambda_median_s=lam["solve_median_s"], raster_median_s=ras_med,
                segment_median_s=seg["solve_median_s"] if seg else None, same_queries=True,
                speedup_raster_over_lambda=lam["solve_median_s"] / ras_med)


def write_table(res, path):
    md = table(res) + "\n" + targets_table(res["targets"])
    with open(path, "w") as fh:
        fh.write(f"`{res['command']}` (JSON: `experiments/peers.json`)\n\n{PREAMBLE}\n" + md)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--maps", nargs="*", default=list(MAPS))
    ap.add_argument("--queries", type=int, default=128)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--rrt-time", type=float, default=1.0)
    ap.add_argument("--rrtstar-times", type=float, nargs="*", default=[0.1, 1.0])
    ap.add_argument("--ompl-queries", type=int, default=None, help="OMPL queries (default all)")
    ap.add_argument("--checker-queries", type=int, default=32,
                    help="queries of the slower checkers' RRTConnect runs (lambda, segment)")
    ap.add_argument("--no-ompl", action="store_true")
    ap.add_argument("--no-fmm", action="store_true")
    ap.add_argument("--no-location", action="store_true")
    ap.add_argument("--no-first-query", action="store_true",
                    help="skip the fresh-process first-query runs")
    ap.add_argument("--table", default=os.path.join(HERE, "peers.md"))
    ap.add_argument("--report", metavar="JSON",
                    help="only rewrite the table (--table) from this run's JSON output")
    ap.add_argument("--child", choices=("jaxfield", "ompl"), help=argparse.SUPPRESS)
    ap.add_argument("--child-map", help=argparse.SUPPRESS)
    ap.add_argument("--child-cache", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.report:
        with open(args.report) as fh:
            write_table(json.load(fh), args.table)
        return
    # this process measures compilation: JAX's persistent cache stays off here
    # (the fresh-process runs turn it on explicitly where they measure it)
    jax.config.update("jax_enable_compilation_cache", False)
    if args.child:
        jax.config.update("jax_enable_compilation_cache", bool(args.child_cache))
        print(json.dumps(child(args)))
        return
    # ONE JSON object on stdout: everything else printed to stdout (OMPL's log
    # lines come from C++) goes to stderr, at the file-descriptor level
    json_out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    if not args.no_ompl:
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_WARN)
    res = dict(benchmark="bench_peers", command=" ".join([os.path.basename(sys.executable), *sys.argv]),
               machine=dict(jax=jax.__version__, cpu_count=os.cpu_count(),
                            devices=[str(d) for d in jax.devices()]),
               queries=args.queries, steps=args.steps, points=args.points, maps={})
    t_all = time.perf_counter()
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
            qc = starts[: args.checker_queries]
            m["ompl"] = [run_ompl(env, qo, sp_len, "RRTConnect", args.rrt_time, True, tol),
                         run_ompl(env, qc, sp_len, "RRTConnect", args.rrt_time, True, tol,
                                  checker="lambda"),
                         run_ompl(env, qc, sp_len, "RRTConnect", args.rrt_time, True, tol,
                                  checker="segment")]
            m["ompl"] += [run_ompl(env, qo, sp_len, "RRTstar", t, False, tol)
                          for t in args.rrtstar_times]
            m["ompl_checkers"] = checker_speed(m)
            log(f"  ompl {m['ompl']}")
        if not args.no_fmm:
            m["fmm"] = [run_fmm(env, starts, sp_len, h, args, tol) for h in (0.1, 0.02)]
            log(f"  fmm {m['fmm']}")
        if not args.no_first_query:
            m["first_query"] = first_queries(name, args)
            log(f"  first query {m['first_query']}")
        res["maps"][name] = m
    if not args.no_location:
        res["location"] = location_and_floor(args)
        log(f"location {res['location']}")
    res["targets"] = targets(res)
    res["total_wall_s"] = time.perf_counter() - t_all
    write_table(res, args.table)
    json.dump(res, json_out, indent=2, default=float)
    json_out.write("\n")
    json_out.flush()


if __name__ == "__main__":
    main()
