"""Benchmark: rollouts at scale, and splitting over forced host devices.

Prints ONE JSON object to stdout (progress lines go to stderr):

* `rollout`: N trajectories (default 10^5) x S RK4 steps (default 500, dt 0.02)
  on the random-clutter map of 400 obstacles (`tests/maps.py`,
  `random_clutter(0, 400)`), summaries only, integrated in chunks; wall time of
  the steady call and of the first call (compile = first - steady, measured on
  one chunk), peak resident memory of the process, success rate, and the
  throughput two ways: `capped_trajectory_steps_per_s` = N x S / wall (counts
  the cap, as if every trajectory ran all S steps) and
  `executed_trajectory_steps_per_s` = the steps actually executed / wall
  (trajectories stop early: one that reached the goal after k steps did k steps
  of work; `median_steps_run` is the median k, the cap for those that did not
  arrive);
* `devices`: the same script re-run in child processes with
  `XLA_FLAGS=--xla_force_host_platform_device_count=K` for K = 1 and 2, timing
  `evaluate` (with location) of 10^6 points and a rollout of 2 x 10^4
  trajectories x S steps with `mesh=jf.make_mesh()`; `speedup_2_over_1` says
  whether splitting over forced host devices helps on this machine.

    python experiments/bench_rollout.py                 # ~1-2 min on 2 cores
    python experiments/bench_rollout.py --n 20000 --no-devices
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

import numpy as np  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxfield as jf  # noqa: E402
from bench_evaluate import timed  # noqa: E402
from maps import random_clutter, sample_free  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux


def build(n_obstacles: int, method: str):
    env = random_clutter(0, n_obstacles=n_obstacles)
    t0 = time.perf_counter()
    field = jf.build_field(env, method=method)
    return env, field, time.perf_counter() - t0


def bench_rollout(args) -> dict:
    env, field, build_s = build(args.obstacles, args.method)
    starts = sample_free(env, args.n, 1)
    chunk = args.chunk or args.n
    kw = dict(dt=args.dt, steps=args.steps, summary_only=True, chunk_size=chunk,
              integrator=args.integrator, save_every=args.save_every)
    # compile on one chunk (the chunked call reuses the compiled chunk)
    t0 = time.perf_counter()
    jax.block_until_ready(jf.rollout(field, starts[:chunk], **kw).reached)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(jf.rollout(field, starts[:chunk], **kw).reached)
    one_chunk = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = jf.rollout(field, starts, **kw)
    jax.block_until_ready(r.reached)
    wall = time.perf_counter() - t0
    reached = np.asarray(r.reached)
    hit = np.asarray(r.steps_to_goal)
    # steps actually executed: a trajectory stops being stepped once it reaches
    # the goal (after `steps_to_goal` steps) or leaves the free space; one that does
    # neither runs to the cap. Unreached ones are counted at the cap (an upper bound
    # for those that left the free space earlier, exact for the others)
    run = np.where(reached & (hit >= 0), hit, args.steps).astype(np.int64)
    executed = int(run.sum())
    out = dict(
        map=f"random_clutter(0, n_obstacles={args.obstacles})", method=args.method,
        n_cells=int(field.n_cells), max_faces=int(field.geometry.max_faces),
        build_s=build_s, n_trajectories=args.n, steps=args.steps, dt=args.dt,
        integrator=args.integrator, chunk_size=chunk, summary_only=True,
        first_chunk_call_s=first, compile_s=max(0.0, first - one_chunk), steady_chunk_s=one_chunk,
        wall_s=wall, wall_incl_compile_s=wall + max(0.0, first - one_chunk),
        capped_trajectory_steps_per_s=args.n * args.steps / wall,
        executed_trajectory_steps=executed,
        executed_trajectory_steps_per_s=executed / wall,
        executed_fraction_of_cap=executed / (args.n * args.steps),
        median_steps_run=float(np.median(run)), max_steps_run=int(run.max()),
        peak_rss_gb=peak_rss_gb(), success_rate_within_steps=float(reached.mean()),
        median_steps_to_goal=float(np.median(hit[hit >= 0])) if (hit >= 0).any() else None,
    )
    log(f"rollout {args.n} x {args.steps}: {wall:.2f} s, compile {out['compile_s']:.2f} s, "
        f"{executed / wall / 1e6:.2f} M executed steps/s (median {out['median_steps_run']:.0f} "
        f"steps run; {args.n * args.steps / wall / 1e6:.2f} M/s counting the cap), "
        f"peak RSS {out['peak_rss_gb']:.2f} GB, reached {reached.mean():.3f}")
    return out


def child(args) -> dict:
    """Run inside a process with K forced host devices."""
    env, field, _ = build(args.obstacles, args.method)
    mesh = jf.make_mesh()
    pts = jnp.asarray(sample_free(env, args.eval_points, 2), field.dtype)
    starts = sample_free(env, args.device_trajectories, 3)
    res = dict(devices=len(jax.devices()))

    def timeit(fn, repeats=3):
        t = timed(fn, repeats)  # the one timing helper, shared with bench_evaluate
        return dict(first_s=t["first_call_s"], median_s=t["median_s"])

    res["evaluate_with_location"] = timeit(lambda: jf.evaluate(field, pts, mesh=mesh))
    res["evaluate_with_location"]["points_per_s"] = args.eval_points / res[
        "evaluate_with_location"]["median_s"]
    kw = dict(dt=args.dt, steps=args.steps, summary_only=True, mesh=mesh)
    res["rollout"] = timeit(lambda: jf.rollout(field, starts, **kw).reached, repeats=1)
    res["rollout"]["n_trajectories"] = args.device_trajectories
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100_000, help="trajectories (1e5)")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--save-every", type=int, default=50)
    ap.add_argument("--chunk", type=int, default=25_000, help="trajectories per chunk")
    ap.add_argument("--obstacles", type=int, default=400)
    ap.add_argument("--method", default="convex")
    ap.add_argument("--integrator", default="rk4")
    ap.add_argument("--eval-points", type=int, default=1_000_000)
    ap.add_argument("--device-trajectories", type=int, default=20_000)
    ap.add_argument("--no-devices", action="store_true", help="skip the forced-device runs")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(args)))
        return
    t_start = time.perf_counter()
    result = dict(benchmark="bench_rollout",
                  command=" ".join([os.path.basename(sys.executable), *sys.argv]),
                  machine=dict(jax_version=jax.__version__, cpu_count=os.cpu_count(),
                               devices=[str(d) for d in jax.devices()]))
    result["rollout"] = bench_rollout(args)
    if not args.no_devices:
        runs = {}
        for k in (1, 2):
            env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={k}",
                       JAX_PLATFORMS="cpu")
            cmd = [sys.executable, os.path.abspath(__file__), "--child",
                   "--steps", str(args.steps), "--dt", str(args.dt),
                   "--obstacles", str(args.obstacles), "--method", args.method,
                   "--eval-points", str(args.eval_points),
                   "--device-trajectories", str(args.device_trajectories)]
            p = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if p.returncode:
                raise RuntimeError(p.stderr[-2000:])
            runs[k] = json.loads(p.stdout.strip().splitlines()[-1])
            log(f"{k} device(s): evaluate {runs[k]['evaluate_with_location']['points_per_s'] / 1e6:.2f}"
                f" Mpt/s, rollout {runs[k]['rollout']['median_s']:.2f} s")
        result["devices"] = dict(
            runs={str(k): v for k, v in runs.items()},
            speedup_2_over_1=dict(
                evaluate=runs[1]["evaluate_with_location"]["median_s"]
                / runs[2]["evaluate_with_location"]["median_s"],
                rollout=runs[1]["rollout"]["median_s"] / runs[2]["rollout"]["median_s"],
            ),
        )
    ro = result["rollout"]
    result["targets"] = dict(
        rollout_1e5_x_500_lt_30s=dict(
            measured_s=ro["wall_s"], target_s=30.0,
            conditions_met=ro["n_trajectories"] >= 100_000 and ro["steps"] >= 500,
            passed=bool(ro["wall_s"] < 30.0)),
        memory_lt_4gb=dict(measured_gb=ro["peak_rss_gb"], target_gb=4.0,
                           passed=bool(ro["peak_rss_gb"] < 4.0)),
    )
    result["total_wall_s"] = time.perf_counter() - t_start
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
