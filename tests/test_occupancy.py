"""Occupancy grids: ROS map_server YAML + PGM/PNG, MovingAI .map/.scen, polygonisation.

Every file is written here with Pillow / plain text (or shipped in tests/data/,
made by experiments/make_occupancy_data.py) and read back through the library.
Geometry is judged by shapely against the cells themselves, never by the
library's own point location.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from PIL import Image

import jaxfield as jf
from jaxfield.cli import main

DATA = Path(__file__).resolve().parent / "data"


# --------------------------------------------------------------------------------------
# writers (independent of the reader)
# --------------------------------------------------------------------------------------


def write_yaml(path, image, *, resolution=0.1, origin=(0.0, 0.0, 0.0), negate=0,
               occupied=0.65, free=0.196, mode=None, drop=(), extra=""):
    keys = {
        "image": image,
        "resolution": repr(resolution),
        "origin": "[" + ", ".join(repr(float(o)) for o in origin) + "]",
        "negate": str(negate),
        "occupied_thresh": repr(occupied),
        "free_thresh": repr(free),
    }
    if mode is not None:
        keys["mode"] = mode
    text = "".join(f"{k}: {v}\n" for k, v in keys.items() if k not in drop) + extra
    Path(path).write_text(text)
    return str(path)


def write_image(path, pixels, mode=None):
    Image.fromarray(np.asarray(pixels, dtype=np.uint8), mode=mode).save(path)
    return str(path)


def ros_map(tmp_path, pixels, name="m", suffix=".pgm", img_mode=None, **yaml_kw):
    img = write_image(tmp_path / (name + suffix), pixels, img_mode)
    return write_yaml(tmp_path / (name + ".yaml"), Path(img).name, **yaml_kw)


def write_movingai(path, rows, header=None):
    h, w = len(rows), len(rows[0])
    head = header if header is not None else f"type octile\nheight {h}\nwidth {w}\nmap\n"
    Path(path).write_text(head + "\n".join(rows) + "\n")
    return str(path)


def blocked_points(grid):
    """World centres and corners of every blocked cell, (K, 2)."""
    rows, cols = np.nonzero(~grid.free)
    h = grid.shape[0]
    uv = [np.stack([cols + 0.5, h - rows - 0.5], 1)]
    for du in (0, 1):
        for dv in (0, 1):
            uv.append(np.stack([cols + du, h - rows - 1 + dv], 1))
    return grid.grid_to_world(np.concatenate(uv).astype(np.float64))


def assert_conservative(free, grid):
    pts = blocked_points(grid)
    inside = shapely.contains_xy(free, pts[:, 0], pts[:, 1])
    assert not inside.any(), f"{inside.sum()} blocked cell centres/corners inside the free space"


def assert_no_collinear_vertices(free):
    for poly in shapely.get_parts(free):
        for ring in (poly.exterior, *poly.interiors):
            v = np.asarray(ring.coords)[:-1]
            a, c = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
            e0, e1 = v - a, c - a
            cross = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
            assert np.all(np.abs(cross) > 0), "a vertex in the middle of a straight edge"


# --------------------------------------------------------------------------------------
# ROS map_server
# --------------------------------------------------------------------------------------


def test_ros_trinary_pgm_values_and_placement(tmp_path):
    # 0 black, 254 free, 205 map_saver's unknown, 128 mid grey, 255 white
    px = np.array([[0, 254, 205, 128, 255],
                   [254, 254, 254, 254, 254],
                   [254, 0, 254, 205, 254]])
    path = ros_map(tmp_path, px, resolution=0.25, origin=(-1.0, 2.0, 0.0))
    grid = jf.load_occupancy_grid(path)
    assert grid.kind == "ros" and grid.shape == (3, 5) and grid.resolution == 0.25
    assert grid.values[0].tolist() == [100, 0, -1, -1, 0]
    assert grid.values[2].tolist() == [0, 100, 0, -1, 0]
    np.testing.assert_array_equal(grid.free, grid.values == 0)
    # image row 0 is the top: cell (row 0, col 0) spans x in [-1, -0.75], y in [2.5, 2.75]
    np.testing.assert_allclose(grid.cell_centers(0, 0), [-0.875, 2.625])
    np.testing.assert_allclose(grid.cell_centers(2, 4), [0.125, 2.125])
    r, c = grid.cell_of(np.array([[-0.875, 2.625], [0.125, 2.125], [5.0, 5.0]]))
    assert r.tolist() == [0, 2, -1] and c.tolist() == [0, 4, -1]
    np.testing.assert_allclose(grid.extent, [[-1.0, 2.0], [0.25, 2.75]])
    env = jf.load_environment(path, components="all")
    np.testing.assert_allclose(env.free.area, grid.free.sum() * 0.25**2)
    assert_conservative(env.free, grid)


def test_ros_negate_swaps_black_and_white(tmp_path):
    px = np.array([[0, 255, 205], [30, 240, 40]])
    g0 = jf.load_occupancy_grid(ros_map(tmp_path, px, name="a", negate=0))
    g1 = jf.load_occupancy_grid(ros_map(tmp_path, px, name="b", negate=1))
    assert g0.values.tolist() == [[100, 0, -1], [100, 0, 100]]
    # negate: occ = shade, so black is free and white occupied; thresholds unchanged
    assert g1.values.tolist() == [[0, 100, 100], [0, 100, 0]]


@pytest.mark.parametrize("occ_t, free_t", [(0.65, 0.196), (0.9, 0.1), (0.5, 0.45)])
def test_ros_trinary_thresholds_on_every_grey_level(tmp_path, occ_t, free_t):
    px = np.arange(256).reshape(16, 16)
    grid = jf.load_occupancy_grid(ros_map(tmp_path, px, occupied=occ_t, free=free_t))
    occ = 1.0 - px / 255.0
    expect = np.where(occ > occ_t, 100, np.where(occ < free_t, 0, -1))
    np.testing.assert_array_equal(grid.values, expect)
    np.testing.assert_array_equal(grid.free, occ < free_t)


def test_ros_trinary_png_averages_alpha_and_colour(tmp_path):
    # nav2: in trinary mode the alpha channel is averaged in with R, G, B
    rgba = np.array([[[255, 255, 255, 255], [255, 255, 255, 0], [0, 0, 0, 255]],
                     [[255, 255, 0, 255], [250, 250, 250, 255], [255, 255, 255, 200]]])
    grid = jf.load_occupancy_grid(ros_map(tmp_path, rgba, suffix=".png", img_mode="RGBA"))
    # white opaque: free; white transparent: shade 0.75 -> occ 0.25 -> unknown;
    # yellow: shade 0.75 (with alpha 1: (3*... )/4 = 0.8125, occ 0.1875 -> free)
    shade = (rgba[..., :3].sum(-1) + rgba[..., 3]) / (4 * 255.0)
    occ = 1 - shade
    expect = np.where(occ > 0.65, 100, np.where(occ < 0.196, 0, -1))
    np.testing.assert_array_equal(grid.values, expect)
    assert grid.values[0].tolist() == [0, -1, 100]
    # RGB without alpha: the mean of the three channels
    rgb = rgba[..., :3]
    g2 = jf.load_occupancy_grid(ros_map(tmp_path, rgb, name="rgb", suffix=".png", img_mode="RGB"))
    occ = 1 - rgb.sum(-1) / (3 * 255.0)
    expect = np.where(occ > 0.65, 100, np.where(occ < 0.196, 0, -1))
    np.testing.assert_array_equal(g2.values, expect)
    assert g2.values[1, 0] == -1  # yellow: occupancy 1/3


def test_ros_scale_mode(tmp_path):
    la = np.zeros((1, 5, 2), dtype=np.uint8)
    la[0, :, 0] = [255, 0, 128, 255, 200]
    la[0, :, 1] = [255, 255, 255, 100, 255]   # pixel 3 is translucent: unknown
    grid = jf.load_occupancy_grid(ros_map(tmp_path, la, suffix=".png", img_mode="LA",
                                          mode="scale", occupied=0.65, free=0.196))
    occ = 1 - la[0, :, 0] / 255.0
    mid = np.rint((occ - 0.196) / (0.65 - 0.196) * 100)
    assert grid.values[0, 0] == 0 and grid.values[0, 1] == 100 and grid.values[0, 3] == -1
    assert grid.values[0, 2] == int(mid[2]) and grid.values[0, 4] == int(mid[4])
    assert 0 < grid.values[0, 2] < 100
    assert grid.free[0].tolist() == [True, False, False, False, False]


def test_ros_raw_mode_ignores_negate(tmp_path):
    px = np.array([[0, 20, 50, 100, 101, 255]])
    for negate in (0, 1):
        grid = jf.load_occupancy_grid(ros_map(tmp_path, px, name=f"r{negate}", mode="raw",
                                              negate=negate, free=0.25))
        assert grid.values[0].tolist() == [0, 20, 50, 100, -1, -1]
        assert grid.free[0].tolist() == [True, True, False, False, False, False]


def test_ros_16_bit_pgm(tmp_path):
    px = np.array([[0, 65535, 30000], [65535, 65535, 0]], dtype=">u2")
    with open(tmp_path / "p.pgm", "wb") as fh:  # a raw 16-bit PGM (maxval 65535)
        fh.write(b"P5\n3 2\n65535\n" + px.tobytes())
    grid = jf.load_occupancy_grid(write_yaml(tmp_path / "p.yaml", "p.pgm"))
    assert grid.values.tolist() == [[100, 0, -1], [0, 0, 100]]


def test_ros_yaw_is_supported_exactly(tmp_path):
    rng = np.random.default_rng(4)
    px = np.where(rng.random((12, 15)) < 0.25, 0, 254)
    px[5:7, 5:8] = 254
    yaw = 0.3
    path = ros_map(tmp_path, px, resolution=0.2, origin=(1.0, -2.0, yaw))
    grid = jf.load_occupancy_grid(path)
    env = jf.load_environment(path, components="all")
    assert_conservative(env.free, grid)
    np.testing.assert_allclose(env.free.area, grid.free.sum() * 0.04, rtol=1e-6)
    # grid <-> world round trip, and the lower-left corner is the origin
    np.testing.assert_allclose(grid.grid_to_world([0.0, 0.0]), [1.0, -2.0])
    np.testing.assert_allclose(grid.grid_to_world([1.0, 0.0]),
                               [1.0 + 0.2 * np.cos(yaw), -2.0 + 0.2 * np.sin(yaw)])
    rows, cols = np.nonzero(grid.free)
    r, c = grid.cell_of(grid.cell_centers(rows, cols))
    np.testing.assert_array_equal(r, rows)
    np.testing.assert_array_equal(c, cols)


def test_shipped_ros_map_unknown_cells_are_obstacles():
    grid = jf.load_occupancy_grid(DATA / "ros_small.yaml")
    unknown = grid.values < 0
    assert unknown.sum() > 0 and not grid.free[unknown].any()
    env = jf.load_environment(DATA / "ros_small.yaml")
    assert env.grid is not None and env.grid.origin == (-2.0, -1.5, 0.0)
    assert_conservative(env.free, grid)


# --------------------------------------------------------------------------------------
# MovingAI
# --------------------------------------------------------------------------------------


def test_movingai_terrain_and_cell_centres(tmp_path):
    rows = ["@@@@@@",
            "@.GS.@",
            "@TOW.@",
            "@....@",
            "@@@@@@"]
    path = write_movingai(tmp_path / "t.map", rows)
    grid = jf.load_occupancy_grid(path)
    expect = np.array([[ch in ".GS" for ch in r] for r in rows])
    np.testing.assert_array_equal(grid.free, expect)
    assert grid.kind == "movingai" and grid.resolution == 1.0
    # MovingAI cell (x, y) = (column, row from the top): centre (x + 0.5, H - y - 0.5)
    np.testing.assert_allclose(grid.cell_centers(1, 2), [2.5, 3.5])
    scen = tmp_path / "t.scen"
    scen.write_text("version 1\n0\tt.map\t6\t5\t1\t1\t4\t3\t3.82842712\n"
                    "1\tt.map\t6\t5\t4\t1\t1\t3\t4.41421356\n")
    sc = jf.load_scenarios(scen)
    assert len(sc) == 2 and sc.version == 1.0 and sc.maps == ("t.map", "t.map")
    np.testing.assert_array_equal(sc.buckets, [0, 1])
    np.testing.assert_allclose(sc.starts, [[1.5, 3.5], [4.5, 3.5]])
    np.testing.assert_allclose(sc.goals, [[4.5, 1.5], [1.5, 1.5]])
    np.testing.assert_allclose(sc.optimal, [3.82842712, 4.41421356])
    # placed with a resolution and origin (via the grid, or given directly)
    g2 = jf.load_occupancy_grid(path, resolution=0.5, origin=(10.0, 20.0))
    sc2 = jf.load_scenarios(scen, g2)
    np.testing.assert_allclose(sc2.starts, [[10.75, 21.75], [12.25, 21.75]])
    np.testing.assert_allclose(sc2.optimal, 0.5 * sc.optimal)
    r, c = g2.cell_of(sc2.goals)
    assert r.tolist() == [3, 3] and c.tolist() == [4, 1]
    assert sc.subset(sc.buckets == 1).start_cells.tolist() == [[4, 1]]


def test_shipped_movingai_scenarios_lie_on_free_cells():
    env = jf.load_environment(DATA / "movingai_small.map")
    sc = jf.load_scenarios(DATA / "movingai_small.scen", env)
    assert len(sc) == 8
    grid = env.grid
    for (x, y), p in zip(sc.start_cells, sc.starts):
        assert grid.free[y, x]
        r, c = grid.cell_of(p)
        assert (int(r), int(c)) == (y, x)
    assert env.contains(sc.starts).all() and env.contains(sc.goals).all()
    # the optimal octile length is at least the straight-line distance
    assert np.all(sc.optimal >= np.linalg.norm(sc.goals - sc.starts, axis=1) - 1e-9)


# --------------------------------------------------------------------------------------
# polygonisation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_polygonisation_is_exact_and_conservative(seed):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(5, 30, size=2)
    values = np.where(rng.random((h, w)) < 0.3, 100, 0).astype(np.int8)
    values[rng.random((h, w)) < 0.08] = -1
    grid = jf.OccupancyGrid.from_array(values, 0.05, (0.3, -0.7))
    free = grid.free_space(components="all")
    assert free.is_valid
    np.testing.assert_allclose(free.area, grid.free.sum() * 0.05**2, rtol=1e-9)
    assert_conservative(free, grid)
    assert_no_collinear_vertices(free)
    env = jf.Environment.from_occupancy(grid, components="all")
    assert_conservative(env.free, grid)
    assert env.free.area <= free.area * (1 + 1e-12)


def test_straight_runs_become_single_edges():
    occ = np.zeros((20, 30), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[5:9, 4:20] = True
    env = jf.Environment.from_occupancy(occ)
    assert len(env.components) == 1 and len(env.free.interiors) == 1
    assert len(env.free.exterior.coords) == 5 and len(env.free.interiors[0].coords) == 5


def test_components_largest_goal_and_all():
    occ = np.ones((10, 20), dtype=bool)
    occ[1:9, 1:12] = False   # big room
    occ[2:5, 14:18] = False  # small room
    big = jf.Environment.from_occupancy(occ)
    assert len(big.components) == 1 and np.isclose(big.free.area, 88)
    small = jf.Environment.from_occupancy(occ, goal=(15.5, 7.0))
    assert np.isclose(small.free.area, 12)
    both = jf.Environment.from_occupancy(occ, components="all")
    assert len(both.components) == 2
    with pytest.raises(jf.GoalError):
        jf.Environment.from_occupancy(occ, goal=(15.5, 7.0), components="largest")


def test_integer_ros_values_and_free_thresh():
    vals = np.array([[0, 10, 30], [-1, 100, 5]], dtype=np.int16)
    g = jf.OccupancyGrid.from_array(vals, free_thresh=0.25)
    assert g.free.tolist() == [[True, True, False], [False, False, True]]
    assert g.values.tolist() == [[0, 10, 30], [-1, 100, 5]]
    with pytest.raises(jf.EnvironmentError, match="dtype"):
        jf.OccupancyGrid.from_array(np.zeros((3, 3)))
    with pytest.raises(jf.EnvironmentError, match="resolution"):
        jf.Environment.from_occupancy(np.zeros((3, 3), bool), resolution=0.0)


@pytest.mark.parametrize("tol", [0.05, 0.1, 0.25])
def test_simplify_only_shrinks(tol):
    yy, xx = np.mgrid[:120, :120]
    occ = (yy - 60) ** 2 + (xx - 60) ** 2 < 20**2   # staircase discs
    occ |= (yy - 20) ** 2 + (xx - 95) ** 2 < 8**2
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ |= (np.abs(yy - xx - 40) < 2) & (xx > 10)    # a diagonal wall with a gap
    from scipy import ndimage

    r, c = np.unravel_index(np.argmax(ndimage.distance_transform_edt(~occ)), occ.shape)
    goal = jf.OccupancyGrid.from_array(occ, 0.05).cell_centers(r, c)  # the widest spot
    exact = jf.Environment.from_occupancy(occ, 0.05, goal=goal)
    simp = jf.Environment.from_occupancy(occ, 0.05, goal=goal, simplify=tol)
    assert shapely.covered_by(simp.free, exact.free)
    assert simp.free.area < exact.free.area
    n_exact = shapely.get_num_coordinates(exact.free)
    n_simp = shapely.get_num_coordinates(simp.free)
    assert n_simp < 0.5 * n_exact, (n_simp, n_exact)
    assert_conservative(simp.free, simp.grid)
    # the free space shrinks by at most about 2 * tol (where it stays connected to the goal)
    core = [p for p in shapely.get_parts(shapely.buffer(exact.free, -2.2 * tol))
            if p.contains(shapely.Point(goal))]
    assert len(core) == 1 and shapely.covered_by(core[0], simp.free.buffer(1e-9))


# --------------------------------------------------------------------------------------
# the field on a grid with corner-touching obstacles
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def touching():
    occ = np.zeros((16, 22), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    # a diagonal chain of blocks that touch only at corners, and a hole touching
    # the outer wall at a corner
    occ[3:5, 3:5] = occ[5:7, 5:7] = occ[7:9, 7:9] = occ[9:11, 9:11] = True
    occ[3:6, 14:17] = True
    occ[6:8, 17:20] = True
    occ[11:13, 2:5] = True
    occ[13:15, 5:7] = True
    occ[14, 7] = True
    env = jf.Environment.from_occupancy(occ, 0.25, (0.0, 0.0), goal=(4.6, 1.1))
    field = jf.build_field(env)
    starts = np.array([[0.4, 3.4], [1.6, 2.9], [4.9, 3.1], [2.4, 0.6], [3.2, 2.4], [0.6, 0.4]])
    r = jf.rollout(field, starts, dt=0.02, steps=1500)
    return occ, env, field, starts, r


def test_corner_touching_grid_is_valid_and_certifies(touching):
    _, env, field, _, _ = touching
    assert env.free.is_valid
    assert_conservative(env.free, env.grid)
    cert = jf.certify(field)
    assert cert.ok, cert.summary()


def test_corner_touching_cut_adds_no_reflex_vertex(touching):
    # the cut at a touch point chamfers the free quadrants' corners (two convex
    # vertices each); a square notch would leave a reflex vertex a hair off the
    # grid there, which the decomposition must then resolve with sliver cells
    _, env, _, _, _ = touching
    res = env.grid.resolution
    free = shapely.orient_polygons(env.free, exterior_cw=False)   # free space on the left
    n_reflex = 0
    for ring in [free.exterior, *free.interiors]:
        p = np.asarray(ring.coords)[:-1]
        a, b = p - np.roll(p, 1, axis=0), np.roll(p, -1, axis=0) - p
        reflex = p[a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0]
        n_reflex += len(reflex)
        u = reflex / res                                          # grid units, origin 0
        np.testing.assert_allclose(u, np.round(u), atol=1e-9, err_msg="reflex vertex off the grid")
    assert n_reflex > 0


def test_corner_touching_rollouts_reach_goal_and_stay_free(touching):
    _, env, _, starts, r = touching
    assert env.contains(starts).all()
    reached = np.asarray(r.reached)
    assert reached.all(), f"{(~reached).sum()} of {len(reached)} did not reach the goal"
    pos = np.asarray(r.positions)
    assert np.all(np.isfinite(pos))
    assert shapely.intersects_xy(env.free, pos[..., 0], pos[..., 1]).all()
    lines = []
    for path in pos:
        keep = np.concatenate([[True], np.any(np.diff(path, axis=0) != 0, axis=1)])
        lines.append(shapely.linestrings(path[keep]))
    covered = shapely.covered_by(np.array(lines), env.free)
    assert covered.all(), f"{(~covered).sum()} trajectories have a chord outside the free space"


def test_movingai_scenarios_build_and_reach(tmp_path):
    sc = jf.load_scenarios(DATA / "movingai_small.scen")
    env = jf.load_environment(DATA / "movingai_small.map", goal=sc.goals[0], starts=sc.starts)
    field = jf.build_field(env, strict=True)  # certified, or it raises
    assert field.info.plan.n_unreachable == 0
    # the field file keeps the grid
    out = tmp_path / "f.npz"
    jf.save_field(field, out)
    back = jf.load_field(out)
    g = back.info.environment.grid
    assert g is not None and g.kind == "movingai"
    np.testing.assert_array_equal(g.free, env.grid.free)
    np.testing.assert_array_equal(g.values, env.grid.values)


# --------------------------------------------------------------------------------------
# serialisation, plots, CLI
# --------------------------------------------------------------------------------------


def test_geojson_round_trip_keeps_the_grid():
    env = jf.load_environment(DATA / "ros_small.yaml")
    obj = json.loads(json.dumps(env.to_geojson()))
    back = jf.Environment.from_geojson(obj)
    assert back.grid is not None and back.grid.origin == env.grid.origin
    assert back.grid.resolution == env.grid.resolution and back.grid.source == env.grid.source
    np.testing.assert_array_equal(back.grid.values, env.grid.values)
    assert back.free.equals(env.free)
    assert env.with_goal((1.0, 1.0)).grid is env.grid


def test_plot_grid_underlay():
    from matplotlib.figure import Figure
    from jaxfield.plot import plot_grid

    env = jf.load_environment(DATA / "ros_small.yaml")
    ax = Figure().subplots()
    im = plot_grid(ax, env)
    rgb = im.get_array()
    assert rgb.shape == (40, 60, 3)
    unknown = env.grid.values < 0
    assert np.allclose(rgb[unknown], rgb[unknown][0])  # one colour for unknown
    assert not np.allclose(rgb[unknown][0], rgb[env.grid.free][0])
    with pytest.raises(ValueError, match="no occupancy grid"):
        plot_grid(ax, jf.example_environment("office"))


@pytest.fixture(scope="module")
def ros_field_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "f.npz"
    assert main(["build", str(DATA / "ros_small.yaml"), "--goal", "0.95", "-0.45",
                 "--out", str(out)]) == 0
    return out


def test_cli_build_grid_maps(ros_field_file, tmp_path, capsys):
    field = jf.load_field(ros_field_file)
    assert field.info.environment.grid.kind == "ros"
    out2 = tmp_path / "g.npz"
    assert main(["build", str(DATA / "movingai_small.map"), "--goal", "17.75", "3.75",
                 "--resolution", "0.5", "--simplify", "0.1", "--out", str(out2)]) == 0
    g = jf.load_field(out2).info.environment.grid
    assert g.kind == "movingai" and g.resolution == 0.5
    capsys.readouterr()
    # a goal in a wall: one error line, no traceback
    assert main(["build", str(DATA / "movingai_small.map"), "--goal", "0.5", "0.5",
                 "--out", str(tmp_path / "h.npz")]) != 0
    err = capsys.readouterr().err
    assert "in an obstacle" in err and "Traceback" not in err


@pytest.mark.slow  # ~10 s: compiles evaluate and draws streamlines
def test_cli_plot_draws_the_grid(ros_field_file, tmp_path, monkeypatch):
    import jaxfield.plot as jplot

    drawn, real = [], jplot.plot_grid

    def spy(ax, obj, **kw):
        drawn.append(obj)
        return real(ax, obj, **kw)

    monkeypatch.setattr(jplot, "plot_grid", spy)
    png = tmp_path / "f.png"
    assert main(["plot", str(ros_field_file), "--out", str(png), "--trajectories", "0"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(drawn) == 2 and all(g.kind == "ros" for g in drawn)  # under both panels


# --------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["image", "resolution", "origin", "occupied_thresh",
                                 "free_thresh", "negate"])
def test_missing_yaml_key(tmp_path, key):
    path = ros_map(tmp_path, np.full((3, 3), 254), drop=(key,))
    with pytest.raises(jf.EnvironmentFormatError, match=f"missing map_server key.*{key}"):
        jf.load_environment(path)


@pytest.mark.parametrize("change, match", [
    ({"mode": "fancy"}, "mode"),
    ({"negate": 2}, "negate"),
    ({"occupied": 0.2, "free": 0.5}, "free_thresh"),
    ({"resolution": -1.0}, "resolution"),
    ({"origin": (0.0, 0.0)}, "origin"),
])
def test_bad_yaml_values(tmp_path, change, match):
    path = ros_map(tmp_path, np.full((3, 3), 254), **change)
    with pytest.raises(jf.EnvironmentFormatError, match=match):
        jf.load_environment(path)


def test_bad_or_missing_image_and_yaml(tmp_path):
    (tmp_path / "junk.pgm").write_bytes(b"not an image at all")
    with pytest.raises(jf.EnvironmentFormatError, match="not a readable image"):
        jf.load_environment(write_yaml(tmp_path / "a.yaml", "junk.pgm"))
    with pytest.raises(jf.EnvironmentFormatError, match="does not exist"):
        jf.load_environment(write_yaml(tmp_path / "b.yaml", "nothere.pgm"))
    (tmp_path / "c.yaml").write_text("image: [unclosed\n")
    with pytest.raises(jf.EnvironmentFormatError, match="YAML"):
        jf.load_environment(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("- just\n- a list\n")
    with pytest.raises(jf.EnvironmentFormatError, match="mapping"):
        jf.load_environment(tmp_path / "d.yaml")
    with pytest.raises(jf.EnvironmentFormatError, match="cannot read"):
        jf.load_environment(tmp_path / "missing.yaml")


def test_no_free_cell_and_goal_in_obstacle(tmp_path):
    path = ros_map(tmp_path, np.zeros((4, 4)), name="black")
    with pytest.raises(jf.EmptyFreeSpaceError, match="no free cell"):
        jf.load_environment(path)
    px = np.full((4, 6), 254)
    px[1, 1] = 0
    px[2, 4] = 205
    path = ros_map(tmp_path, px, name="g", resolution=1.0)
    with pytest.raises(jf.GoalError, match=r"in an obstacle.*row 1, column 1.*occupied"):
        jf.load_environment(path, goal=(1.5, 2.5))
    with pytest.raises(jf.GoalError, match=r"row 2, column 4.*unknown"):
        jf.load_environment(path, goal=(4.5, 1.5))
    with pytest.raises(jf.GoalError, match="outside the grid"):
        jf.load_environment(path, goal=(40.0, 1.0))
    with pytest.raises(jf.GoalError, match="boundary"):  # on the edge of a blocked cell
        jf.load_environment(path, goal=(2.0, 2.5))


@pytest.mark.parametrize("text, match", [
    ("type octile\nheight 2\nwidth 3\nmap\n...\n.x.\n", r"unknown terrain 'x' at row 1, column 1"),
    ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", "row 1 has 2 characters"),
    ("type octile\nheight 3\nwidth 3\nmap\n...\n...\n", "height 3.*2 row"),
    ("type octile\nwidth 3\nmap\n...\n", "missing header line 'height'"),
    ("type octile\nheight 1\nwidth 3\n", "no 'map' line"),
    ("type tile\nheight 1\nwidth 3\nmap\n...\n", "octile"),
    ("type octile\nheight 1\nwidth 3\nmap\n@@@\n", "no free cell"),
])
def test_bad_movingai_map(tmp_path, text, match):
    p = tmp_path / "bad.map"
    p.write_text(text)
    with pytest.raises((jf.EnvironmentFormatError, jf.EmptyFreeSpaceError), match=match):
        jf.load_environment(p)


def test_bad_scenarios(tmp_path):
    p = tmp_path / "s.scen"
    p.write_text("version 1\n0\tm.map\t4\t4\t1\t1\t2\n")
    with pytest.raises(jf.EnvironmentFormatError, match="expected 9 fields"):
        jf.load_scenarios(p)
    p.write_text("version 1\n0\tm.map\t4\t4\t1\t9\t2\t2\t3.0\n")
    with pytest.raises(jf.EnvironmentFormatError, match=r"start cell \(1, 9\) is outside"):
        jf.load_scenarios(p)
    p.write_text("version 1\n0\tm.map\t4\t4\t1\tone\t2\t2\t3.0\n")
    with pytest.raises(jf.EnvironmentFormatError, match="malformed number"):
        jf.load_scenarios(p)
    env = jf.load_environment(DATA / "movingai_small.map")
    p.write_text("version 1\n0\tm.map\t4\t4\t1\t1\t2\t2\t3.0\n")
    with pytest.raises(jf.EnvironmentFormatError, match="differs from the grid"):
        jf.load_scenarios(p, env)


def test_grid_options_are_refused_for_vector_maps(tmp_path):
    office = Path(jf.__file__).parent / "data" / "office.geojson"
    with pytest.raises(jf.EnvironmentError, match="only apply to occupancy-grid maps"):
        jf.load_environment(office, simplify=0.1)
    with pytest.raises(jf.EnvironmentError, match="resolution"):
        jf.load_environment(DATA / "ros_small.yaml", resolution=2.0)
