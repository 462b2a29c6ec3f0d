"""Box worlds in 3, 4 and 6 dimensions: build time, evaluation throughput,
success and collisions from random starts, certification; a 3-D figure.

    python experiments/nd_boxes.py                 # full run, JSON on stdout
    python experiments/nd_boxes.py --quick         # fewer starts / points
    python experiments/nd_boxes.py --continuous    # box coordinates not snapped to a lattice

Collisions are judged by exact coordinate tests on every saved state and on the
midpoint of every step between saved states, never by the library's locate.
By default the obstacle coordinates are snapped to a 0.01 lattice (a map in
centimetres); `--continuous` keeps them continuous, which produces slabs as
thin as 1e-5 (see docs/higher-dimensions.md).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxfield as jf  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def random_boxes(d, k, seed, lattice, size=(0.05, 0.15)):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(k):
        c = rng.random(d)
        s = rng.uniform(*size, d)
        b = np.clip(np.stack([c - s, c + s], 1), 0, 1)
        if lattice:
            b = np.round(b / lattice) * lattice
        if np.all(b[:, 1] > b[:, 0]):
            out.append(b)
    return out


def free_fn(boxes, d):
    def free(q):
        q = np.asarray(q, dtype=np.float64)
        ok = np.all((q >= 0) & (q <= 1), axis=-1)
        for b in boxes:
            ok &= ~np.all((q > b[:, 0]) & (q < b[:, 1]), axis=-1)
        return ok
    return free


def sample(free, d, n, rng):
    out = []
    while sum(map(len, out)) < n:
        q = rng.random((4 * n, d))
        out.append(q[free(q)])
    return np.concatenate(out)[:n]


def roomy_goal(cx):
    V = np.asarray(cx.vertex).reshape(cx.n_cells, -1, cx.dim)
    side = (V.max(1) - V.min(1)).min(1)
    return V[int(np.argmax(side))].mean(0) + 1e-4


def timed(fn, repeats=5):
    out = fn()
    jax.block_until_ready(out)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def world(d, k, seed, lattice, n_starts, dt, steps, rng, n_points=0, do_certify=True):
    boxes = random_boxes(d, k, seed, lattice)
    free = free_fn(boxes, d)
    bounds = np.array([[0.0, 1.0]] * d)
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        cx = jf.decompose_boxes(bounds, boxes)
        goal = roomy_goal(cx)
        field = jf.build_field(cx, goal=goal)
        walls.append(time.perf_counter() - t0)
    row = dict(d=d, n_boxes=len(boxes), lattice=lattice, n_cells=cx.n_cells,
               max_faces=int(field.geometry.normals.shape[1]),
               build_s_median_of_3=float(np.median(walls)), build_s_first=walls[0],
               stages_s=field.info.build_seconds, goal=goal.tolist(),
               goal_radius=float(field.geometry.goal_radius))
    log(f"d={d}: {cx.n_cells} cells, build {row['build_s_median_of_3']:.2f} s")
    if n_points:
        p = sample(free, d, n_points, rng)
        c = jf.locate(field, p)
        ok = np.asarray(c) >= 0
        p, c = jnp.asarray(p[ok], jnp.float32), c[ok]
        t = timed(lambda: jf.evaluate(field, p, cells=c))
        row["evaluate_known_cells"] = dict(points=int(len(p)), seconds=t, points_per_s=len(p) / t)
        t2 = timed(lambda: jf.evaluate(field, p))
        row["evaluate_with_location"] = dict(points=int(len(p)), seconds=t2, points_per_s=len(p) / t2)
        log(f"  evaluate known cells {len(p) / t / 1e6:.1f} M/s, with location {len(p) / t2 / 1e6:.1f} M/s")
    starts = sample(free, d, n_starts, rng)
    t0 = time.perf_counter()
    r = jf.rollout(field, starts, dt=dt, steps=steps)
    jax.block_until_ready(r.positions)
    P = np.asarray(r.positions)
    reached = np.asarray(r.reached)
    mid = 0.5 * (P[:, 1:] + P[:, :-1])
    coll = (~free(P.reshape(-1, d))).reshape(P.shape[:2]).any(1) | (~free(mid.reshape(-1, d))).reshape(mid.shape[:2]).any(1)
    row["rollout"] = dict(starts=n_starts, dt=dt, steps=steps, wall_s_incl_compile=time.perf_counter() - t0,
                          reached=int(reached.sum()), success_rate=float(reached.mean()),
                          trajectories_with_collision=int(coll.sum()),
                          non_finite=int((~np.isfinite(P)).any(axis=(1, 2)).sum()))
    log(f"  rollout {reached.mean() * 100:.1f}% reached, {int(coll.sum())} collided")
    if do_certify:
        t0 = time.perf_counter()
        cert = jf.certify(field)
        row["certify"] = dict(ok=bool(cert.ok), seconds=time.perf_counter() - t0,
                              violations=len(cert.violations))
        log(f"  certify ok={cert.ok} in {row['certify']['seconds']:.1f} s")
    return row, field, r, boxes


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--continuous", action="store_true")
    ap.add_argument("--figure", default="docs/img/nd_boxes_3d.png")
    ap.add_argument("--no-certify", action="store_true")
    args = ap.parse_args()
    lattice = None if args.continuous else 0.01
    rng = np.random.default_rng(0)
    q = args.quick
    out = dict(benchmark="nd_boxes", command=" ".join(sys.argv), jax=jax.__version__,
               devices=[str(x) for x in jax.devices()], cpu_count=os.cpu_count(), worlds=[])
    dt3 = 0.001 if args.continuous else 0.005
    row, field, r, boxes = world(3, 20, 0, lattice, 200 if q else 1000, dt3, 2500 if not args.continuous else 10000,
                                 rng, n_points=200_000 if q else 2_000_000, do_certify=not args.no_certify)
    out["worlds"].append(row)
    if args.figure:
        from jaxfield.plot import figure_nd, save_figure

        sub = jax.tree_util.tree_map(lambda a: a[:120] if getattr(a, "ndim", 0) >= 1 else a, r)
        fig = figure_nd(field, sub, boxes=boxes, title=f"3-D box world, {len(boxes)} boxes, {field.n_cells} cells")
        save_figure(fig, args.figure)
        out["figure"] = args.figure
    for d, k in ((4, 4), (6, 2)):
        row, *_ = world(d, k, d, 0.05, 100 if q else 500, 0.005, 2500, rng,
                        n_points=100_000 if q else 1_000_000, do_certify=not args.no_certify)
        out["worlds"].append(row)
    w3 = out["worlds"][0]
    out["targets"] = {
        "3d_build_lt_2s": w3["build_s_median_of_3"] < 2.0,
        "3d_eval_ge_5M_per_s": w3.get("evaluate_known_cells", {}).get("points_per_s", 0) >= 5e6,
        "3d_all_starts_reach_no_collision": w3["rollout"]["success_rate"] == 1.0
        and w3["rollout"]["trajectories_with_collision"] == 0,
        "3d_certifies": w3.get("certify", {}).get("ok"),
        "4d_6d_converge": all(w["rollout"]["success_rate"] == 1.0 for w in out["worlds"][1:]),
        "4d_6d_certify": (None if args.no_certify else all(w["certify"]["ok"] for w in out["worlds"][1:])),
    }
    print(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
