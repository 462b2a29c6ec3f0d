"""Figures of fields built from occupancy grids (docs/img/occupancy_*.png).

* `occupancy_building.png`: a seeded 400 x 300-pixel ROS map at 5 cm per pixel
  (20 m x 15 m: rooms, doors, furniture, pillars, unexplored patches), written as
  map_server YAML + PGM, read back with `jf.load_environment(..., goal=...)`; the
  field and 60 rollouts over the grid (occupied black, unknown grey);
* `occupancy_movingai.png`: the shipped MovingAI map `tests/data/movingai_small.map`
  with the goal of its first scenario and every scenario start.

Prints a JSON object with the facts the docs quote (cells, vertices, reached,
chords outside the free space, build seconds).

    python experiments/occupancy_figure.py [--out docs/img]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import shapely  # noqa: E402

import jaxfield as jf  # noqa: E402
from _occupancy_maps import rooms_and_clutter, write_ros  # noqa: E402
from jaxfield.plot import figure, save_figure  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def _facts(env, field, r) -> dict:
    pos = np.asarray(r.positions)
    lines = []
    for path in pos:
        keep = np.concatenate([[True], np.any(np.diff(path, axis=0) != 0, axis=1)])
        lines.append(shapely.linestrings(path[keep]) if keep.sum() > 1 else shapely.points(path[0]))
    covered = shapely.covered_by(np.array(lines), env.free)
    return {
        "grid_shape": list(env.grid.shape),
        "resolution": env.grid.resolution,
        "n_vertices": int(shapely.get_num_coordinates(env.free)),
        "n_cells": int(field.n_cells),
        "certified": bool(jf.certify(field).ok),
        "n_trajectories": int(pos.shape[0]),
        "reached": int(np.asarray(r.reached).sum()),
        "trajectories_with_a_chord_outside_free": int((~covered).sum()),
        "build_seconds": {k: round(v, 4) for k, v in field.info.build_seconds.items()},
    }


def building(out: str) -> dict:
    occ, unknown = rooms_and_clutter(300, 400, room=100, wall=3, door=22, boxes=40,
                                     box_size=(5, 18), pillars=10, pillar_radius=(3, 6),
                                     unknown_patches=4, seed=11)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_ros(os.path.join(tmp, "building.yaml"), occ, unknown, resolution=0.05)
        grid = jf.load_occupancy_grid(path)
        goal = grid.cell_centers(150, 200)
        while not grid.free[grid.cell_of(goal)]:  # nudge onto a free cell
            goal = goal + np.array([0.05, 0.0])
        env = jf.load_environment(path, goal=goal)
    field = jf.build_field(env)
    rng = np.random.default_rng(0)
    rows, cols = np.nonzero(grid.free)
    pick = rng.choice(len(rows), 400, replace=False)
    cand = grid.cell_centers(rows[pick], cols[pick])
    starts = cand[env.contains(cand)][:60]
    r = jf.rollout(field, starts, dt=0.02, steps=3000)
    fig = figure(field, r, title="ROS map_server grid (400 x 300 px, 5 cm): field over the grid")
    save_figure(fig, os.path.join(out, "occupancy_building.png"))
    return _facts(env, field, r)


def movingai(out: str) -> dict:
    data = os.path.join(ROOT, "tests", "data")
    sc = jf.load_scenarios(os.path.join(data, "movingai_small.scen"))
    env = jf.load_environment(os.path.join(data, "movingai_small.map"), goal=sc.goals[0],
                              starts=sc.starts)
    field = jf.build_field(env)
    r = jf.rollout(field, sc.starts, dt=0.02, steps=4000)
    fig = figure(field, r, title="MovingAI movingai_small.map: the 8 scenario starts, goal of the first")
    save_figure(fig, os.path.join(out, "occupancy_movingai.png"))
    facts = _facts(env, field, r)
    facts["optimal_octile_lengths"] = sc.optimal.tolist()
    return facts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "img"))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    print(json.dumps({"building": building(args.out), "movingai": movingai(args.out)}, indent=2))


if __name__ == "__main__":
    main()
