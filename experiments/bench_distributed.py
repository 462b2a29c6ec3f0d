"""Benchmark: a rollout over 2 processes x 1 CPU device (`jax.distributed`, gloo)
against the same rollout in 1 process, both through `python -m jaxfield.distributed`.

Prints ONE JSON object to stdout (progress lines go to stderr). The map, options
and starts are those of `bench_rollout.py`: N trajectories (default 10^5) x S RK4
steps (default 500, dt 0.02) on `random_clutter(0, 400)` (`tests/maps.py`),
summaries only, chunks of 25,000. The field and the starts are written to a
temporary folder once; then, in fresh processes,

* `one_process`: `python -m jaxfield.distributed --no-cache rollout ...` (no `-n`:
  one process, no mesh, the plain single-device path);
* `two_processes`: `python -m jaxfield.distributed --no-cache -n 2 rollout ...` (two local
  processes, one CPU device each, `mesh=jf.make_mesh()` over both; every chunk
  is split between them and the results are gathered to process 0).

Each run makes the call `--repeats` times (default 2): the first compiles, the
last is the steady time. `speedup_2_over_1` = steady 1-process / steady
2-process; `identical` says whether the two runs' outputs are equal array for
array. Also recorded: each run's process wall time (start-up, `jax.distributed`
set-up, compile, every repeat, gather, write) and the load average before and
after, because the two processes share this machine's cores with whatever else
runs on it (a ratio measured in one run holds; absolute times do not).

    python experiments/bench_distributed.py > experiments/results/bench_distributed.json
    python experiments/bench_distributed.py --n 20000       # smaller
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

import numpy as np  # noqa: E402
import jax  # noqa: E402

import jaxfield as jf  # noqa: E402
from maps import random_clutter, sample_free  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def run_job(launcher: list[str], job: list[str]) -> dict:
    """One `python -m jaxfield.distributed` run in fresh processes: its JSON summary
    (from process 0) and the process wall time."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([ROOT] + [p for p in [env.get("PYTHONPATH")] if p])
    env.pop("XLA_FLAGS", None)   # one CPU device per process
    cmd = [sys.executable, "-m", "jaxfield.distributed", *launcher, *job]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    summary = json.loads([s for s in p.stdout.splitlines() if s.startswith("{")][-1])
    secs = summary["seconds"]
    return dict(command=" ".join(["python", "-m", "jaxfield.distributed", *launcher, *job]),
                processes=summary["processes"], devices=summary["devices"],
                mesh_devices=summary["mesh"], seconds=secs, first_call_s=secs[0],
                steady_s=secs[-1], compile_s=max(0.0, secs[0] - secs[-1]),
                process_wall_s=wall, reached=summary["reached"],
                load_average_1min_before=load0, load_average_1min_after=os.getloadavg()[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100_000, help="trajectories (1e5)")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--chunk", type=int, default=25_000, help="trajectories per chunk")
    ap.add_argument("--obstacles", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=2, help="calls per run (the first compiles)")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    env = random_clutter(0, n_obstacles=args.obstacles)
    field = jf.build_field(env)
    starts = sample_free(env, args.n, 1)
    result = dict(
        benchmark="bench_distributed",
        command=" ".join(["python", os.path.relpath(os.path.abspath(__file__), ROOT), *sys.argv[1:]]),
        machine=dict(jax_version=jax.__version__, cpu_count=os.cpu_count(),
                     affinity_cpus=len(os.sched_getaffinity(0)),
                     cpu_collectives=jax.config.jax_cpu_collectives_implementation),
        map=f"random_clutter(0, n_obstacles={args.obstacles})", n_cells=int(field.n_cells),
        n_trajectories=args.n, steps=args.steps, dt=args.dt, integrator="rk4",
        summary_only=True, chunk_size=args.chunk, repeats=args.repeats,
        size_note=("the issue's size, 10^5 x 500" if (args.n, args.steps) == (100_000, 500)
                   else f"smaller than the issue's 10^5 x 500: {args.n} x {args.steps}"),
    )
    with tempfile.TemporaryDirectory() as tmp:
        fpath, spath = os.path.join(tmp, "field.npz"), os.path.join(tmp, "starts.npy")
        jf.save_field(field, fpath)
        np.save(spath, starts)
        outs = {}
        # no persistent compilation cache in either run: both compile from scratch
        for name, launcher in (("one_process", ["--no-cache"]),
                               ("two_processes", ["--no-cache", "-n", "2"])):
            out = os.path.join(tmp, f"{name}.npz")
            job = ["rollout", fpath, "--starts-file", spath, "--steps", str(args.steps),
                   "--dt", str(args.dt), "--summary-only", "--chunk-size", str(args.chunk),
                   "--repeats", str(args.repeats), "--out", out]
            log(f"{name}: {args.n} x {args.steps} ...")
            result[name] = run_job(launcher, job)
            result[name]["command"] = result[name]["command"].replace(tmp, "$TMP")
            log(f"{name}: steady {result[name]['steady_s']:.2f} s, first {result[name]['first_call_s']:.2f} s, "
                f"process {result[name]['process_wall_s']:.1f} s")
            with np.load(out) as z:
                outs[name] = {k: z[k] for k in ("positions", "cells", "reached", "steps_to_goal")}
    a, b = outs["one_process"], outs["two_processes"]
    result["identical"] = all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
    one, two = result["one_process"], result["two_processes"]
    result["speedup_2_over_1"] = dict(
        steady=one["steady_s"] / two["steady_s"],
        first_call=one["first_call_s"] / two["first_call_s"],
        process_wall=one["process_wall_s"] / two["process_wall_s"])
    result["success_rate"] = float(np.mean(a["reached"]))
    result["total_wall_s"] = time.perf_counter() - t_start
    log(f"speedup (steady) {result['speedup_2_over_1']['steady']:.2f}x, identical {result['identical']}")
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
