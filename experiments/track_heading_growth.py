"""How much the heading error |e| of `nh.track` grows per step, float32 against float64.

The unicycle law keeps |e| non-increasing in continuous time, and the margin
bound of `docs/wheeled-robots.md` rests on it. This script tracks N random poses
(uniform headings) on the office map inflated by `Unicycle.inflation`, saving
every state, and reports per trajectory the largest one-step growth of |e|
before arrival (quantiles over trajectories), where the largest growth
happened (distance to the goal, the robot's speed), and the wall time of the
float32 run with `save_every=10` (first call, compiling, and a second one).

    python experiments/track_heading_growth.py [--poses 40] [--steps 4000]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaxfield as jf
from jaxfield import nonholonomic as nh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from maps import sample_free  # noqa: E402


def poses_on(env, n, seed=2):
    """n poses uniform in the free space with uniform headings (as wheeled_targets.py)."""
    pts = sample_free(env, n, seed=seed + 1, margin=1e-4)
    return np.c_[pts, np.random.default_rng(seed).uniform(-np.pi, np.pi, n)]


def growth(field, poses, robot, steps):
    r = nh.track(field, poses, robot, dt=0.02, steps=steps, save_every=1)
    e = np.abs(np.asarray(r.heading_error, np.float64))
    st = np.asarray(r.steps_to_goal)
    P = np.asarray(r.positions, np.float64)
    u = np.asarray(r.inputs, np.float64)
    goal = np.asarray(field.goal, np.float64)
    worst, where = [], []
    for i in range(len(poses)):
        k = st[i] if st[i] > 0 else e.shape[1]
        d = np.diff(e[i, :k])
        d = np.where(np.isfinite(d), d, -np.inf)
        j = int(np.argmax(d)) if len(d) else 0
        worst.append(float(max(d[j], 0.0)) if len(d) else 0.0)
        where.append((float(np.linalg.norm(P[i, j + 1, :2] - goal)), float(abs(u[i, min(j, u.shape[1] - 1), 0]))))
    worst = np.array(worst)
    big = [w for w, g in zip(where, worst) if g > 1e-2]
    return dict(
        reached=int(np.asarray(r.reached).sum()), of=len(poses),
        growth_quantiles={q: float(np.quantile(worst, q)) for q in (0.5, 0.9, 1.0)},
        rows_above_1e_3=int((worst > 1e-3).sum()), rows_above_1e_2=int((worst > 1e-2).sum()),
        at_growths_above_1e_2=dict(
            goal_distance_median=float(np.median([b[0] for b in big])) if big else None,
            speed_median=float(np.median([b[1] for b in big])) if big else None))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=40)
    ap.add_argument("--steps", type=int, default=4000)
    a = ap.parse_args(argv)
    env = jf.example_environment("office")
    robot = nh.Unicycle(v_max=1.0, omega_max=4.0)
    ei = env.inflate(robot.inflation)
    poses = poses_on(ei, a.poses)
    out = dict(poses=a.poses, steps=a.steps)
    field = jf.build_field(ei)
    out["float32"] = growth(field, poses, robot, a.steps)
    for key in ("first_track_s", "steady_track_s"):  # save_every=10 compiles once
        t = time.perf_counter()
        r = nh.track(field, poses, robot, dt=0.02, steps=a.steps, save_every=10)
        jax.block_until_ready(r.positions)
        out["float32"][key] = round(time.perf_counter() - t, 2)
    with jax.enable_x64(True):
        field64 = jf.build_field(ei)
        out["float64"] = growth(field64, poses, robot, a.steps)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
