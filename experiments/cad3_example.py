"""Issue 9, 3-D part: a box with two spheres and two cylinders (one along z running
through the box, one along x), its cylindrical algebraic decomposition and the smooth
feedback field; rollouts from random free starts.

    python experiments/cad3_example.py > cad3.json   [--starts N] [--steps S] [--figure PATH]

Prints one JSON object: build times (decompose, build_field), cell and face counts,
windows, the largest base-section fit error, evaluate throughput (with location,
after warm-up), and for N random free starts (seeded): reached, collisions checked
with the obstacle polynomials in float64 (not with the library's `locate`) at every
saved state (every RK4 step) and at every chord midpoint, steps to the goal, path
length over the straight distance; writes the figure (default
docs/img/cad3_example.png).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np
import sympy

import jaxfield as jf
from jaxfield import cad as jc

x, y, z = sympy.symbols("x y z")
R = sympy.Rational
BOX = ((-3, 3), (-3, 3), (-2, 2))
GOAL = (2.5, 2.5, 1.5)
SPHERES = [((R(-6, 5), R(4, 5), R(3, 10)), R(4, 5)), ((R(13, 10), -1, R(-1, 5)), R(9, 10))]
PILLAR = ((R(1, 5), R(-1, 10)), R(1, 2))  # along z, through the box: (x, y) centre, radius
TUBE = ((R(19, 10), R(-9, 10)), R(9, 20))  # along x, through the box: (y, z) centre, radius


def obstacles():
    obs = [(x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2 - r**2 for c, r in SPHERES]
    obs.append((x - PILLAR[0][0]) ** 2 + (y - PILLAR[0][1]) ** 2 - PILLAR[1] ** 2)
    obs.append((y - TUBE[0][0]) ** 2 + (z - TUBE[0][1]) ** 2 - TUBE[1] ** 2)
    return obs


def figure(cad, pos, reached, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 40), np.linspace(0, np.pi, 20))
    for c, r in SPHERES:
        c, r = [float(t) for t in c], float(r)
        ax.plot_surface(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),
                        c[2] + r * np.cos(v), color="0.6", alpha=0.45, linewidth=0)
    t, s = np.meshgrid(np.linspace(0, 2 * np.pi, 40), np.linspace(0, 1, 2))
    (px, py), pr = [float(a) for a in PILLAR[0]], float(PILLAR[1])
    ax.plot_surface(px + pr * np.cos(t), py + pr * np.sin(t), -2 + 4 * s, color="tab:brown",
                    alpha=0.35, linewidth=0)
    (ty, tz), tr = [float(a) for a in TUBE[0]], float(TUBE[1])
    ax.plot_surface(-3 + 6 * s, ty + tr * np.cos(t), tz + tr * np.sin(t), color="tab:olive",
                    alpha=0.35, linewidth=0)
    show = np.arange(min(40, len(pos)))
    for i in show:
        p = pos[i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.8, color="tab:blue" if reached[i] else "red")
        ax.scatter(*p[0], s=6, color="k")
    ax.scatter(*GOAL, s=80, marker="*", color="gold", edgecolor="k", zorder=5)
    ax.set_xlim(*BOX[0]), ax.set_ylim(*BOX[1]), ax.set_zlim(*BOX[2])
    ax.set_box_aspect((6, 6, 4))
    ax.set_xlabel("x"), ax.set_ylabel("y"), ax.set_zlabel("z")
    ax.set_title(f"{len(show)} of {len(pos)} trajectories (all {int(reached.sum())} reach the goal)")
    ax2 = fig.add_subplot(1, 2, 2)
    for c, r in SPHERES:
        ax2.add_patch(plt.Circle((float(c[0]), float(c[1])), float(r), color="0.6", alpha=0.5))
    ax2.add_patch(plt.Circle((px, py), pr, color="tab:brown", alpha=0.5))
    ax2.axhspan(ty - tr, ty + tr, color="tab:olive", alpha=0.3)
    for xc in cad.base.critical:
        ax2.axvline(xc, color="0.8", lw=0.6, ls="--")
    for i in show:
        ax2.plot(pos[i, :, 0], pos[i, :, 1], lw=0.7, color="tab:blue")
    ax2.plot(*GOAL[:2], marker="*", ms=14, color="gold", mec="k")
    ax2.set_xlim(*BOX[0]), ax2.set_ylim(*BOX[1]), ax2.set_aspect("equal")
    ax2.set_title(f"projection on (x, y); dashed: the {len(cad.base.critical)} critical x values")
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=200)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--figure", default=os.path.join(os.path.dirname(__file__), "..", "docs",
                                                     "img", "cad3_example.png"))
    args = ap.parse_args()
    out = {}
    t0 = time.perf_counter()
    cad = jc.decompose(obstacles(), BOX)
    out["decompose_s"] = round(time.perf_counter() - t0, 3)
    # the target (was a wall-clock assertion in tests/test_cad3.py)
    out["decompose_below_10s"] = out["decompose_s"] < 10
    t0 = time.perf_counter()
    field = jc.build_field(cad, GOAL)
    out["build_field_s"] = round(time.perf_counter() - t0, 3)
    out["counts"] = {k: (round(v, 3) if isinstance(v, float) else v)
                     for k, v in cad.counts.items()}
    out["windows"] = field.info["windows"]
    out["max_base_fit_error"] = field.info["max_fit_error"]
    out["dtype"] = str(field.dtype)

    rng = np.random.default_rng(args.seed)
    b = np.asarray(cad.box)
    pts = rng.uniform(b[:, 0], b[:, 1], (200_000, 3))
    pts = pts[cad.is_free(pts)]
    jf.evaluate(field, pts[:100_000]).block_until_ready()  # compile (same padded size)
    t0 = time.perf_counter()
    jf.evaluate(field, pts[:100_000]).block_until_ready()
    out["evaluate_points_per_s"] = round(100_000 / (time.perf_counter() - t0))

    starts = pts[100_000:100_000 + args.starts]
    t0 = time.perf_counter()
    r = jf.rollout(field, starts, dt=args.dt, steps=args.steps)
    pos = np.asarray(r.positions, float)
    out["rollout_s_with_compile"] = round(time.perf_counter() - t0, 2)
    reached = np.asarray(r.reached)
    states = pos.reshape(-1, 3)
    mids = (0.5 * (pos[:, 1:] + pos[:, :-1])).reshape(-1, 3)
    hit_state = ~cad.is_free(states)
    hit_mid = ~cad.is_free(mids)
    steps = np.asarray(r.steps_to_goal)
    length = np.linalg.norm(np.diff(pos, axis=1), axis=2).sum(axis=1)
    straight = np.linalg.norm(starts - np.asarray(GOAL), axis=1)
    out["rollout"] = {
        "starts": len(starts), "dt": args.dt, "steps": args.steps,
        "reached": int(reached.sum()),
        "states_checked": len(states), "collisions_states": int(hit_state.sum()),
        "chord_midpoints_checked": len(mids), "collisions_midpoints": int(hit_mid.sum()),
        "trajectories_with_collision": int((hit_state.reshape(len(starts), -1).any(1)
                                            | hit_mid.reshape(len(starts), -1).any(1)).sum()),
        "median_steps_to_goal": float(np.median(steps[reached])) if reached.any() else None,
        "max_steps_to_goal": int(steps[reached].max()) if reached.any() else None,
        "median_length_over_straight": round(float(np.median(length / straight)), 3),
    }
    cel = np.asarray(r.cells)
    succ = field.info["successor"]
    trans = [(cel[i, k], cel[i, k + 1]) for i in range(len(starts))
             for k in np.where(cel[i, 1:] != cel[i, :-1])[0]]
    exits = field.info["exit_face"]
    out["crossings"] = {
        "cell_changes": len(trans),
        "off_plan": int(sum(succ[a] != b_ for a, b_ in trans)),
        "through_x_faces": int(sum(cad.faces[exits[a]].level == 0 for a, _ in trans)),
        "through_faces_over_base_sections": int(sum(cad.faces[exits[a]].level == 1
                                                    for a, _ in trans)),
        "through_windows": int(sum(bool(field.has_window[a]) for a, _ in trans)),
    }
    out["target_met"] = bool(reached.all() and not hit_state.any() and not hit_mid.any())
    figure(cad, pos, reached, args.figure)
    out["figure"] = os.path.relpath(args.figure)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
