"""Benchmark: build time and evaluation throughput of jaxfield, against a floor.

Prints ONE JSON object to stdout (progress lines go to stderr):

* build time (decompose + plan + pack, wall clock of `jf.build_field` and the
  per-stage `field.info.build_seconds`) of seeded grid maps of about 100, 1,000
  and 10,000 vertices, for the "convex", "triangles" and "trapezoids" methods;
* evaluation throughput on the 10,000-vertex map, for every method that gives
  >= 10,000 cells plus "convex" (the default): `evaluate` with known cells,
  `evaluate` with point location, `locate` alone, and **the floor**: a jitted,
  vmapped function that only gathers each point's face hyperplanes and returns
  the min of the affine distances, evaluated in cache-sized blocks of rows like
  the kernel (`floor`; `floor_one_vmap` is the same floor as one vmap over all
  points, ~3x slower, the reference of runs before blocking). `ratio_full_to_floor`
  is time(evaluate with known cells) / time(floor), measured in the same run, which
  holds on a noisy machine where absolute times do not;
  `ratio_full_to_floor_interleaved` (what issue 18's target judges) is the median
  ratio of back-to-back pairs, which holds even while the machine's speed drifts;
* the same known-cell evaluation and floor in float64 (`jax.enable_x64(True)`,
  a field built inside the context);
* the machine, and the targets with pass/fail booleans (reported as measured;
  the benchmark is not tuned to pass them).

Timing: each function is called once (compile + run), then `repeats` steady
calls are timed with `block_until_ready`; the JSON gives median and min, and
`compile_s` = first call - median steady call.

    python experiments/bench_evaluate.py            # full run (< 5 min on 2 CPU cores)
    python experiments/bench_evaluate.py --quick    # smoke test: 1e5 points, sizes 100 and 1000
    python experiments/bench_evaluate.py --points 2000000 --repeats 7
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np
import shapely
from shapely.geometry import Polygon, box

import jax
import jax.numpy as jnp

try:
    import jaxfield as jf
except ImportError:  # run from a checkout without installing: use the repo root
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    import jaxfield as jf

METHODS = ("convex", "triangles", "trapezoids")

TARGETS = dict(
    build_10k_vertices_s=1.0,  # build of the 10,000-vertex map < 1 s ("convex", wall clock)
    known_cells_points_per_s=10e6,  # >= 10 M points/s with known cells
    ratio_full_to_floor=1.5,  # evaluate(known cells) / floor <= 1.5
    located_points_per_s=3e6,  # >= 3 M points/s with point location over >= 10,000 cells
)
# issue 4 raises three of them
TARGET_18_RATIO = 2.0  # issue 18: known-cell evaluation <= 2 x the blocked floor
TARGETS_4 = dict(known_cells_points_per_s=15e6, ratio_full_to_floor=1.3, located_points_per_s=5e6)


# The build target (< 1 s for 10,000 vertices) is the paper's pipeline (decompose,
# Dijkstra plan, pack): the fast fallback. The 2-D default since 2026-12-23 is the
# geodesic field (route splits and the exact distance: about 3 s on the same map,
# experiments/path_quality.py and docs/field.md measure it).
PLAN = "dijkstra"


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------
# maps (host side, seeded)
# --------------------------------------------------------------------------------------


def grid_map(target_vertices: int, seed: int = 0, tri_frac: float = 0.25) -> jf.Environment:
    """A k x k box with one small jittered, rotated square (or, with probability
    `tri_frac`, triangle) obstacle per unit grid square; k is chosen so that the
    free space has about `target_vertices` vertices.

    Obstacles are regular polygons of circumradius <= 0.3 whose centres are jittered
    by <= 0.1 per axis, so they reach < 0.45 from their grid square's centre: they
    are pairwise disjoint and the free space is one connected component. The
    goal sits at a jittered grid corner near the middle (between four obstacles), so
    its coordinates match no vertex.
    """
    rng = np.random.default_rng(seed)
    k = max(2, int(round(np.sqrt((target_vertices - 4) / (4 - tri_frac)))))
    obstacles = []
    for i in range(k):
        for j in range(k):
            c = np.array([i + 0.5, j + 0.5]) + rng.uniform(-0.1, 0.1, 2)
            r = rng.uniform(0.18, 0.3)
            n = 3 if rng.random() < tri_frac else 4
            a = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n
            obstacles.append(Polygon(c + r * np.stack([np.cos(a), np.sin(a)], 1)))
    free = box(0.0, 0.0, float(k), float(k)).difference(shapely.union_all(obstacles))
    goal = np.array([k // 2, k // 2], dtype=float) + rng.uniform(-0.05, 0.05, 2)
    return jf.Environment(free=free, goal=goal)


def n_vertices(env: jf.Environment) -> int:
    """Vertices of the free space: ring coordinates without the closing repeats."""
    polys = list(getattr(env.free, "geoms", [env.free]))
    return int(sum(len(r.coords) - 1 for p in polys for r in [p.exterior, *p.interiors]))


def sample_free(env: jf.Environment, n: int, seed: int) -> np.ndarray:
    """`n` points uniform in the free space (rejection in the bounding box), float64."""
    rng = np.random.default_rng(seed)
    lo, hi = env.bounds
    frac = env.free.area / float(np.prod(hi - lo))
    out, have = [], 0
    while have < n:
        m = int(1.05 * (n - have) / frac) + 64
        p = lo + (hi - lo) * rng.random((m, 2))
        p = p[shapely.contains_xy(env.free, p[:, 0], p[:, 1])]
        out.append(p)
        have += len(p)
    return np.concatenate(out)[:n]


# --------------------------------------------------------------------------------------
# timing
# --------------------------------------------------------------------------------------


def timed(fn, repeats: int) -> dict:
    """First call (compile + run) then `repeats` steady calls, all blocked."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    med = statistics.median(ts)
    return dict(
        first_call_s=first,
        compile_s=max(0.0, first - med),
        median_s=med,
        min_s=min(ts),
        times_s=ts,
    )


