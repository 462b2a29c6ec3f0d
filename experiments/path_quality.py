"""Path quality of the untuned field against the exact shortest path and a peer (issue 15).

For every map: the geodesic field (the 2-D default, named here `plan="geodesic"`:
geodesic plan, route splits, geodesic families) and the paper's construction
(`plan="dijkstra"`: normal face fields, exit-centroid cell fields), each rolled out
from the same random starts (safe stepping, dt = diagonal / 400, every state saved).
In the same run, the peers users compare with: scikit-fmm's fast-marching distance
to the goal on grids of spacing h (default 0.02 and 0.1 m), followed by
normalised gradient descent (bilinear gradient, steps of min(dt, h) up to the
same path length, the field rollout's goal tolerance), and OMPL's RRT* (default 1
s per start, the raster validity checker of bench_peers.py, no simplification). A trajectory's length is the sum of
its chords plus the last state's distance to the goal, over the starts that
reached it; the ratio divides it by the exact geodesic distance
(`jf.geodesic_distance`, exact in 2-D: checked against a brute-force visibility
graph in tests/test_geodesic.py). Also reported: certify, the share of starts
that reached the goal, trajectories whose saved states or chords leave the free
space (shapely), and the build (or fast-marching) time.

    python experiments/path_quality.py [--starts 128] [--fmm 0.02 0.1] [--no-fmm]
        [--ompl RRTstar] [--ompl-time 1] [--no-ompl] [--out experiments/results/path_quality.json]

Prints one JSON object (also written to `--out`). The peers need scikit-fmm and
OMPL (`pip install -e .[bench]`); one not installed is left out and the JSON's
"peer_missing" says so.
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
    "geodesic": dict(plan="geodesic"),   # the 2-D default: route splits, geodesic families
    "paper": dict(plan="dijkstra"),      # the paper's: normal / exit-centroid families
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


def ratios(positions, goal, exact, reached) -> dict:
    """Length over the exact shortest path, over the starts that reached the goal
    (one left circling in place would count its loops)."""
    reached = np.asarray(reached, bool)
    if not reached.any():
        return dict(median=None, p90=None, max=None)
    ratio = lengths(np.asarray(positions)[reached], goal) / exact[reached]
    return dict(median=round(float(np.median(ratio)), 4), p90=round(float(np.quantile(ratio, 0.9)), 4),
                max=round(float(ratio.max()), 4))


def run_fmm(env, starts, h, dt, steps, tol, exact) -> dict:
    """scikit-fmm's distance on an h-grid, then normalised gradient descent with
    steps of min(dt, h) (a step longer than a grid cell skips the gradient's
    turns in a door; the step cap grows to cover the same path length)."""
    from bench_peers import bilinear_grad, descend, fmm_precompute

    t0 = time.perf_counter()
    d, gx, gy, _ = fmm_precompute(env, h)
    pre = time.perf_counter() - t0
    lo = np.asarray(env.bounds[0], np.float64)
    goal = np.asarray(env.goal, np.float64)
    step_len = min(dt, h)
    t0 = time.perf_counter()
    P, done = descend(lambda x: bilinear_grad(gx, gy, lo, h, x), starts, goal, step_len,
                      int(np.ceil(steps * dt / step_len)), tol)
    return dict(h=h, step=step_len, grid=list(d.shape), precompute_s=round(pre, 3),
                descent_s=round(time.perf_counter() - t0, 3), reached=float(done.mean()),
                outside=outside(env.free, P), **ratios(P, goal, exact, done))


def run_ompl(env, starts, planner, time_limit, tol, exact) -> dict:
    """OMPL's `planner` from scratch per start, `time_limit` seconds each, the
    raster validity checker of bench_peers.py (exact fallback near obstacles)."""
    from ompl import util as ou

    from bench_peers import run_ompl as plan_all

    ou.setLogLevel(ou.LogLevel.LOG_WARN)  # its log lines go to stdout, the JSON's stream
    o = plan_all(env, starts, exact, planner, time_limit, False, tol, return_paths=True)
    goal = np.asarray(env.goal, np.float64)
    ok = np.array([len(p) > 1 and np.linalg.norm(p[-1] - goal) <= tol * (1 + 1e-6)
                   for p in o["paths"]])
    T = max(len(p) for p in o["paths"])
    P = np.full((len(starts), max(T, 1), 2), np.nan)
    for i, p in enumerate(o["paths"]):
        P[i, :len(p)] = p
    bad = sum(1 for p in o["paths"] if len(p) > 1
              and not shapely.covered_by(shapely.linestrings(p), env.free))
    return dict(planner=planner, time_limit_s=time_limit, solve_median_s=round(o["solve_median_s"], 3),
                reached=float(ok.mean()), outside=bad, **ratios(P, goal, exact, ok))


def run_map(name, env, n_starts, fmm=(), ompl=None, seed=1):
    starts = maps.sample_free(env, n_starts, seed)
    res = {}
    lo, hi = np.asarray(env.free.bounds).reshape(2, 2)
    dt = float(np.linalg.norm(hi - lo)) / 400
    exact = tol = None
    for cfg, kw in CONFIGS.items():
        t0 = time.perf_counter()
        field = jf.build_field(env, **kw)
        build = time.perf_counter() - t0
        cert = jf.certify(field)
        r = jf.rollout(field, starts, dt=dt, steps=20 * 400)
        if exact is None:  # the same for every field: the exact distance of the map
            exact = np.asarray(jf.geodesic_distance(field, starts), np.float64)
            tol = 0.25 * float(field.geometry.goal_radius)   # rollout's default goal_tol
        res[cfg] = dict(
            cells=int(field.n_cells), build_s=round(build, 3),
            build_split={k: round(v, 3) for k, v in field.info.build_seconds.items()},
            certify=bool(cert.ok), reached=float(np.mean(np.asarray(r.reached))),
            outside=outside(env.free, r.positions), **ratios(r.positions, env.goal, exact, r.reached))
        print(name, cfg, res[cfg], file=sys.stderr, flush=True)
    for h in fmm:
        res[f"fmm h={h}"] = run_fmm(env, starts, h, dt, 20 * 400, tol, exact)
        print(name, f"fmm h={h}", res[f"fmm h={h}"], file=sys.stderr, flush=True)
    if ompl is not None:
        planner, limit = ompl
        key = f"ompl {planner} {limit:g} s"
        res[key] = run_ompl(env, starts, planner, limit, tol, exact)
        print(name, key, res[key], file=sys.stderr, flush=True)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=128)
    ap.add_argument("--maps", nargs="*", default=list(MAPS))
    ap.add_argument("--fmm", type=float, nargs="+", default=[0.02, 0.1], metavar="H",
                    help="scikit-fmm grid spacings (default 0.02 0.1)")
    ap.add_argument("--no-fmm", action="store_true", help="leave scikit-fmm out")
    ap.add_argument("--ompl", default="RRTstar", metavar="PLANNER",
                    help="OMPL geometric planner (default RRTstar)")
    ap.add_argument("--ompl-time", type=float, default=1.0, metavar="S",
                    help="OMPL time limit per start (default 1 s)")
    ap.add_argument("--no-ompl", action="store_true", help="leave OMPL out")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "path_quality.json"))
    a = ap.parse_args(argv)
    fmm = [] if a.no_fmm else a.fmm
    out = dict(starts=a.starts, maps={}, targets=dict(median=1.05, p90=1.15))
    if fmm:
        try:
            import skfmm  # noqa: F401
        except ImportError:
            print("scikit-fmm is not installed (pip install -e .[bench]): no peer",
                  file=sys.stderr)
            out["peer_missing"] = ["scikit-fmm"]
            fmm = []
    ompl = None if a.no_ompl else (a.ompl, a.ompl_time)
    if ompl is not None:
        try:
            from ompl import geometric  # noqa: F401
        except ImportError:
            print("OMPL is not installed (pip install -e .[bench]): no OMPL peer",
                  file=sys.stderr)
            out["peer_missing"] = out.get("peer_missing", []) + ["ompl"]
            ompl = None
    for name in a.maps:
        out["maps"][name] = run_map(name, MAPS[name](), a.starts, fmm, ompl)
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
