"""Benchmark: what safe stepping costs and what it buys, on the peers' maps.

Prints ONE JSON object (progress on stderr). Per map of `bench_peers.py` (maze,
clutter of 400 obstacles, floor plan, U-trap, spiral), Q random starts, the same
rollout twice in the same process: `safe=False` (plain fixed RK4 steps, the
rollout before safe stepping) and `safe=True` (the default). For each: compile
time (first call - steady call), the steady wall time (median of 7 calls,
plain and safe calls interleaved so that a change of load hits both), the RK4
steps actually executed (a trajectory that arrived after k steps did k), the
shortened steps, the trajectories with a saved state or a chord between saved
states outside the free space (shapely, exact), and the success rate. The
target: safe / plain steady time <= 1.3 on every map, 0 chords outside.

Default step dt = 0.02 and a coarse one (map diagonal / 100): at the coarse step
plain stepping cuts corners, which is what safe stepping is for.

    python experiments/bench_safe.py                # ~5 min on 2 cores
    python experiments/bench_safe.py --maps u_trap --queries 64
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
import jax  # noqa: E402

import jaxfield as jf  # noqa: E402
import maps as test_maps  # noqa: E402

MAPS = {
    "maze": lambda: test_maps.maze(0),
    "clutter400": lambda: test_maps.random_clutter(0, n_obstacles=400),
    "floor_plan": lambda: test_maps.rooms_with_doors(0),
    "u_trap": test_maps.u_trap,
    "spiral": lambda: test_maps.spiral(0),
}


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def outside(free, positions) -> int:
    P = np.asarray(positions, np.float64)
    return int(np.sum(~shapely.covered_by(shapely.linestrings(P), free)))


def executed_steps(r, steps: int) -> int:
    """RK4 steps actually run: a trajectory stops once it has reached the goal."""
    k = np.asarray(r.steps_to_goal)
    return int(np.where(k >= 0, k, steps).sum())


def _timed(field, starts, kw):
    t0 = time.perf_counter()
    r = jf.rollout(field, starts, **kw)
    jax.block_until_ready(r.positions)
    return r, time.perf_counter() - t0


def run_pair(field, free, starts, dt, steps, repeats=7):
    """plain and safe rollouts of the same starts: first calls, then `repeats`
    interleaved timed calls of each (medians)."""
    kws = {"plain": dict(dt=dt, steps=steps, safe=False), "safe": dict(dt=dt, steps=steps, safe=True)}
    first = {k: _timed(field, starts, kw) for k, kw in kws.items()}
    walls = {k: [] for k in kws}
    for _ in range(repeats):
        for k, kw in kws.items():
            walls[k].append(_timed(field, starts, kw)[1])
    out = {}
    for k in kws:
        r = first[k][0]
        steady = float(np.median(walls[k]))
        out[k] = dict(compile_s=max(0.0, first[k][1] - steady), steady_s=steady,
                      executed_steps=executed_steps(r, steps),
                      shortened=None if r.shortened is None else int(np.asarray(r.shortened).sum()),
                      outside=outside(free, r.positions), success=float(np.asarray(r.reached).mean()))
    return out["plain"], out["safe"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--maps", nargs="*", default=list(MAPS))
    ap.add_argument("--queries", type=int, default=256)
    ap.add_argument("--steps", type=int, default=6000)
    args = ap.parse_args(argv)
    out = dict(queries=args.queries, device=str(jax.devices()[0]), maps={})
    for name in args.maps:
        env = MAPS[name]()
        field = jf.build_field(env)
        starts = test_maps.sample_free(env, args.queries, seed=3)
        lo, hi = np.asarray(env.free.bounds).reshape(2, 2)
        coarse = float(np.linalg.norm(hi - lo)) / 100
        m = dict(n_cells=int(field.n_cells))
        for label, dt in (("dt_0.02", 0.02), (f"dt_diag/100={coarse:.3f}", coarse)):
            steps = args.steps if dt == 0.02 else max(600, int(args.steps * 0.02 / dt) * 2)
            plain, safe = run_pair(field, env.free, starts, dt, steps)
            m[label] = dict(plain=plain, safe=safe, steady_ratio=safe["steady_s"] / plain["steady_s"])
            log(name, label, f"plain {plain['steady_s']:.3f}s out {plain['outside']} | safe "
                f"{safe['steady_s']:.3f}s out {safe['outside']} shortened {safe['shortened']} | "
                f"ratio {m[label]['steady_ratio']:.2f}")
        out["maps"][name] = m
    ratios = [v["steady_ratio"] for m in out["maps"].values() for k, v in m.items() if k != "n_cells"]
    out["targets"] = dict(
        safe_over_plain_max=max(ratios), within_1_3=bool(max(ratios) <= 1.3),
        outside_safe=sum(v["safe"]["outside"] for m in out["maps"].values()
                         for k, v in m.items() if k != "n_cells"))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