def interleaved_ratio(fn, floor, rounds: int) -> float:
    """Median over `rounds` of time(fn) / time(floor), the two timed back to back
    in each round: on a shared machine whose speed drifts by 2x within a minute
    the ratio of two separate medians drifts with it, the paired ratio does not."""
    rs = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        jax.block_until_ready(floor())
        t1 = time.perf_counter()
        jax.block_until_ready(fn())
        rs.append((time.perf_counter() - t1) / (t1 - t0))
    return statistics.median(rs)


def _floor_one(normals, offsets, x, c):
    """The floor: gather cell c's hyperplanes, min of the affine distances. Nothing else."""
    return jnp.min(offsets[c] - normals[c] @ x)


@jax.jit
def floor_kernel(normals, offsets, points, cells):
    """The floor as one vmap over all points (the form the kernel had before
    `row_map`; kept as the reference of earlier runs)."""
    return jax.vmap(_floor_one, in_axes=(None, None, 0, 0))(normals, offsets, points, cells)


@jax.jit
def floor_blocked(normals, offsets, points, cells):
    """The floor evaluated like the kernel, in cache-sized blocks of rows
    (`jaxfield._compact.row_map`): the strongest floor, the one ratios use."""
    from jaxfield._compact import row_map

    return row_map(lambda x, c: _floor_one(normals, offsets, x, c), points, cells)


def throughput(field, points, cells, repeats: int, *, full: bool = True) -> dict:
    """Timings of evaluate (known cells), floor, and (if `full`) evaluate with
    location and locate alone, on device arrays `points (N, d)` and `cells (N,)`."""
    n = int(points.shape[0])
    g = field.geometry
    fns = {
        "evaluate_known_cells": lambda: jf.evaluate(field, points, cells=cells),
        "floor": lambda: floor_blocked(g.normals, g.offsets, points, cells),
        "floor_one_vmap": lambda: floor_kernel(g.normals, g.offsets, points, cells),
    }
    if full:
        fns["evaluate_with_location"] = lambda: jf.evaluate(field, points)
        fns["locate"] = lambda: jf.locate(field, points)
    out = {}
    for name, fn in fns.items():
        r = timed(fn, repeats)
        r["points_per_s_median"] = n / r["median_s"]
        r["points_per_s_best"] = n / r["min_s"]
        out[name] = r
        log(f"    {name:24s} median {r['median_s'] * 1e3:9.2f} ms  "
            f"{r['points_per_s_median'] / 1e6:8.2f} Mpt/s  compile {r['compile_s']:.2f} s")
    out["ratio_full_to_floor"] = (
        out["evaluate_known_cells"]["median_s"] / out["floor"]["median_s"]
    )
    out["ratio_full_to_floor_interleaved"] = interleaved_ratio(
        fns["evaluate_known_cells"], fns["floor"], max(repeats, 9))
    out["ratio_full_to_floor_min"] = out["evaluate_known_cells"]["min_s"] / out["floor"]["min_s"]
    out["ratio_full_to_floor_one_vmap"] = (
        out["evaluate_known_cells"]["median_s"] / out["floor_one_vmap"]["median_s"]
    )
    if full:
        out["ratio_located_to_known"] = (
            out["evaluate_with_location"]["median_s"] / out["evaluate_known_cells"]["median_s"]
        )
    return out


def field_facts(field) -> dict:
    g = field.geometry
    return dict(
        n_cells=int(field.n_cells),
        max_faces=int(g.max_faces),
        grid_buckets=int(g.grid_cells.shape[0]),
        grid_candidates_per_bucket=int(g.grid_cells.shape[1]),
        dtype=str(field.dtype),
    )


