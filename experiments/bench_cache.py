"""Benchmark: what JAX's persistent compilation cache saves `jaxfield rollout`.

Prints ONE JSON object to stdout (progress lines go to stderr). Two saved fields:
the packaged office map (A) and a map the cache has not seen (B,
`random_clutter(1, n_obstacles=30)` of `tests/maps.py`, 92 cells: at most 2x A's
61). Then fresh processes, one after the other, each running
`jaxfield rollout FIELD --starts-file S --steps 4000 --out T` with
`JAXFIELD_CACHE_DIR` pointing at a new, empty temporary directory:

1. `cold_no_cache`: A with `--no-cache` (what every process paid before the cache);
2. `first_process`: A, cache on (it fills the empty cache);
3. `second_process`: A again (same map: loads what 2 stored);
4. `unseen_map`: B (the cache holds only A's programs);
5. `unseen_map_again`: B again.

For each: the process wall time (`subprocess.run`, start-up and imports
included), the CLI's own rollout line (`rolling out ... N s`: the call and its
compilation), and **compile** = that line's seconds - the steady time of the same
rollout (same field, starts, steps), measured in this process after a warm-up.
This process never enables the cache, so its steady time is plain run time.
JAX's own timers split the compile (summed over every jit of the process,
`jax.monitoring`): `trace_s` (Python tracing to a jaxpr), `lower_s` (jaxpr to
MLIR), `backend_compile_s` (XLA compilation, or loading it from the cache), and
the cache's hit and miss counts. The persistent cache stores XLA's output only:
tracing and lowering are paid by every process.

    python experiments/bench_cache.py > experiments/results/bench_cache.json   # ~2 min
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

import numpy as np  # noqa: E402
import jax  # noqa: E402

import jaxfield as jf  # noqa: E402
from maps import random_clutter, sample_free  # noqa: E402

STAGE = re.compile(r"rolling out .*\.\.\. ([0-9.]+) s")


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def steady_s(field, starts, steps, dt, repeats=3) -> float:
    """Median of `repeats` warm calls of the CLI's rollout (same arguments)."""
    kw = dict(dt=dt, steps=steps, save_every=1, summary_only=False, chunk_size=None,
              integrator="rk4")
    jax.block_until_ready(jf.rollout(field, starts, **kw).positions)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(jf.rollout(field, starts, **kw).positions)
        walls.append(time.perf_counter() - t0)
    return float(np.median(walls))


# the child: exactly the `jaxfield` console script (`jaxfield.cli.main`), with a
# listener on JAX's own compile-stage timers (jax.monitoring), summed per event
CHILD = """
import collections, json, sys
import jax
ev = collections.defaultdict(float)
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: ev.__setitem__(name, ev[name] + secs))
jax.monitoring.register_event_listener(lambda name, **kw: ev.__setitem__(name, ev[name] + 1))
from jaxfield.cli import main
rc = main(sys.argv[1:])
print("JAX_EVENTS " + json.dumps(ev))
sys.exit(rc)
"""

#: the JAX events reported (seconds summed over every jit of the process, or counts)
EVENTS = dict(trace_s="/jax/core/compile/jaxpr_trace_duration",
              lower_s="/jax/core/compile/jaxpr_to_mlir_module_duration",
              backend_compile_s="/jax/core/compile/backend_compile_duration",
              cache_hits="/jax/compilation_cache/cache_hits",
              cache_misses="/jax/compilation_cache/cache_misses")


def cli_rollout(field_path, starts_path, out_path, steps, dt, cache, no_cache=False) -> dict:
    env = dict(os.environ, JAXFIELD_CACHE_DIR=cache, PYTHONPATH=ROOT + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    env.pop("JAXFIELD_NO_CACHE", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    argv = [*(["--no-cache"] if no_cache else []), "rollout", field_path,
            "--starts-file", starts_path, "--steps", str(steps), "--dt", str(dt),
            "--out", out_path]
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", CHILD, *argv], env=env, capture_output=True,
                       text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(p.stdout[-2000:] + p.stderr[-2000:])
    m = STAGE.search(p.stdout)
    lines = p.stdout.strip().splitlines()
    ev = json.loads(lines[-1].removeprefix("JAX_EVENTS "))
    entries = len(os.listdir(cache)) if os.path.isdir(cache) else 0
    return dict(command="jaxfield " + " ".join(argv), process_wall_s=wall,
                rollout_line_s=float(m.group(1)), cache_entries_after=entries,
                reached=lines[-2], **{k: ev.get(v, 0.0) for k, v in EVENTS.items()})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--starts", type=int, default=100)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--dt", type=float, default=0.02)
    args = ap.parse_args(argv)
    res = dict(benchmark="bench_cache", command=" ".join([os.path.basename(sys.executable),
                                                          *sys.argv]),
               machine=dict(jax=jax.__version__, cpu_count=os.cpu_count(),
                            devices=[str(d) for d in jax.devices()]),
               starts=args.starts, steps=args.steps, dt=args.dt, maps={})
    with tempfile.TemporaryDirectory() as tmp:
        cache = os.path.join(tmp, "jaxcache")
        fields = {}
        for name, env in (("office", jf.example_environment("office")),
                          ("clutter30", random_clutter(1, n_obstacles=30))):
            field = jf.build_field(env)
            path = os.path.join(tmp, f"{name}.npz")
            jf.save_field(field, path)
            starts = sample_free(env, args.starts, 5)
            spath = os.path.join(tmp, f"{name}_starts.npy")
            np.save(spath, starts)
            st = steady_s(jf.load_field(path), starts, args.steps, args.dt)
            fields[name] = (path, spath)
            res["maps"][name] = dict(n_cells=int(field.n_cells),
                                     max_faces=int(field.geometry.max_faces), steady_s=st)
            log(f"{name}: {field.n_cells} cells, steady rollout {st:.3f} s")
        runs = {}
        plan = [("cold_no_cache", "office", True), ("first_process", "office", False),
                ("second_process", "office", False), ("unseen_map", "clutter30", False),
                ("unseen_map_again", "clutter30", False)]
        for key, name, off in plan:
            path, spath = fields[name]
            r = cli_rollout(path, spath, os.path.join(tmp, "traj.npz"), args.steps, args.dt,
                            cache, no_cache=off)
            r["map"] = name
            r["compile_s"] = max(0.0, r["rollout_line_s"] - res["maps"][name]["steady_s"])
            runs[key] = r
            log(f"{key} ({name}): process {r['process_wall_s']:.2f} s, rollout line "
                f"{r['rollout_line_s']:.2f} s, compile ~{r['compile_s']:.2f} s (trace "
                f"{r['trace_s']:.2f}, lower {r['lower_s']:.2f}, XLA {r['backend_compile_s']:.2f}; "
                f"{r['cache_hits']:.0f} hits, {r['cache_misses']:.0f} misses), "
                f"{r['cache_entries_after']} cache entries")
        res["runs"] = runs
    u = runs["unseen_map"]
    res["targets"] = dict(
        second_process_compile_lt_1s=dict(measured_s=runs["second_process"]["compile_s"],
                                          target_s=1.0,
                                          passed=runs["second_process"]["compile_s"] < 1.0),
        unseen_map_le_2x_cells_compile_lt_1s=dict(
            measured_s=u["compile_s"], target_s=1.0,
            cells=(res["maps"]["office"]["n_cells"], res["maps"]["clutter30"]["n_cells"]),
            passed=u["compile_s"] < 1.0),
    )
    json.dump(res, sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
