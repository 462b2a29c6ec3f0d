"""Parking complexity (Figure 17, §1.9): manoeuvres of a car-like robot moving
sideways through a corridor of width eps, versus eps.

The configuration space of the car's reference point is the strip
`|x| <= eps / 2`, `-0.02 <= y <= L + 0.02`; the car must move by `L` along `y`
with heading `theta = 0`, i.e. along its wheel axis (the parking manoeuvre). The
holonomic path is the field's integral curve on the strip (its goal at `(0, L)`)
with `theta = 0` held; it is approximated with Reeds-Shepp steering (turning
radius 1) by `nh.approximate_holonomic`, greedy strategy (the farthest collision-
free piece from each configuration, which avoids the powers-of-two staircase of
plain bisection; the bisect strategy is reported too). Theory: manoeuvres grow
like eps^-2; the metric estimate of §1.9 is eps^-2 int |det(X1, X2, T)| ds = L / eps^2.

    python experiments/parking_complexity.py [--figure docs/img/wheeled_parking.png]

Prints JSON: per eps the manoeuvre counts, the metric estimate, and the fitted
exponents (least squares on log-log).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import shapely

import jaxfield as jf
from jaxfield import nonholonomic as nh


def corridor(eps, L):
    strip = shapely.box(-eps / 2, -0.02, eps / 2, L + 0.02)
    env = jf.Environment(strip, (0.0013 * eps, L))
    return env


def holonomic(env, L, n=200):
    """The field's integral curve from (0, 0) to the goal, theta = 0 held."""
    field = jf.build_field(env)
    g = np.asarray(field.geometry.goal, np.float64)
    H = nh.holonomic_path(field, [0.0, 0.0, 0.0], [g[0], g[1], 0.0])
    xy = H[1:-1, :2]
    cum = np.r_[0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    u = np.linspace(0, cum[-1], n)
    xy = np.c_[np.interp(u, cum, xy[:, 0]), np.interp(u, cum, xy[:, 1])]
    return np.c_[xy, np.zeros(n)]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--figure", default=None)
    ap.add_argument("--L", type=float, default=0.5)
    ap.add_argument("--eps", default="0.5,0.4,0.3,0.22,0.16,0.12,0.09,0.07,0.05")
    a = ap.parse_args(argv)
    L = a.L
    eps_list = [float(e) for e in a.eps.split(",")]
    rows = []
    keep = {}
    for eps in eps_list:
        env = corridor(eps, L)
        H = holonomic(env, L)
        est = nh.metric_complexity(H, eps)
        row = dict(eps=eps, metric_estimate=est)
        for strategy in ("greedy", "bisect"):
            t0 = time.perf_counter()
            fp = nh.approximate_holonomic(H, env, steering="reeds-shepp", r_min=1.0,
                                          step=eps / 40, strategy=strategy)
            row[f"maneuvers_{strategy}"] = fp.maneuvers
            row[f"pieces_{strategy}"] = fp.pieces
            row[f"seconds_{strategy}"] = time.perf_counter() - t0
            f = nh.check_feasible(fp.poses)
            row[f"lateral_{strategy}"] = f.lateral
            row[f"curvature_{strategy}"] = f.curvature
            line = shapely.LineString(fp.poses[:, :2])
            row[f"inside_{strategy}"] = bool(env.free.covers(line))
            if strategy == "greedy":
                keep[eps] = fp
        rows.append(row)
        print(json.dumps(row), flush=True)
    e = np.log([r["eps"] for r in rows])
    fit = {}
    for k in ("maneuvers_greedy", "maneuvers_bisect", "metric_estimate"):
        y = np.log([max(r[k], 1) for r in rows])
        slope, icpt = np.polyfit(e, y, 1)
        fit[k] = dict(exponent=float(slope), prefactor=float(np.exp(icpt)))
    ratio = [r["maneuvers_greedy"] / r["metric_estimate"] for r in rows]
    out = dict(L=L, r_min=1.0, rows=rows, fit=fit, maneuvers_over_estimate=ratio,
               eps_decades=float(np.log10(max(eps_list) / min(eps_list))))
    print(json.dumps(out, indent=1))
    Path(__file__).with_name("parking_complexity.json").write_text(json.dumps(out, indent=1))
    if a.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5),
                                     gridspec_kw=dict(width_ratios=[1.3, 1]))
        es = np.array([r["eps"] for r in rows])
        for k, mk, lab in (("maneuvers_greedy", "o-", "greedy"), ("maneuvers_bisect", "s--",
                                                                   "bisect")):
            ax.loglog(es, [r[k] for r in rows], mk,
                      label=f"{lab}: exponent {fit[k]['exponent']:.2f}")
        ax.loglog(es, [r["metric_estimate"] for r in rows], "k:",
                  label="metric estimate L / eps^2")
        ax.set_xlabel("corridor width eps")
        ax.set_ylabel("manoeuvres (cusps)")
        ax.legend()
        ax.set_title("car parking sideways, Reeds-Shepp (R = 1)")
        mid = sorted(keep)[len(keep) // 2]
        fp = keep[mid]
        bx.plot(*shapely.box(-mid / 2, -0.02, mid / 2, L + 0.02).exterior.xy, "k-")
        P = fp.poses
        d = np.r_[fp.directions, fp.directions[-1:]]
        bx.scatter(P[:, 0], P[:, 1], c=d, s=0.5, cmap="coolwarm")
        bx.set_aspect("equal")
        bx.set_title(f"eps = {mid}: {fp.maneuvers} cusps (red forward, blue back)")
        fig.tight_layout()
        fig.savefig(a.figure, dpi=110)


if __name__ == "__main__":
    main()
