"""Benchmark: the first query on a second map in the same Python process, with the
public functions' in-process shape sharing (`jaxfield._field.pack.in_process`, the
default for small work) and without it (`JAXFIELD_SHARED_SHAPES=0`).

Prints ONE JSON object to stdout. Each case runs in a fresh subprocess: build the
packaged office map (A) and `random_clutter(1, n_obstacles=30)` of `tests/maps.py`
(B, about 1.5x A's cells; the counts are in the output), roll out and evaluate A (its compilations), then
time B's first `rollout` (16 starts x 400 RK4 steps) and first `evaluate` (300
points, located), then the same calls again (steady). **first** - **steady** is
what the new map paid for compiling. Both modes run in this run, alternating,
`--repeats` times each; the medians are reported, and the ratio of B's first
rollout without sharing to with it.

    python experiments/bench_shared.py > experiments/results/bench_shared.json   # ~2 min
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import textwrap

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

CHILD = textwrap.dedent(
    """
    import json, sys, time
    sys.path[:0] = [{root!r}, {tests!r}]
    import numpy as np, jax
    import jaxfield as jf
    from maps import random_clutter, sample_free

    def timed(fn):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        return time.perf_counter() - t0

    office_env = jf.example_environment("office")
    office = jf.build_field(office_env)
    env = random_clutter(1, n_obstacles=30)
    clutter = jf.build_field(env)
    kw = dict(dt=0.05, steps=400)
    starts = sample_free(env, 16, seed=0)
    pts = sample_free(env, 300, seed=1)
    jax.block_until_ready(jf.rollout(office, sample_free(office_env, 16, seed=0), **kw).positions)
    jax.block_until_ready(jf.evaluate(office, sample_free(office_env, 300, seed=1)))
    out = dict(
        rollout_first_s=timed(lambda: jf.rollout(clutter, starts, **kw).positions),
        evaluate_first_s=timed(lambda: jf.evaluate(clutter, pts)),
        rollout_steady_s=timed(lambda: jf.rollout(clutter, starts, **kw).positions),
        evaluate_steady_s=timed(lambda: jf.evaluate(clutter, pts)),
        cells=[int(office.n_cells), int(clutter.n_cells)],
    )
    print(json.dumps(out))
    """
)


def child(shared: bool) -> dict:
    env = dict(os.environ, JAXFIELD_SHARED_SHAPES="1" if shared else "0", JAX_PLATFORMS="cpu")
    code = CHILD.format(root=ROOT, tests=os.path.join(ROOT, "tests"))
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="subprocesses per mode (3)")
    args = ap.parse_args(argv)
    runs = {True: [], False: []}
    for i in range(args.repeats):
        for shared in (False, True):
            r = child(shared)
            runs[shared].append(r)
            print(f"run {i + 1}, shared={shared}: second map's first rollout "
                  f"{r['rollout_first_s']:.2f} s, steady {r['rollout_steady_s']:.3f} s", file=sys.stderr)
    import jax

    res = dict(benchmark="bench_shared", command=" ".join([os.path.basename(sys.executable), *sys.argv]),
               machine=dict(jax=jax.__version__, cpu_count=os.cpu_count()),
               cells=runs[True][0]["cells"], repeats=args.repeats)
    for shared, name in ((True, "shared"), (False, "own_shapes")):
        res[name] = {k: statistics.median(r[k] for r in runs[shared])
                     for k in ("rollout_first_s", "rollout_steady_s", "evaluate_first_s",
                               "evaluate_steady_s")}
    s, o = res["shared"], res["own_shapes"]
    res["rollout_compile_s"] = dict(shared=s["rollout_first_s"] - s["rollout_steady_s"],
                                    own_shapes=o["rollout_first_s"] - o["rollout_steady_s"])
    res["evaluate_compile_s"] = dict(shared=s["evaluate_first_s"] - s["evaluate_steady_s"],
                                     own_shapes=o["evaluate_first_s"] - o["evaluate_steady_s"])
    res["first_rollout_ratio_own_to_shared"] = o["rollout_first_s"] / s["rollout_first_s"]
    json.dump(res, sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
