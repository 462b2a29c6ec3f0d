"""Steps `jf.tune` needs to reach a path-quality target, from the paper's field and
from the geodesic default (issue 15: "tuning starts from the geodesic default").

For each map and starting field (`paper`: `plan="dijkstra"`, normal / exit-centroid
families; `geodesic`: the 2-D default), tune for each objective on training
starts and, every `--every` Adam steps, measure the iterate on *held-out* starts
(the rollout and metrics of `tune_quality.py`, dt 0.02, safe stepping):

* `length`: target median length <= 1.02 x the exact shortest path;
* `bending`: target mean total bending <= 1.5 x the mean bending of the exact
  shortest paths from the same starts (the taut string of the globally shortest
  corridor, not the plan's).

Reports the first measured step at which the target holds (0: the starting field
already meets it; null: not within `--steps`), the curve of both metrics, and
whether every measured iterate certifies. Prints one JSON object (also `--out`).

    python experiments/tune_steps.py                          # u_trap, maze, spiral
    python experiments/tune_steps.py --maps u_trap --steps 60 --every 10
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import jax  # noqa: E402

import jaxfield as jf  # noqa: E402
from maps import sample_free  # noqa: E402
from _shortest import ShortestPaths  # noqa: E402
from tune_quality import MAPS, evaluate_field  # noqa: E402

STARTS = {"paper": dict(plan="dijkstra"), "geodesic": {}}
TARGETS = {"length": 1.02, "bending": 1.5}


def met(objective, m, sp_bending) -> bool:
    if objective == "length":
        v = m["length_over_shortest_median"]
        return v is not None and m["success"] == 1.0 and v <= TARGETS["length"]
    return m["success"] == 1.0 and m["bending"] <= TARGETS["bending"] * sp_bending


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", default="u_trap,maze,spiral")
    p.add_argument("--objectives", default="length,bending")
    p.add_argument("--steps", type=int, default=100, help="Adam steps")
    p.add_argument("--every", type=int, default=10, help="measure every k-th iterate")
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--train", type=int, default=64)
    p.add_argument("--test", type=int, default=200)
    p.add_argument("--dt", type=float, default=0.02)
    p.add_argument("--out", default=str(HERE / "results" / "tune_steps.json"))
    a = p.parse_args(argv)
    out = dict(targets=TARGETS, steps=a.steps, every=a.every, lr=a.lr, train=a.train,
               test=a.test, runs=[])
    for name in a.maps.split(","):
        env = MAPS[name]()
        train, test = sample_free(env, a.train, seed=1), sample_free(env, a.test, seed=2)
        sp = ShortestPaths(env.free, env.goal)
        shortest = sp.lengths(test)
        sp_bending = float(np.mean([sp.bending(x) for x in test]))
        for start, kw in STARTS.items():
            field = jf.build_field(env, **kw)
            for obj in a.objectives.split(","):
                curve, certified = [], []

                def measure(k, f, value):
                    if k % a.every:
                        return
                    _, m = evaluate_field(f, env, test, shortest, a.dt)
                    certified.append(bool(jf.certify(f).ok))
                    curve.append(dict(step=k, train_loss=float(value),
                                      length_median=m["length_over_shortest_median"],
                                      bending=m["bending"], success=m["success"],
                                      collisions=m["collisions"], met=met(obj, m, sp_bending)))
                    print(name, start, obj, curve[-1], file=sys.stderr, flush=True)

                t0 = time.perf_counter()
                # steps + 1 updates so that the iterate after `steps` updates is measured
                jf.tune(field, train, loss=obj, steps=a.steps + 1, learning_rate=a.lr,
                        key=jax.random.PRNGKey(0), callback=measure)
                first = next((c["step"] for c in curve if c["met"]), None)
                run = dict(map=name, start=start, objective=obj, cells=int(field.n_cells),
                           shortest_path_bending=sp_bending, steps_to_target=first,
                           all_certified=all(certified), tune_seconds=time.perf_counter() - t0,
                           curve=curve)
                out["runs"].append(run)
                Path(a.out).parent.mkdir(parents=True, exist_ok=True)
                Path(a.out).write_text(json.dumps(out, indent=1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
