"""Issue 9 targets on a 10-obstacle map (discs and ellipses) and the comparison with
the polygonal pipeline on the same map with every obstacle approximated by a 64-gon.

    python experiments/cad_targets.py > cad.json   [--starts N] [--points N] [--no-polygon]

Prints one JSON object: CAD build time (decompose, build_field), cell counts,
evaluate throughput (with point location, float32, after warm-up), success and
collisions (checked with the obstacle polynomials in float64) of rollouts from N
random free starts; with the polygon comparison, cells and path length over the
shortest path (visibility-graph shortest path around the 64-gons, which are
circumscribed, so the polygonal free space lies inside the true one and its shortest
path is at most 0.12 % longer than the true shortest path).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import sympy  # noqa: E402

import jaxfield as jf  # noqa: E402
from jaxfield import cad as jc  # noqa: E402

X, Y = sympy.symbols("x y")
BOX = ((0, 10), (0, 10))
GOAL = (9.3, 9.1)
# (cx, cy, rx, ry): discs where rx == ry; rationals so the map is exact
OBST = [(2, 2, 1, 1), (5, 1.9, 1.3, 0.7), (8, 2.5, 0.8, 0.8), (1.7, 5.5, 0.7, 1.4),
        (4.6, 4.7, 1, 1), (7.6, 5.4, 1.4, 0.6), (2.6, 8.4, 1.1, 0.7), (5.6, 7.7, 0.6, 0.6),
        (8.2, 8.0, 0.5, 0.9), (6.4, 3.4, 0.3, 0.5)]


def obstacles():
    R = sympy.Rational
    return [((X - R(str(cx))) / R(str(rx))) ** 2 + ((Y - R(str(cy))) / R(str(ry))) ** 2 - 1
            for cx, cy, rx, ry in OBST]


def free_starts(cad, n, seed=0):
    rng = np.random.default_rng(seed)
    out = np.zeros((0, 2))
    while len(out) < n:
        p = rng.uniform(0.05, 9.95, (4 * n, 2))
        p = p[cad.is_free(p)]
        # keep away from the critical lines (measure zero; the field is defined there
        # but a start exactly on one is not in an open cell)
        out = np.concatenate([out, p])
    return out[:n]


def time_it(fn, *a, repeats=5):
    t = time.perf_counter()
    jax.block_until_ready(fn(*a))
    first = time.perf_counter() - t
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*a))
        ts.append(time.perf_counter() - t)
    return first, float(np.median(ts))


def path_length(pos):
    return float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)))


def polygon_map(n=64):
    import shapely
    holes = []
    for cx, cy, rx, ry in OBST:
        t = 2 * np.pi * (np.arange(n) + 0.5) / n
        k = 1 / np.cos(np.pi / n)  # circumscribed: the 64-gon contains the curve
        holes.append(np.stack([cx + k * rx * np.cos(t), cy + k * ry * np.sin(t)], 1))
    outer = shapely.box(BOX[0][0], BOX[1][0], BOX[0][1], BOX[1][1])
    free = outer.difference(shapely.union_all([shapely.Polygon(h) for h in holes]))
    return free, holes


class Shortest:
    """Visibility-graph shortest paths in the polygonal free space: the vertex-vertex
    graph is built once, each query adds its start (segments must lie in the closed
    free space)."""

    def __init__(self, free, holes, goal):
        import shapely
        self.shapely = shapely
        self.grown = free.buffer(1e-9)
        shapely.prepare(self.grown)
        self.verts = np.concatenate([np.asarray(goal, float)[None]] + holes)
        n = len(self.verts)
        W = np.zeros((n, n))
        for i in range(n):
            vis, d = self._visible(self.verts[i], self.verts[i + 1:])
            W[i, i + 1:] = np.where(vis, d, 0)
        self.W = W + W.T

    def _visible(self, p, targets):
        segs = self.shapely.linestrings(np.stack([np.repeat(p[None], len(targets), 0), targets], 1))
        return self.shapely.covered_by(segs, self.grown), np.linalg.norm(targets - p, axis=1)

    def length(self, start):
        from scipy.sparse.csgraph import dijkstra
        vis, d = self._visible(np.asarray(start, float), self.verts)
        n = len(self.verts)
        W = np.zeros((n + 1, n + 1))
        W[:n, :n] = self.W
        W[n, :n] = np.where(vis, d, 0)
        W[:n, n] = W[n, :n]
        return float(dijkstra(W, indices=n)[0])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=500)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--paths", type=int, default=50, help="starts for the path-length table")
    ap.add_argument("--no-polygon", action="store_true")
    a = ap.parse_args()
    out = {"machine": {"jax": jax.__version__, "devices": str(jax.devices()),
                       "cpu_count": os.cpu_count()}}
    t = time.perf_counter()
    cad = jc.decompose(obstacles(), BOX)
    t_dec = time.perf_counter() - t
    t = time.perf_counter()
    field = jc.build_field(cad, GOAL)
    t_build = time.perf_counter() - t
    out["cad"] = {"decompose_s": t_dec, "build_field_s": t_build, "total_s": t_dec + t_build,
                  "target_lt_10s": t_dec + t_build < 10, "counts": cad.counts,
                  "windows": field.info["windows"], "max_fit_error": field.info["max_fit_error"]}
    print(json.dumps(out["cad"]), file=sys.stderr)

    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 10, (a.points, 2))
    pts = pts[cad.is_free(pts)]
    pts = jax.numpy.asarray(pts, field.dtype)
    first, med = time_it(lambda p: jf.evaluate(field, p), pts)
    cells = jf.locate(field, pts)
    first_k, med_k = time_it(lambda p, c: jf.evaluate(field, p, cells=c), pts, cells)
    out["evaluate"] = {"n_points": int(pts.shape[0]), "dtype": str(field.dtype),
                       "with_location_points_per_s": pts.shape[0] / med,
                       "known_cells_points_per_s": pts.shape[0] / med_k,
                       "compile_s": first - med, "target_ge_1M": pts.shape[0] / med >= 1e6}
    if not a.no_polygon:
        # peer in the same run: the polygonal field of the 64-gon map, same points
        free, holes = polygon_map()
        t = time.perf_counter()
        pf = jf.build_field(jf.Environment(free, goal=GOAL))
        t_poly = time.perf_counter() - t
        _, med_p = time_it(lambda p: jf.evaluate(pf, p), pts)
        out["evaluate"]["polygon_64gon_with_location_points_per_s"] = pts.shape[0] / med_p
        out["evaluate"]["ratio_cad_to_polygon"] = med_p / med
    print(json.dumps(out["evaluate"]), file=sys.stderr)

    starts = free_starts(cad, a.starts)
    t = time.perf_counter()
    r = jf.rollout(field, starts, dt=0.02, steps=4000, save_every=4)
    jax.block_until_ready(r.reached)
    t_roll = time.perf_counter() - t
    pos = np.asarray(r.positions, float)
    fin = np.isfinite(pos).all(axis=2)
    coll = int((~cad.is_free(pos[fin])).sum())
    out["rollout"] = {"n_starts": a.starts, "dt": 0.02, "steps": 4000, "wall_s": t_roll,
                      "reached": int(np.sum(r.reached)), "success_rate": float(np.mean(r.reached)),
                      "saved_states_checked": int(fin.sum()), "collisions": coll,
                      "target_met": bool(np.all(r.reached)) and coll == 0}
    print(json.dumps(out["rollout"]), file=sys.stderr)

    if not a.no_polygon:
        sub = starts[: a.paths]
        rp = jf.rollout(pf, sub, dt=0.02, steps=4000)
        rc = jf.rollout(field, sub, dt=0.02, steps=4000)
        sp = Shortest(free, holes, GOAL)
        ratios_c, ratios_p = [], []
        pp = np.asarray(rp.positions, float).reshape(-1, 2)
        poly_coll = int((~cad.is_free(pp[np.isfinite(pp).all(1)])).sum())
        for i in range(len(sub)):
            L = sp.length(sub[i])
            if not (np.isfinite(L) and L > 0):
                continue
            if bool(rc.reached[i]):
                ratios_c.append(path_length(np.asarray(rc.positions[i], float)) / L)
            if bool(rp.reached[i]):
                ratios_p.append(path_length(np.asarray(rp.positions[i], float)) / L)
        out["comparison"] = {
            "cad": {"cells": len(cad.cells), "build_s": t_dec + t_build,
                    "path_over_shortest_median": float(np.median(ratios_c)),
                    "path_over_shortest_mean": float(np.mean(ratios_c)),
                    "reached": int(np.sum(rc.reached[: len(sub)]))},
            "polygon_64gon": {"cells": int(pf.geometry.n_cells), "build_s": t_poly,
                              "path_over_shortest_median": float(np.median(ratios_p)),
                              "path_over_shortest_mean": float(np.mean(ratios_p)),
                              "reached": int(np.sum(rp.reached[: len(sub)])),
                              "collisions_with_true_curves": poly_coll},
            "n_paths": len(sub)}
        print(json.dumps(out["comparison"]), file=sys.stderr)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
