"""Tuning speed (issue 5 target): a ~400-cell map, 256 training starts x 400
integration steps, 200 Adam steps, on this CPU.

Reports the compile time of the step apart from the run time, the time per Adam
step, the whole `tune` wall time (target < 120 s), and, measured in the same run
as a peer, the forward-only rollout of the same batch and horizon: the one the
loss differentiates (plain stepping; the ratio step / forward says what the
reverse pass costs, and `training_starts_reached` how many of its trajectories
arrive), and with safe stepping (what `rollout` gives users). Prints JSON.

    python experiments/bench_tune.py [--cells 400] [--steps 200] [--integrator heun]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxfield as jf  # noqa: E402
from jaxfield._rollout import _rollout  # noqa: E402
from maps import random_clutter, sample_free  # noqa: E402


def clutter_with_cells(target: int):
    """The seeded clutter map whose convex decomposition has about `target` cells."""
    best = None
    for n in (60, 90, 120, 150, 180, 220, 260):
        env = random_clutter(seed=0, n_obstacles=n)
        field = jf.build_field(env)
        if best is None or abs(field.n_cells - target) < abs(best[1].n_cells - target):
            best = (env, field, n)
        if field.n_cells >= target:
            break
    return best


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cells", type=int, default=400)
    p.add_argument("--train", type=int, default=256)
    p.add_argument("--horizon", type=int, default=400)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--integrator", default="heun")
    args = p.parse_args(argv)
    env, field, n_obs = clutter_with_cells(args.cells)
    starts = jnp.asarray(sample_free(env, args.train, seed=1), field.dtype)
    ts = jf.make_step(field, "bending", horizon=args.horizon, integrator=args.integrator,
                      learning_rate=0.1)
    z, state = ts.init()
    t = time.perf_counter()
    z1, s1, v = ts.step(z, state, starts)
    jax.block_until_ready(v)
    first = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(5):
        z1, s1, v = ts.step(z1, s1, starts)
    jax.block_until_ready(v)
    per_step = (time.perf_counter() - t) / 5
    # peers: the forward rollout alone, same batch, horizon and integrator: the one
    # the loss differentiates (plain stepping, safe=False), and with safe stepping
    args_f = (jnp.asarray(ts.dt, field.dtype), jnp.asarray(0.25 * float(field.geometry.goal_radius),
                                                          field.dtype))
    fwd = {}
    for safe in (False, True):
        kw = dict(steps=args.horizon, save_every=1, stop_when_done=False,
                  integrator=args.integrator, summary_only=False, safe=safe)
        jax.block_until_ready(_rollout(field, starts, *args_f, **kw).positions)
        t = time.perf_counter()
        for _ in range(5):
            r = _rollout(field, starts, *args_f, **kw)
        jax.block_until_ready(r.positions)
        fwd[safe] = (time.perf_counter() - t) / 5
        if not safe:
            reached = float(np.mean(np.asarray(r.reached)))
    # the whole tune() call, as a user runs it (compiles again: a fresh optimiser state)
    t = time.perf_counter()
    tuned, hist = jf.tune(field, starts, loss="bending", steps=args.steps, horizon=args.horizon,
                          integrator=args.integrator, learning_rate=0.1)
    wall = time.perf_counter() - t
    cert = jf.certify(tuned)
    out = dict(
        map=f"random_clutter(seed=0, n_obstacles={n_obs})", cells=field.n_cells,
        train=args.train, horizon=args.horizon, adam_steps=args.steps, integrator=args.integrator,
        dt=ts.dt, first_step_seconds_incl_compile=first, seconds_per_step=per_step,
        forward_rollout_seconds=fwd[False], step_over_forward=per_step / fwd[False],
        forward_safe_rollout_seconds=fwd[True], training_starts_reached=reached,
        tune_wall_seconds=wall, target_seconds=120.0, target_met=bool(wall < 120.0),
        loss_first=float(hist.loss[0]), loss_best=float(hist.loss[hist.best_step]),
        certified=bool(cert.ok), devices=[str(d) for d in jax.devices()],
    )
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
