"""Write the small grid maps under `tests/data/` (seeded; rerun to regenerate them).

* `movingai_small.map` / `movingai_small.scen`: a 48 x 32 MovingAI octile map of
  rooms with doors, boxes, two obstacles that touch only at a corner and a few
  trees (`T`), and 8 start/goal problems with their optimal octile lengths;
* `ros_small.yaml` / `ros_small.pgm`: a 60 x 40 ROS map (0.1 m per pixel,
  origin (-2, -1.5, 0)) with map_saver's trinary pixels and unknown (grey 205)
  patches.

    python experiments/make_occupancy_data.py [--out tests/data]
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from _occupancy_maps import (  # noqa: E402
    rooms_and_clutter,
    write_movingai,
    write_ros,
    write_scenarios,
)


def movingai(out: str) -> None:
    occ, _ = rooms_and_clutter(32, 48, room=16, wall=1, door=4, boxes=8, box_size=(2, 4),
                               pillars=2, pillar_radius=(1, 2), seed=3)
    # two blocks that touch only at a corner (a diagonal pinch of the free space)
    occ[5:8, 5:8] = True
    occ[8:10, 8:11] = True
    trees = np.zeros_like(occ)
    trees[20:22, 30:33] = True
    occ |= trees
    free = ~occ
    path = write_movingai(os.path.join(out, "movingai_small.map"), occ, trees=trees)
    rng = np.random.default_rng(7)
    from scipy import ndimage

    lab, _ = ndimage.label(free)
    big = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    cells = np.argwhere(lab == big)  # (row, col)
    pairs = []
    while len(pairs) < 8:
        (sr, sc), (gr, gc) = cells[rng.integers(len(cells), size=2)]
        if abs(sr - gr) + abs(sc - gc) > 10:
            pairs.append(((int(sc), int(sr)), (int(gc), int(gr))))
    write_scenarios(os.path.join(out, "movingai_small.scen"), "movingai_small.map", free, pairs)
    print("wrote", path, "and movingai_small.scen")


def ros(out: str) -> None:
    occ, unknown = rooms_and_clutter(40, 60, room=20, wall=2, door=5, boxes=6, box_size=(2, 5),
                                     pillars=2, pillar_radius=(1, 3), unknown_patches=3, seed=5)
    path = write_ros(os.path.join(out, "ros_small.yaml"), occ, unknown, resolution=0.1,
                     origin=(-2.0, -1.5, 0.0))
    print("wrote", path, "and ros_small.pgm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    ap.add_argument("--out", default=os.path.join(root, "tests", "data"))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    movingai(args.out)
    ros(args.out)


if __name__ == "__main__":
    main()
