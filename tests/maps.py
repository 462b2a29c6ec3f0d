"""Seeded generators of small test environments (host side, numpy + shapely).

Every generator is a pure function of its arguments and returns a
`jaxfield._geometry.env.Environment` whose free space is one connected component with the
goal strictly inside and a few starts. Goals are jittered so that their x or y never
coincides with a vertex coordinate. Each map stays below ~400 vertices.

Import from tests as `from maps import ALL_MAPS, sample_free` (pytest puts `tests/`
on `sys.path`).
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPolygon, Polygon, box

from jaxfield._geometry.env import Environment

__all__ = [
    "ALL_MAPS",
    "maze",
    "random_clutter",
    "rooms_with_doors",
    "sample_free",
    "spiral",
    "u_trap",
]


def sample_free(env: Environment, n: int, seed: int = 0, *, margin: float = 1e-3) -> np.ndarray:
    """`n` points, uniform in the free space, at distance >= `margin * env.diameter`
    from its boundary. Returns an `(n, 2)` float64 array (rejection sampling).
    """
    rng = np.random.default_rng(seed)
    lo, hi = env.bounds
    clearance = margin * env.diameter
    boundary = env.free.boundary
    shapely.prepare(boundary)
    out: list[np.ndarray] = []
    have = 0
    batch = max(64, 4 * n)
    for _ in range(1000):
        if have >= n:
            break
        pts = lo + (hi - lo) * rng.random((batch, 2))
        ok = shapely.contains_xy(env.free, pts[:, 0], pts[:, 1])
        pts = pts[ok]
        if len(pts):
            d = shapely.distance(boundary, shapely.points(pts))
            pts = pts[d >= clearance]
        out.append(pts)
        have += len(pts)
    else:  # pragma: no cover - only for degenerate maps
        raise RuntimeError(f"sample_free: found {have} of {n} points")
    return np.concatenate(out)[:n].astype(np.float64)


def _goal_component(free, goal) -> Polygon:
    """The connected component of `free` containing `goal`."""
    parts = list(free.geoms) if isinstance(free, MultiPolygon) else [free]
    for p in parts:
        if shapely.contains_xy(p, goal[0], goal[1]):
            return p
    raise AssertionError(f"goal {goal} is not in the free space")


def _finish(free, goal, n_starts: int, seed: int) -> Environment:
    env = Environment(_goal_component(free, goal), goal)
    return env.with_starts(sample_free(env, n_starts, seed + 1, margin=5e-3))


def rooms_with_doors(seed: int = 0) -> Environment:
    """A 12 x 8 box split into a 3 x 2 grid of rooms by 0.15-thick walls.

    Each wall between two adjacent rooms has one 0.9-wide door at a seeded position,
    so the free space is connected (with cycles). A table sits in some rooms.
    """
    rng = np.random.default_rng(seed)
    W, H, nx, ny, t, door = 12.0, 8.0, 3, 2, 0.15, 0.9
    cw, ch = W / nx, H / ny
    walls = []
    for i in range(1, nx):  # vertical walls at x = i * cw, one segment per row of rooms
        x = i * cw
        for j in range(ny):
            y0, y1 = j * ch, (j + 1) * ch
            d = rng.uniform(y0 + 0.4, y1 - 0.4 - door)
            walls += [
                box(x - t / 2, y0 - t / 2, x + t / 2, d),
                box(x - t / 2, d + door, x + t / 2, y1 + t / 2),
            ]
    for j in range(1, ny):  # horizontal walls
        y = j * ch
        for i in range(nx):
            x0, x1 = i * cw, (i + 1) * cw
            d = rng.uniform(x0 + 0.4, x1 - 0.4 - door)
            walls += [
                box(x0 - t / 2, y - t / 2, d, y + t / 2),
                box(d + door, y - t / 2, x1 + t / 2, y + t / 2),
            ]
    furniture = []
    for i in range(nx):
        for j in range(ny):
            if rng.random() < 0.6:
                cx = (i + rng.uniform(0.35, 0.65)) * cw
                cy = (j + rng.uniform(0.35, 0.65)) * ch
                a, b = rng.uniform(0.3, 0.7), rng.uniform(0.2, 0.5)
                furniture.append(box(cx - a, cy - b, cx + a, cy + b))
    free = box(0.0, 0.0, W, H).difference(shapely.union_all(walls + furniture))
    # goal in the top-right room, jittered away from any vertex coordinate
    goal = None
    for _ in range(100):
        g = np.array([(nx - 1 + rng.uniform(0.2, 0.8)) * cw, (ny - 1 + rng.uniform(0.2, 0.8)) * ch])
        if shapely.contains_xy(free, *g) and free.boundary.distance(shapely.Point(g)) > 0.3:
            goal = g
            break
    assert goal is not None
    return _finish(free, goal, 8, seed)


def maze(seed: int = 0, n: int = 6) -> Environment:
    """An `n` x `n` grid maze (unit cells) carved by a seeded depth-first search.

    Walls are 0.1-thick rectangles on the uncarved cell edges; the outer boundary is
    the square `[0, n]^2`. The carved edges form a spanning tree, so the free space is
    one connected component. Goal near the centre of cell `(n-1, n-1)`.
    """
    rng = np.random.default_rng(seed)
    t = 0.1
    open_edges: set[tuple[tuple[int, int], tuple[int, int]]] = set()
    seen = {(0, 0)}
    stack = [(0, 0)]
    while stack:
        c = stack[-1]
        nbrs = [
            (c[0] + dx, c[1] + dy)
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= c[0] + dx < n and 0 <= c[1] + dy < n and (c[0] + dx, c[1] + dy) not in seen
        ]
        if not nbrs:
            stack.pop()
            continue
        nb = nbrs[rng.integers(len(nbrs))]
        open_edges.add((min(c, nb), max(c, nb)))
        seen.add(nb)
        stack.append(nb)
    walls = []
    for i in range(n):
        for j in range(n):
            if i + 1 < n and ((i, j), (i + 1, j)) not in open_edges:  # wall on x = i + 1
                walls.append(box(i + 1 - t / 2, j - t / 2, i + 1 + t / 2, j + 1 + t / 2))
            if j + 1 < n and ((i, j), (i, j + 1)) not in open_edges:  # wall on y = j + 1
                walls.append(box(i - t / 2, j + 1 - t / 2, i + 1 + t / 2, j + 1 + t / 2))
    free = box(0.0, 0.0, float(n), float(n))
    if walls:
        free = free.difference(shapely.union_all(walls))
    goal = np.array([n - 0.5 + rng.uniform(-0.2, 0.2), n - 0.5 + rng.uniform(-0.2, 0.2)])
    return _finish(free, goal, 6, seed)


def _l_shape(s: float) -> np.ndarray:
    return s * np.array([(0, 0), (1, 0), (1, 0.35), (0.35, 0.35), (0.35, 1), (0, 1)]) - s * 0.5


def _u_shape(s: float) -> np.ndarray:
    return s * np.array(
        [(0, 0), (1, 0), (1, 1), (0.7, 1), (0.7, 0.3), (0.3, 0.3), (0.3, 1), (0, 1)]
    ) - s * 0.5


def random_clutter(seed: int = 0, n_obstacles: int = 50) -> Environment:
    """`n_obstacles` random obstacles in a 10 x 10 box: convex polygons (3-6 vertices)
    mixed with rotated L and U shapes; they may overlap each other and the boundary.

    Obstacles are kept 0.4 away from the goal; the free space is the goal's connected
    component of what remains (cut-off pockets are dropped).
    """
    rng = np.random.default_rng(seed)
    goal = np.array([8.5, 8.5]) + rng.uniform(-0.3, 0.3, size=2)
    gpt = shapely.Point(goal)
    obstacles = []
    while len(obstacles) < n_obstacles:
        c = rng.uniform(0.0, 10.0, size=2)
        kind = rng.random()
        s = rng.uniform(0.3, 0.8)
        if kind < 0.6:
            k = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0, 2 * np.pi, size=k))
            rad = s * rng.uniform(0.5, 0.8, size=k)
            xy = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
            poly = shapely.convex_hull(shapely.multipoints(xy))
            if not isinstance(poly, Polygon) or poly.area < 0.02:
                continue
            xy = np.asarray(poly.exterior.coords)[:-1]
        else:
            xy = _l_shape(s * 1.4) if kind < 0.8 else _u_shape(s * 1.4)
        th = rng.uniform(0, 2 * np.pi)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        poly = Polygon(xy @ rot.T + c)
        if poly.distance(gpt) < 0.4:
            continue
        obstacles.append(poly)
    free = box(0.0, 0.0, 10.0, 10.0).difference(shapely.union_all(obstacles))
    return _finish(free, goal, 8, seed)


def u_trap() -> Environment:
    """The classic potential-field trap: a U-shaped obstacle in a 10 x 6 box whose
    mouth opens away from the goal (to the left), with the starts inside the U.
    """
    u = Polygon(
        [(3.0, 1.5), (6.0, 1.5), (6.0, 4.5), (3.0, 4.5)]
        + [(3.0, 4.2), (5.7, 4.2), (5.7, 1.8), (3.0, 1.8)]
    )
    free = box(0.0, 0.0, 10.0, 6.0).difference(u)
    goal = np.array([8.613, 3.071])
    starts = np.array([[4.61, 3.03], [5.23, 2.41], [4.07, 3.66], [5.41, 3.52]])
    return Environment(free, goal, starts)


def spiral(seed: int = 0, turns: int = 2) -> Environment:
    """A square spiral corridor (pitch 1, wall thickness 0.15) with the goal at its
    centre; the starts lie in the outer part of the map.
    """
    rng = np.random.default_rng(seed)
    dirs = [(1, 0), (0, 1), (-1, 0), (0, -1)]
    pts = [(0.0, 0.0)]
    for k in range(4 * turns):
        length = k // 2 + 1
        dx, dy = dirs[k % 4]
        x, y = pts[-1]
        pts.append((x + dx * length, y + dy * length))
    wall = LineString(pts).buffer(0.075, cap_style="flat", join_style="mitre")
    half = turns + 0.6
    free = box(-half, -half, half, half).difference(wall)
    goal = np.array([0.5, 0.5]) + rng.uniform(-0.12, 0.12, size=2)
    env = Environment(_goal_component(free, goal), goal)
    # starts in the outer ring of the map (at least `turns` from the centre in max-norm)
    cand = sample_free(env, 400, seed + 1, margin=5e-3)
    cand = cand[np.max(np.abs(cand), axis=1) > turns - 0.2]
    return env.with_starts(cand[:6])


def random_grid(seed: int = 0, n: int = 64) -> Environment:
    """An n x n occupancy grid (resolution 1, origin 0) of random blocked cells
    (18 %, many touching only at corners), the goal at the top right; the 4 x 4
    corners at the goal and opposite it are free."""
    rng = np.random.default_rng(seed)
    occ = rng.random((n, n)) < 0.18
    occ[:4, -4:] = occ[-4:, :4] = False
    return Environment.from_occupancy(occ, resolution=1.0, origin=(0.0, 0.0, 0.0),
                                      goal=(n - 2.0, n - 2.0))


ALL_MAPS = {
    "rooms": rooms_with_doors,
    "maze": maze,
    "clutter": random_clutter,
    "u_trap": u_trap,
    "spiral": spiral,
}
