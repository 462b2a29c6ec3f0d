"""Occupancy grid -> environment -> field, on a real-sized generated map (issue 17).

A seeded 2,000 x 2,000-pixel building at 5 cm per pixel (100 m x 100 m): 10 m
rooms with 15 cm walls and 1.25 m doors, furniture boxes, round pillars (staircase
outlines) and unexplored (unknown) patches, written as a ROS map_server YAML +
PGM. Then, timed stage by stage in one process:

* `load`: `jf.load_occupancy_grid` (YAML + PGM with Pillow, map_server thresholds);
* `polygonise`: `OccupancyGrid.free_space` (4-connected component of the goal,
  exact cell-edge outline; with `--simplify`, also the shrink-only simplification);
* `environment`: `jf.Environment(...)` (validation and cleaning, notches at corner
  touches);
* `decompose`, `plan`, `pack`: `jf.build_field`'s own stages
  (`field.info.build_seconds`), and `build_field` wall time;
* `total`: `load_environment(path, goal=...)` + `build_field`, the 5 s target.

A floor is measured in the same run: reading the PGM into a numpy array and
labelling its free cells (`scipy.ndimage.label`), the least any grid pipeline
does per pixel; `ratio_total_to_floor` compares against it (absolute times on
this shared machine are noisy, ratios less so).

    python experiments/bench_occupancy.py > occupancy.json
    python experiments/bench_occupancy.py --size 1000 --simplify 0.1 --repeats 3

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

import jaxfield as jf  # noqa: E402
from _occupancy_maps import rooms_and_clutter, write_ros  # noqa: E402


def _floor(image_path: str) -> float:
    from PIL import Image
    from scipy import ndimage

    t = time.perf_counter()
    with Image.open(image_path) as img:
        arr = np.asarray(img)
    ndimage.label(arr > 250)
    return time.perf_counter() - t


def run_once(yaml_path: str, goal, simplify: float) -> dict:
    import jax
    import shapely

    out = {}
    t0 = time.perf_counter()
    grid = jf.load_occupancy_grid(yaml_path)
    t1 = time.perf_counter()
    free = grid.free_space(goal=goal, simplify=simplify)
    t2 = time.perf_counter()
    env = jf.Environment(free, goal, None, grid)
    t3 = time.perf_counter()
    field = jf.build_field(env)
    jax.block_until_ready(field.geometry.normals)
    t4 = time.perf_counter()
    sec = field.info.build_seconds
    out["seconds"] = {
        "load": t1 - t0,
        "polygonise": t2 - t1,
        "environment": t3 - t2,
        "decompose": sec.get("decompose"),
        "plan": sec.get("plan"),
        "pack": sec.get("pack"),
        "build_field": t4 - t3,
    }
    # the user's two calls, as the CLI makes them
    t5 = time.perf_counter()
    env2 = jf.load_environment(yaml_path, goal=goal, simplify=simplify)
    t6 = time.perf_counter()
    field2 = jf.build_field(env2)
    jax.block_until_ready(field2.geometry.normals)
    t7 = time.perf_counter()
    out["seconds"]["total"] = t7 - t5
    out["seconds"]["total_load_environment"] = t6 - t5
    out["seconds"]["total_build_field"] = t7 - t6
    out["n_vertices"] = int(shapely.get_num_coordinates(env.free))  # rings closed: +1 each
    out["n_holes"] = int(sum(len(p.interiors) for p in env.components))
    out["n_cells"] = int(field.n_cells)
    out["max_faces"] = int(field.geometry.max_faces)
    out["n_unreachable"] = int(field.info.plan.n_unreachable)
    out["free_area_m2"] = float(env.free.area)
    out["free_cells_area_m2"] = float(grid.free.sum() * grid.resolution**2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2000, help="pixels per side (default 2000)")
    ap.add_argument("--resolution", type=float, default=0.05, help="metres per pixel")
    ap.add_argument("--simplify", type=float, nargs="*", default=[0.0, 0.1],
                    help="simplify tolerances (metres) to run (default 0 and 0.1)")
    ap.add_argument("--repeats", type=int, default=2, help="runs per tolerance (median kept)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    n = args.size
    scale = n / 2000.0
    occ, unknown = rooms_and_clutter(
        n, n, room=max(20, int(200 * scale)), wall=3, door=25,
        boxes=int(1500 * scale**2), pillars=int(400 * scale**2),
        unknown_patches=int(20 * scale**2), seed=args.seed,
    )
    with tempfile.TemporaryDirectory() as tmp:
        yaml_path = write_ros(os.path.join(tmp, "building.yaml"), occ, unknown,
                              resolution=args.resolution, origin=(-10.0, -5.0, 0.0))
        grid = jf.load_occupancy_grid(yaml_path)
        # goal: the free cell farthest from any obstacle in the middle fifth of the map
        from scipy import ndimage

        clearance = ndimage.distance_transform_edt(grid.free)
        lo, hi = 2 * n // 5, 3 * n // 5
        r, c = np.unravel_index(np.argmax(clearance[lo:hi, lo:hi]), (hi - lo, hi - lo))
        goal = grid.cell_centers(r + lo, c + lo)
        floor = statistics.median(_floor(yaml_path[:-5] + ".pgm") for _ in range(3))
        runs = []
        for tol in args.simplify:
            reps = [run_once(yaml_path, goal, tol) for _ in range(max(1, args.repeats))]
            med = {key: statistics.median(r["seconds"][key] for r in reps)
                   for key in reps[0]["seconds"]}
            row = {k2: v for k2, v in reps[0].items() if k2 != "seconds"}
            row["simplify_m"] = tol
            row["seconds"] = med
            row["seconds_all_runs"] = [r["seconds"] for r in reps]
            row["ratio_total_to_floor"] = med["total"] / floor
            row["target_total_lt_5s"] = bool(med["total"] < 5.0)
            runs.append(row)
    import jax
    import shapely

    print(json.dumps({
        "benchmark": "bench_occupancy",
        "command": " ".join(["python", "experiments/bench_occupancy.py", *sys.argv[1:]]),
        "pixels": int(n * n),
        "shape": [n, n],
        "resolution_m": args.resolution,
        "free_cells": int(grid.free.sum()),
        "unknown_cells": int((grid.values < 0).sum()),
        "goal": [float(goal[0]), float(goal[1])],
        "floor_read_and_label_s": floor,
        "runs": runs,
        "machine": {
            "cpu_count": os.cpu_count(),
            "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            "platform": platform.platform(),
            "python": platform.python_version(),
            "jax": jax.__version__,
            "shapely": shapely.__version__,
            "geos": ".".join(map(str, shapely.geos_version)),
            "numpy": np.__version__,
        },
    }, indent=2))


if __name__ == "__main__":
    main()
