"""Benchmark: closing a door with `field.with_faces` vs rebuilding the field.

Maps: an nx x ny grid of 4 x 4 rooms, 0.15-thick walls, one 0.9-wide door per wall
at a seeded position (plus a table in ~half the rooms), goal in the top-right room.
The door closed is the one in the first vertical wall of the bottom row.

* `with_faces`: `field.with_faces(closed=faces)` with the faces that shut that door
  (faces between cells on opposite sides of the wall line where one cell meets the
  door gap): replan + reassign, same decomposition and location grid;
* `rebuild`: `jf.build_field` of the same map with the door gap made a wall
  (what you would do without `with_faces`): decompose + plan + pack.

Both results are certified (`jf.certify`), and the with_faces field is checked to
route no trajectory through the shut door (starts in the bottom-left room).
Timing: one warm-up call, then `repeats` timed calls; median and min reported.
Prints ONE JSON object to stdout.

    python experiments/bench_with_faces.py              # sizes 3x2, 10x10, 30x30
    python experiments/bench_with_faces.py --quick      # 3x2, 10x10
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import warnings

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402
import shapely  # noqa: E402
from shapely.geometry import box  # noqa: E402

import jaxfield as jf  # noqa: E402


def rooms(nx, ny, seed=0):
    rng = np.random.default_rng(seed)
    c, t, door = 4.0, 0.15, 0.9
    walls, gaps = [], {}
    for i in range(1, nx):
        x = i * c
        for j in range(ny):
            y0, y1 = j * c, (j + 1) * c
            d = rng.uniform(y0 + 0.4, y1 - 0.4 - door)
            walls += [box(x - t / 2, y0 - t / 2, x + t / 2, d), box(x - t / 2, d + door, x + t / 2, y1 + t / 2)]
            gaps[("v", i, j)] = box(x - t / 2, d, x + t / 2, d + door)
    for j in range(1, ny):
        y = j * c
        for i in range(nx):
            x0, x1 = i * c, (i + 1) * c
            d = rng.uniform(x0 + 0.4, x1 - 0.4 - door)
            walls += [box(x0 - t / 2, y - t / 2, d, y + t / 2), box(d + door, y - t / 2, x1 + t / 2, y + t / 2)]
    furniture = []
    for i in range(nx):
        for j in range(ny):
            if rng.random() < 0.5:
                cx, cy = (i + rng.uniform(0.4, 0.6)) * c, (j + rng.uniform(0.4, 0.6)) * c
                furniture.append(box(cx - 0.5, cy - 0.3, cx + 0.5, cy + 0.3))
    free = box(0, 0, nx * c, ny * c).difference(shapely.union_all(walls + furniture))
    goal = np.array([(nx - 0.5) * c + 0.123, (ny - 0.5) * c + 1.137])  # off the table
    return jf.Environment(free, goal), gaps[("v", 1, 0)], 1 * c


def door_faces(field, gap, x_wall):
    cx = field.info.complex
    touch = shapely.intersects(cx.polygons(), gap.buffer(1e-6))
    side = cx.centroids[:, 0] < x_wall
    a, fa, b, _ = cx.interior_faces()
    return [(int(i), int(j)) for i, j, k in zip(a, fa, b) if side[i] != side[k] and (touch[i] or touch[k])]


def timed(fn, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, dict(median_s=statistics.median(ts), min_s=min(ts), times_s=ts)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    sizes = [(3, 2), (10, 10)] if args.quick else [(3, 2), (10, 10), (30, 30)]
    rows = []
    for nx, ny in sizes:
        env, gap, xw = rooms(nx, ny)
        field = jf.build_field(env)
        faces = door_faces(field, gap, xw)
        shut_env = jf.Environment(shapely.difference(env.free, gap.buffer(1e-9, join_style="mitre")), env.goal)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            shut, t_wf = timed(lambda: field.with_faces(closed=faces), args.repeats)
            rebuilt, t_rb = timed(lambda: jf.build_field(shut_env), args.repeats)
        starts = []
        rng = np.random.default_rng(1)
        while len(starts) < 30:
            p = rng.uniform([0.2, 0.2], [3.8, 3.8])
            if shut_env.free.contains(shapely.Point(p)) and shut_env.free.boundary.distance(shapely.Point(p)) > 0.05:
                starts.append(p)
        r = jf.rollout(shut, np.array(starts), dt=0.02, steps=20000)
        crossed = shapely.intersects(shapely.linestrings(np.asarray(r.positions)), gap)
        row = dict(
            rooms=f"{nx}x{ny}", n_cells=field.n_cells, n_faces_closed=len(faces),
            with_faces=t_wf, rebuild=t_rb,
            speedup_median=t_rb["median_s"] / t_wf["median_s"],
            with_faces_certifies=jf.certify(shut).ok, rebuild_certifies=jf.certify(rebuilt).ok,
            unreachable_after=int(shut.info.plan.n_unreachable),
            starts_reached=float(np.asarray(r.reached).mean()),
            trajectories_through_shut_door=int(crossed.sum()),
        )
        print(f"{nx}x{ny}: {field.n_cells} cells, with_faces {1e3 * t_wf['median_s']:.2f} ms, rebuild "
              f"{1e3 * t_rb['median_s']:.2f} ms, x{row['speedup_median']:.1f}", file=sys.stderr)
        rows.append(row)
    out = dict(benchmark="with_faces_vs_rebuild", command=" ".join(sys.argv), repeats=args.repeats,
               jax_version=jf.__version__ and __import__("jax").__version__, rows=rows,
               target_speedup_ge_10=all(r["speedup_median"] >= 10 for r in rows if r["n_cells"] >= 500))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
