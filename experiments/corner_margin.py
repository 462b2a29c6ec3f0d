"""Study: the geodesic face fields' margin (`field_options["geodesic_margin"]`),
what it does to how close trajectories pass obstacle corners and what it costs in
path length.

Where a face the plan crosses meets a wall at an obstacle corner that the
shortest paths bend around, the geodesic face vector points along the face into
that corner, and the wall's vector along the wall into it: both only `margin`
(a cosine) off the face. The flow then contracts into the corner: a trajectory
passes it at a clearance that shrinks exponentially with 1 / margin, and a fixed
step longer than that clearance cannot follow it (safe stepping shortens the
step to dt / 256 at most, then the row halts).

Prints ONE JSON object (progress on stderr). Per map and margin, the same Q
seeded starts:
* `clearance`: the least distance of any saved state to the free space's
  boundary over a fine rollout (dt = diagonal / 2000, every 4th state), in map
  diagonals; min and 1st percentile over trajectories;
* per dt (diagonal / 400 and the coarse diagonal / 100): success, halted rows,
  shortened steps, trajectory length (saved states + the rest to the goal) over
  the exact shortest path (`jf.geodesic_distance`), median / p90 over the
  trajectories that arrived, and the steady wall time of the rollout (second call).

    python experiments/corner_margin.py > experiments/results/corner_margin.json   # ~4 min
    python experiments/corner_margin.py --maps spiral --margins 0.05 0.15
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
from path_quality import lengths  # noqa: E402

MAPS = {
    "spiral": lambda: test_maps.spiral(0),
    "spiral3": lambda: test_maps.spiral(1, turns=3),
    "maze": lambda: test_maps.maze(0),
    "office": lambda: jf.example_environment("office"),
    "u_trap": test_maps.u_trap,
    "floor_plan": lambda: test_maps.rooms_with_doors(0),
    "clutter400": lambda: test_maps.random_clutter(0, n_obstacles=400),
    "grid64": lambda: test_maps.random_grid(0),
}


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def clearance(env, field, starts, diag):
    r = jf.rollout(field, starts, dt=diag / 2000, steps=20000, save_every=4)
    P = np.asarray(r.positions, np.float64)
    per = np.array([shapely.distance(shapely.points(p[np.all(np.isfinite(p), axis=1)]),
                                     env.free.boundary).min() for p in P]) / diag
    return dict(min=float(per.min()), p1=float(np.percentile(per, 1)),
                reached=float(np.asarray(r.reached).mean()))


def run(field, starts, exact, dt, steps):
    jf.rollout(field, starts, dt=dt, steps=steps)     # compile
    t0 = time.perf_counter()
    r = jf.rollout(field, starts, dt=dt, steps=steps)
    jax.block_until_ready(r.positions)
    wall = time.perf_counter() - t0
    ok = np.asarray(r.reached)
    ratio = lengths(r.positions, np.asarray(field.goal))[ok] / exact[ok]
    return dict(success=float(ok.mean()), halted=int(np.asarray(r.halted).sum()),
                shortened=int(np.asarray(r.shortened).sum()), wall_s=wall,
                length_median=float(np.median(ratio)) if ok.any() else None,
                length_p90=float(np.percentile(ratio, 90)) if ok.any() else None)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--maps", nargs="*", default=list(MAPS))
    ap.add_argument("--margins", nargs="*", type=float, default=[0.05, 0.1, 0.15, 0.2])
    ap.add_argument("--queries", type=int, default=128)
    args = ap.parse_args(argv)
    out = dict(queries=args.queries, device=str(jax.devices()[0]), maps={})
    for name in args.maps:
        env = MAPS[name]()
        starts = test_maps.sample_free(env, args.queries, seed=3)
        lo, hi = np.asarray(env.free.bounds).reshape(2, 2)
        diag = float(np.linalg.norm(hi - lo))
        rows = {}
        for margin in args.margins:
            field = jf.build_field(env, field_options=dict(geodesic_margin=margin))
            exact = np.asarray(jf.geodesic_distance(field, starts), np.float64)
            row = dict(clearance=clearance(env, field, starts[:32], diag))
            for label, dt, steps in (("dt_diag/400", diag / 400, 4000), ("dt_diag/100", diag / 100, 1200)):
                row[label] = run(field, starts, exact, dt, steps)
            rows[str(margin)] = row
            log(name, margin, json.dumps(row))
        out["maps"][name] = rows
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
