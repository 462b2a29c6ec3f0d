"""Seeded occupancy grids (rooms, doors, clutter) and writers for the two grid formats.

Shared by `bench_occupancy.py`, `occupancy_figure.py` and `make_occupancy_data.py`.
Arrays are in image order (row 0 = top) and `True` means occupied.

* `rooms_and_clutter`: a building of rectangular rooms with doors, boxes and round
  pillars (staircase outlines), optionally some unknown (unexplored) cells;
* `write_ros`: a ROS map_server YAML + PGM with map_saver's trinary pixels (free
  254, occupied 0, unknown 205) and the thresholds of the ROS map_server docs
  (0.65 / 0.196: with nav2 map_saver's default free_thresh 0.25 the grey 205,
  occupancy 0.196, would read back as free);
* `write_movingai` / `write_scenarios`: a MovingAI `.map` and `.scen`, with the
  optimal octile lengths computed here (8-connected, diagonal sqrt(2), no corner
  cutting) by scipy's Dijkstra.
"""

from __future__ import annotations

import math
import os

import numpy as np


def rooms_and_clutter(
    height: int,
    width: int,
    *,
    room: int = 200,
    wall: int = 3,
    door: int = 25,
    boxes: int = 300,
    box_size: tuple[int, int] = (4, 30),
    pillars: int = 60,
    pillar_radius: tuple[int, int] = (3, 10),
    unknown_patches: int = 0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """`(occupied, unknown)` bool arrays of shape `(height, width)`.

    Outer walls of thickness `wall`, a lattice of rooms of side `room` cells with
    one door of `door` cells in every wall between two rooms, `boxes` random
    rectangles and `pillars` random discs (both blocked), and `unknown_patches`
    rectangles of unknown cells (disjoint from `occupied`). Deterministic in `seed`.
    """
    rng = np.random.default_rng(seed)
    occ = np.zeros((height, width), dtype=bool)
    occ[:wall] = occ[-wall:] = True
    occ[:, :wall] = occ[:, -wall:] = True
    for k in range(room, height - wall, room):
        occ[k : k + wall, :] = True
    for k in range(room, width - wall, room):
        occ[:, k : k + wall] = True
    # a door in every wall segment between two rooms
    for k in range(room, height - wall, room):
        for j0 in range(0, width, room):
            j1 = min(j0 + room, width)
            if j1 - j0 > door + 2 * wall + 4:
                d = int(rng.integers(j0 + wall + 2, j1 - door - 2))
                occ[k : k + wall, d : d + door] = False
    for k in range(room, width - wall, room):
        for i0 in range(0, height, room):
            i1 = min(i0 + room, height)
            if i1 - i0 > door + 2 * wall + 4:
                d = int(rng.integers(i0 + wall + 2, i1 - door - 2))
                occ[d : d + door, k : k + wall] = False
    lo, hi = box_size
    for _ in range(boxes):
        r, c = rng.integers(wall, height - hi), rng.integers(wall, width - hi)
        h, w = rng.integers(lo, hi, size=2)
        occ[r : r + h, c : c + w] = True
    rlo, rhi = pillar_radius
    for _ in range(pillars):
        rad = int(rng.integers(rlo, rhi))
        r, c = rng.integers(wall + rad, height - wall - rad), rng.integers(wall + rad, width - wall - rad)
        yy, xx = np.mgrid[-rad : rad + 1, -rad : rad + 1]
        occ[r - rad : r + rad + 1, c - rad : c + rad + 1] |= yy**2 + xx**2 <= rad * rad
    unknown = np.zeros_like(occ)
    for _ in range(unknown_patches):
        h, w = rng.integers(max(2, room // 8), max(3, room // 3), size=2)
        r, c = rng.integers(0, height - h), rng.integers(0, width - w)
        unknown[r : r + h, c : c + w] = True
    unknown &= ~occ
    return occ, unknown


def write_ros(
    yaml_path: str,
    occupied: np.ndarray,
    unknown: np.ndarray | None = None,
    *,
    resolution: float = 0.05,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    image_suffix: str = ".pgm",
) -> str:
    """Write `yaml_path` and its image next to it (map_saver's trinary pixels)."""
    from PIL import Image

    img = np.full(occupied.shape, 254, dtype=np.uint8)
    if unknown is not None:
        img[unknown] = 205
    img[occupied] = 0
    base = os.path.splitext(os.path.basename(yaml_path))[0]
    image = base + image_suffix
    Image.fromarray(img, mode="L").save(os.path.join(os.path.dirname(yaml_path) or ".", image))
    with open(yaml_path, "w", encoding="utf-8") as fh:
        fh.write(
            f"image: {image}\n"
            "mode: trinary\n"
            f"resolution: {resolution!r}\n"
            f"origin: [{origin[0]!r}, {origin[1]!r}, {origin[2]!r}]\n"
            "negate: 0\n"
            "occupied_thresh: 0.65\n"
            "free_thresh: 0.196\n"
        )
    return yaml_path


def write_movingai(path: str, blocked: np.ndarray, *, trees: np.ndarray | None = None) -> str:
    """Write a MovingAI octile map: `.` free, `@` blocked, `T` where `trees` (blocked)."""
    h, w = blocked.shape
    chars = np.where(blocked, "@", ".")
    if trees is not None:
        chars = np.where(trees & blocked, "T", chars)
    with open(path, "w", encoding="ascii") as fh:
        fh.write(f"type octile\nheight {h}\nwidth {w}\nmap\n")
        for row in chars:
            fh.write("".join(row) + "\n")
    return path


def octile_graph(free: np.ndarray):
    """The MovingAI grid graph of `free` (image order), CSR: 8-connected, straight
    moves cost 1, diagonal sqrt(2), a diagonal move needs both cells beside it free
    (MovingAI's no-corner-cutting rule)."""
    from scipy.sparse import coo_matrix

    h, w = free.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, cost = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        lo, hi = max(0, -dc), w - max(0, dc)
        r0, r1 = slice(0, h - dr), slice(dr, h)
        c0, c1 = slice(lo, hi), slice(lo + dc, hi + dc)
        ok = free[r0, c0] & free[r1, c1]
        if dr and dc:
            ok &= free[r1, c0] & free[r0, c1]
        a, b = idx[r0, c0][ok], idx[r1, c1][ok]
        rows += [a, b]
        cols += [b, a]
        c = math.sqrt(2.0) if (dr and dc) else 1.0
        cost += [np.full(a.size, c), np.full(a.size, c)]
    return coo_matrix((np.concatenate(cost), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(h * w, h * w)).tocsr()


def octile_lengths(free: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Shortest 8-connected path lengths from cell `start = (row, col)` to every cell
    (inf where unreachable), over `octile_graph`."""
    from scipy.sparse.csgraph import dijkstra

    h, w = free.shape
    g = octile_graph(free)
    idx = np.arange(h * w).reshape(h, w)
    d = dijkstra(g, indices=idx[start])
    return d.reshape(h, w)


def write_scenarios(path: str, map_name: str, free: np.ndarray, pairs) -> str:
    """Write a version-1 `.scen` for `pairs` of MovingAI cells `((sx, sy), (gx, gy))`
    (x = column, y = row from the top); bucket = floor(optimal / 4)."""
    h, w = free.shape
    lines = ["version 1"]
    for (sx, sy), (gx, gy) in pairs:
        d = octile_lengths(free, (sy, sx))[gy, gx]
        if not np.isfinite(d):
            raise ValueError(f"no path from ({sx}, {sy}) to ({gx}, {gy})")
        lines.append(f"{int(d // 4)}\t{map_name}\t{w}\t{h}\t{sx}\t{sy}\t{gx}\t{gy}\t{d:.8f}")
    with open(path, "w", encoding="ascii") as fh:
        fh.write("\n".join(lines) + "\n")
    return path
