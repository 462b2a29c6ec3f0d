"""Path quality of the untuned field against the exact shortest path (issue 15).

For every map: the geodesic field (`build_field(env, plan="geodesic")`: geodesic
plan, route splits, geodesic families) and the paper's construction (the default:
`plan="dijkstra", face_field="normal", cell_field="exit-centroid"`), each rolled out from the same
random starts (safe stepping, the default `dt`, every state saved). A trajectory's
length is the sum of its chords plus the last state's distance to the goal; the
ratio divides it by the exact geodesic distance (`jf.geodesic_distance`, exact in
2-D: checked against a brute-force visibility graph in tests/test_geodesic.py).
Also reported: certify, the share of starts that reached the goal, saved states
and chords outside the free space (shapely), and the build time split.

    python experiments/path_quality.py [--starts 128] [--out experiments/results/path_quality.json]

Prints one JSON object (also written to `--out`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import shapely

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))

import jaxfield as jf  # noqa: E402
import maps  # noqa: E402


MAPS = {
    "office": lambda: jf.example_environment("office"),
    "rooms": lambda: maps.rooms_with_doors(0),
    "maze": lambda: maps.maze(0),
    "clutter50": lambda: maps.random_clutter(0, 50),
    "clutter400": lambda: maps.random_clutter(0, 400),
    "u_trap": maps.u_trap,
    "spiral": lambda: maps.spiral(0),
    "grid64": lambda: maps.random_grid(0, 64),
}

CONFIGS = {
    "geodesic": dict(plan="geodesic"),   # route splits and geodesic families follow
    "paper": {},                         # the default: plan="dijkstra", normal / exit-centroid
}


def lengths(positions, goal):
    out = []
    for p in np.asarray(positions, np.float64):
        p = p[np.all(np.isfinite(p), axis=1)]
        out.append(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() + np.linalg.norm(p[-1] - goal))
    return np.array(out)


def outside(free, positions) -> int:
    P = np.asarray(positions, np.float64)
    bad = 0
    for p in P:
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) > 1 and not shapely.covered_by(shapely.linestrings(p), free):
            bad += 1
    return bad


def run_map(name, env, n_starts, seed=1):
    starts = maps.sample_free(env, n_starts, seed)
    res = {}
    for cfg, kw in CONFIGS.items():
        t0 = time.perf_counter()
        field = jf.build_field(env, **kw)
        build = time.perf_counter() - t0
        cert = jf.certify(field)
        lo, hi = np.asarray(env.free.bounds).reshape(2, 2)
        diag = float(np.linalg.norm(hi - lo))
        dt = diag / 400
        r = jf.rollout(field, starts, dt=dt, steps=20 * 400)
        ratio = lengths(r.positions, np.asarray(env.goal)) / np.asarray(jf.geodesic_distance(field, starts))
        res[cfg] = dict(
            cells=int(field.n_cells), build_s=round(build, 3),
            build_split={k: round(v, 3) for k, v in field.info.build_seconds.items()},
            certify=bool(cert.ok), reached=float(np.mean(np.asarray(r.reached))),
            outside=outside(env.free, r.positions),
            median=round(float(np.median(ratio)), 4), p90=round(float(np.quantile(ratio, 0.9)), 4),
            max=round(float(ratio.max()), 4))
        print(name, cfg, res[cfg], file=sys.stderr, flush=True)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=128)
    ap.add_argument("--maps", nargs="*", default=list(MAPS))
    ap.add_argument("--out", default=os.path.join(HERE, "results", "path_quality.json"))
    a = ap.parse_args(argv)
    out = dict(starts=a.starts, maps={}, targets=dict(median=1.05, p90=1.15))
    for name in a.maps:
        out["maps"][name] = run_map(name, MAPS[name](), a.starts)
    d = [m["geodesic"] for m in out["maps"].values()]
    out["targets_met"] = dict(
        median=all(m["median"] <= 1.05 for m in d), p90=all(m["p90"] <= 1.15 for m in d),
        certify=all(m["certify"] for m in d), reached=all(m["reached"] == 1.0 for m in d),
        outside=all(m["outside"] == 0 for m in d))
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