def eval_points(env, field, n: int, seed: int):
    """n free-space points that the field locates (cell >= 0), as device arrays."""
    p = sample_free(env, n, seed)
    # locate n + 1 points (one repeated) so that the timed n-point `locate` still
    # compiles on its first call and its compile time is measured
    c = np.asarray(jf.locate(field, jnp.asarray(np.concatenate([p, p[:1]]), field.dtype)))[:n]
    ok = c >= 0
    dropped = int((~ok).sum())
    while ok.sum() < n:  # top up (points within rounding of the boundary)
        q = sample_free(env, n - int(ok.sum()) + 16, seed + 1000 + dropped)
        cq = np.asarray(jf.locate(field, jnp.asarray(q, field.dtype)))
        p, c = np.concatenate([p[ok], q]), np.concatenate([c[ok], cq])
        ok = c >= 0
    p, c = p[ok][:n], c[ok][:n]
    return jnp.asarray(p, field.dtype), jnp.asarray(c, jnp.int32), dropped


# --------------------------------------------------------------------------------------


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1e5 points, map sizes 100 and 1000")
    ap.add_argument("--points", type=int, default=None, help="points for throughput (1e6)")
    ap.add_argument("--repeats", type=int, default=5, help="steady timed calls (5)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    sizes = (100, 1000) if args.quick else (100, 1000, 10000)
    n_points = args.points or (100_000 if args.quick else 1_000_000)
    t_start = time.perf_counter()

    result = dict(
        benchmark="bench_evaluate",
        command=" ".join([os.path.basename(sys.executable), *sys.argv]),
        quick=bool(args.quick),
        n_points=n_points,
        repeats=args.repeats,
        seed=args.seed,
        machine=dict(
            jax_version=jax.__version__,
            jaxlib_version=getattr(__import__("jaxlib"), "__version__", None),
            devices=[str(d) for d in jax.devices()],
            backend=jax.default_backend(),
            cpu_count=os.cpu_count(),
            affinity_cpus=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            platform=platform.platform(),
            processor=platform.processor() or platform.machine(),
            python=platform.python_version(),
            numpy=np.__version__,
            shapely=shapely.__version__,
        ),
    )

    # ---- 1. build time ---------------------------------------------------------------
    log("build:")
    # warm-up: the first build in a process pays for JAX backend start-up and the
    # first host-to-device transfers; build a tiny map once so that no size pays it
    jf.build_field(grid_map(20, seed=args.seed + 99), plan=PLAN)
    builds, envs, fields = [], {}, {}
    for size in sizes:
        env = grid_map(size, seed=args.seed)
        envs[size] = env
        for method in METHODS:
            t0 = time.perf_counter()
            field = jf.build_field(env, method=method, plan=PLAN)
            wall = time.perf_counter() - t0
            fields[size, method] = field
            secs = {k: float(v) for k, v in field.info.build_seconds.items()}
            row = dict(
                target_vertices=size,
                n_vertices=n_vertices(env),
                n_holes=int(sum(len(p.interiors) for p in getattr(env.free, "geoms", [env.free]))),
                method=method,
                wall_s=wall,
                stages_s=secs,
                stages_total_s=sum(secs.values()),
                **field_facts(field),
            )
            builds.append(row)
            log(f"  {size:6d} target, {row['n_vertices']:6d} vertices, {method:10s}: "
                f"{row['n_cells']:6d} cells, {wall:.3f} s  {({k: round(v, 3) for k, v in secs.items()})}")
    result["build"] = builds

    # ---- 2. throughput on the largest map ----------------------------------------------
    big = sizes[-1]
    env = envs[big]
    eval_methods = ["convex"] + [
        m for m in METHODS if m != "convex" and fields[big, m].n_cells >= 10_000
    ]
    if all(fields[big, m].n_cells < 10_000 for m in eval_methods):  # --quick: no map that big
        eval_methods.append(max(METHODS, key=lambda m: fields[big, m].n_cells))
        eval_methods = list(dict.fromkeys(eval_methods))
    # the method the targets are judged on: the first (fewest cells) with >= 10,000 cells
    big_enough = [m for m in METHODS if fields[big, m].n_cells >= 10_000]
    target_method = min(big_enough, key=lambda m: fields[big, m].n_cells) if big_enough else (
        eval_methods[-1]
    )
    log(f"throughput, {n_points} points, map of {n_vertices(env)} vertices:")
    evals = {}
    for method in eval_methods:
        field = fields[big, method]
        log(f"  {method} ({field.n_cells} cells, float32):")
        pts, cells, dropped = eval_points(env, field, n_points, args.seed + 1)
        r = throughput(field, pts, cells, args.repeats)
        evals[method] = dict(
            **field_facts(field),
            n_vertices=n_vertices(env),
            points_not_located_resampled=dropped,
            **r,
        )
        del pts, cells
    result["evaluate_float32"] = evals

    # ---- 3. float64 ------------------------------------------------------------------
    log("float64 (jax.enable_x64):")
    with jax.enable_x64(True):
        field64 = jf.build_field(env, method=target_method, plan=PLAN)
        log(f"  {target_method} ({field64.n_cells} cells, {field64.dtype}):")
        pts, cells, dropped = eval_points(env, field64, n_points, args.seed + 1)
        r = throughput(field64, pts, cells, args.repeats, full=False)
        f32 = evals[target_method]
        result["evaluate_float64"] = {
            target_method: dict(
                **field_facts(field64),
                points_not_located_resampled=dropped,
                **r,
                slowdown_vs_float32_known_cells=(
                    r["evaluate_known_cells"]["median_s"] / f32["evaluate_known_cells"]["median_s"]
                ),
                slowdown_vs_float32_floor=r["floor"]["median_s"] / f32["floor"]["median_s"],
            )
        }
        del pts, cells, field64

    # ---- 4. targets ------------------------------------------------------------------
    conv_big = next(b for b in builds if b["target_vertices"] == big and b["method"] == "convex")
    te = evals[target_method]
    meets = (big >= 10_000) and (n_points >= 1_000_000) and te["n_cells"] >= 10_000
    result["targets"] = dict(
        judged_on=dict(
            map_vertices=conv_big["n_vertices"],
            throughput_method=target_method,
            throughput_cells=te["n_cells"],
            n_points=n_points,
            statistic="median of steady calls",
            conditions_met=bool(meets),
            note=None if meets else "smaller map or fewer points than the targets assume "
            "(--quick or --points): booleans are indicative only",
        ),
        build_10k_vertices_lt_1s=dict(
            target_s=TARGETS["build_10k_vertices_s"],
            method="convex",
            measured_wall_s=conv_big["wall_s"],
            measured_stages_total_s=conv_big["stages_total_s"],
            passed=bool(conv_big["wall_s"] < TARGETS["build_10k_vertices_s"]),
        ),
        known_cells_ge_10M_points_per_s=dict(
            target_points_per_s=TARGETS["known_cells_points_per_s"],
            measured_points_per_s=te["evaluate_known_cells"]["points_per_s_median"],
            passed=bool(
                te["evaluate_known_cells"]["points_per_s_median"]
                >= TARGETS["known_cells_points_per_s"]
            ),
        ),
        ratio_full_to_floor_le_1_5=dict(
            target=TARGETS["ratio_full_to_floor"],
            measured=te["ratio_full_to_floor"],
            passed=bool(te["ratio_full_to_floor"] <= TARGETS["ratio_full_to_floor"]),
        ),
        located_ge_3M_points_per_s=dict(
            target_points_per_s=TARGETS["located_points_per_s"],
            measured_points_per_s=te["evaluate_with_location"]["points_per_s_median"],
            cells=te["n_cells"],
            passed=bool(
                te["evaluate_with_location"]["points_per_s_median"]
                >= TARGETS["located_points_per_s"]
                and te["n_cells"] >= 10_000
            ),
        ),
    )
    kn = te["evaluate_known_cells"]["points_per_s_median"]
    lo = te["evaluate_with_location"]["points_per_s_median"]
    result["targets_issue4"] = dict(
        known_cells_ge_15M_points_per_s=dict(measured=kn, passed=bool(kn >= TARGETS_4["known_cells_points_per_s"])),
        ratio_full_to_floor_le_1_3=dict(measured=te["ratio_full_to_floor"],
                                        measured_vs_one_vmap_floor=te["ratio_full_to_floor_one_vmap"],
                                        passed=bool(te["ratio_full_to_floor"] <= TARGETS_4["ratio_full_to_floor"])),
        located_ge_5M_points_per_s=dict(measured=lo, cells=te["n_cells"],
                                        passed=bool(lo >= TARGETS_4["located_points_per_s"] and te["n_cells"] >= 10_000)),
    )
    ri = {m: r["ratio_full_to_floor_interleaved"] for m, r in evals.items()}
    result["targets_issue18"] = dict(
        ratio_full_to_floor_le_2_0=dict(
            target=TARGET_18_RATIO, statistic="median of back-to-back (floor, evaluate) pairs",
            measured=ri[target_method], per_method=ri,
            float64=result["evaluate_float64"][target_method]["ratio_full_to_floor_interleaved"],
            passed=bool(ri[target_method] <= TARGET_18_RATIO)),
    )
    result["targets"]["all_passed"] = bool(
        all(v["passed"] for k, v in result["targets"].items() if isinstance(v, dict) and "passed" in v)
    )
    result["total_wall_s"] = time.perf_counter() - t_start
    log(f"done in {result['total_wall_s']:.1f} s")
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
