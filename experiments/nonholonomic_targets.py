"""Targets of issue 7 (nonholonomic geometry), measured, with a JSON summary on stdout.

    python experiments/nonholonomic_targets.py [--skip-stretch] [--figure docs/img/nonholonomic_singular_locus.png]

* degree of nonholonomy of the car with n trailers at a random regular point
  (n = 1..4) and at the all-perpendicular configuration (n = 1..3, and n = 4 as a
  stretch), each timed (wall clock, cold: includes tracing the fields);
* the growth-vector map over a 100 x 100 grid (10^4 configurations) of the relative
  angles of the car with 2 trailers, timed, and its figure;
* ball-box exponents (fitted slopes of the reachable extents) for the unicycle and
  the car with 1 trailer.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from jaxfield import nonholonomic as nh  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-stretch", action="store_true")
    ap.add_argument("--figure", default=None, help="write the singular-locus map here (.png)")
    ap.add_argument("--grid", type=int, default=100)
    args = ap.parse_args()
    out = {"degree": [], "machine_cpus": os.cpu_count()}
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 4):
        s = nh.car_with_trailers(n)
        q = rng.uniform(-3, 3, size=n + 3)
        t = time.perf_counter()
        f = nh.flag(s, q)
        out["degree"].append({"n": n, "config": "regular", "degree": len(f.growth),
                              "expected": n + 2, "seconds": time.perf_counter() - t,
                              "smallest_kept": min(f.kept_min),
                              "largest_dropped": max(f.dropped_max)})
        print(out["degree"][-1], file=sys.stderr)
    for n in (1, 2, 3, 4):
        if n == 4 and args.skip_stretch:
            continue
        s = nh.car_with_trailers(n)
        q = nh.all_perpendicular(n, theta0=0.2)
        for L in (None, nh.fibonacci(n + 3)):
            t = time.perf_counter()
            f = nh.flag(s, q, max_length=L)
            out["degree"].append({"n": n, "config": "all-perpendicular", "max_length": L,
                                  "degree": len(f.growth), "expected": nh.fibonacci(n + 3),
                                  "seconds": time.perf_counter() - t,
                                  "smallest_kept": min(f.kept_min),
                                  "largest_dropped": max(f.dropped_max)})
            print(out["degree"][-1], file=sys.stderr)

    # growth map, car with 2 trailers
    s = nh.car_with_trailers(2)
    G = args.grid
    g = np.linspace(-math.pi, math.pi, G + 1)[:-1]
    A, B = np.meshgrid(g, g, indexing="ij")
    Q = np.zeros((A.size, 5))
    Q[:, 2] = 0.3
    Q[:, 3] = Q[:, 2] + A.ravel()
    Q[:, 4] = Q[:, 3] + B.ravel()
    t = time.perf_counter()
    D = nh.degree_map(s, Q, 5)
    tmap = time.perf_counter() - t
    vals, counts = np.unique(D, return_counts=True)
    out["growth_map"] = {"configurations": int(A.size), "seconds": tmap,
                         "degrees": {int(v): int(c) for v, c in zip(vals, counts)}}
    print(out["growth_map"], file=sys.stderr)
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 4.3))
        im = ax[0].pcolormesh(g, g, D.reshape(G, G).T, shading="nearest", cmap="viridis")
        ax[0].set_xlabel(r"$\theta_1-\theta_0$")
        ax[0].set_ylabel(r"$\theta_2-\theta_1$")
        ax[0].set_title("car with 2 trailers: degree of nonholonomy")
        fig.colorbar(im, ax=ax[0], ticks=[4, 5])
        # strata for n = 3 on theta_2 - theta_1 = pi/2: beta_6 against theta_3 - theta_2
        s3 = nh.car_with_trailers(3)
        d3 = np.linspace(-math.pi, math.pi, 721)
        d3 = np.unique(np.concatenate([d3, [math.pi / 4, -3 * math.pi / 4, math.pi / 2,
                                             -math.pi / 2, -math.pi / 4, 3 * math.pi / 4]]))
        Q3 = np.zeros((len(d3), 6))
        Q3[:, 2] = 0.1
        Q3[:, 3] = 0.5
        Q3[:, 4] = 0.5 + math.pi / 2
        Q3[:, 5] = Q3[:, 4] + d3
        D3 = nh.degree_map(s3, Q3, 8)
        ax[1].plot(d3, D3, ".", ms=3)
        ax[1].set_xlabel(r"$\theta_3-\theta_2$  (with $\theta_2-\theta_1=\pi/2$)")
        ax[1].set_ylabel("degree of nonholonomy")
        ax[1].set_title("car with 3 trailers: strata of §2.7")
        ax[1].set_yticks([6, 7, 8])
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
        out["figure"] = args.figure

    out["ball_box"] = []
    for name, s, q in [("unicycle", nh.unicycle(), np.array([0.3, -0.2, 0.7])),
                       ("car_with_1_trailer", nh.car_with_trailers(1),
                        np.array([0.1, 0.2, 0.3, 0.9]))]:
        for kind in ("bang-bang", "piecewise"):
            t = time.perf_counter()
            bb = nh.reachable_box(s, q, samples=4000, kind=kind)
            out["ball_box"].append({"model": name, "kind": kind, "weights": list(bb.weights),
                                    "exponents": [round(float(e), 4) for e in bb.exponents],
                                    "max_abs_error": float(np.max(np.abs(
                                        bb.exponents - np.array(bb.weights)))),
                                    "eps": [float(e) for e in bb.eps],
                                    "seconds": time.perf_counter() - t})
            print(out["ball_box"][-1], file=sys.stderr)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
