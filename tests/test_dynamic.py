"""Changing environments: doors closing/opening (with_faces) and obstacles."""

import warnings

import numpy as np
import pytest
import shapely

import jaxfield as jf
from helpers import collisions
from maps import ALL_MAPS, sample_free


def door_faces(env, field, x_wall=4.0, rows=(0.0, 4.0)):
    """The faces that shut the door in the vertical wall at x = x_wall between
    y in `rows`: faces between cells on opposite sides of the wall line where one
    of them meets the door's gap."""
    band = shapely.box(x_wall - 0.075, rows[0], x_wall + 0.075, rows[1])
    gap = shapely.union_all([g for g in getattr(shapely.intersection(band, env.free), "geoms",
                             [shapely.intersection(band, env.free)]) if g.area > 0])
    cx = field.info.complex
    touch = shapely.intersects(cx.polygons(), gap.buffer(1e-6))
    side = cx.centroids[:, 0] < x_wall
    a, fa, b, _ = cx.interior_faces()
    return [(int(i), int(j)) for i, j, k in zip(a, fa, b) if side[i] != side[k] and (touch[i] or touch[k])], gap


@pytest.fixture(scope="module")
def rooms():
    env = ALL_MAPS["rooms"]()
    return env, jf.build_field(env)


def test_door_closing_and_opening(rooms):
    env, field = rooms
    faces, gap = door_faces(env, field)
    assert faces
    shut = field.with_faces(closed=faces)
    assert jf.certify(shut).ok
    assert shut.info.plan.n_unreachable == 0
    # no new decomposition, no new location grid
    assert shut.info.complex.vertex is field.info.complex.vertex
    assert shut.geometry.grid_cells is field.geometry.grid_cells
    starts = sample_free(env, 200, seed=5)
    starts = starts[(starts[:, 0] < 3.8) & (starts[:, 1] < 3.8)][:20]
    for f, through in ((field, True), (shut, False)):
        r = jf.rollout(f, starts, dt=0.02, steps=5000)
        p = np.asarray(r.positions)
        assert np.asarray(r.reached).all()
        c = collisions(env.free, p)
        assert not c, str(c)
        crossed = shapely.intersects(shapely.linestrings(p), gap)
        if through:
            assert crossed.mean() > 0.5  # the open door is the usual route
        else:
            assert not crossed.any()  # the shut door is never passed
    again = shut.with_faces(opened=faces)
    assert np.array_equal(again.info.plan.exit_face, field.info.plan.exit_face)
    assert jf.certify(again).ok and again.info.options["closed_faces"] == ()


def test_with_faces_keeps_families_and_validates(rooms):
    env, _ = rooms
    field = jf.build_field(env, face_field="toward-exit", cell_field="beyond-exit")
    faces, _ = door_faces(env, field)
    shut = jf.with_faces(field, closed=faces)
    assert shut.info.options["face_field"] == "toward-exit" and jf.certify(shut).ok
    cx = field.info.complex
    c = int(np.flatnonzero(cx.face_neighbor < 0)[0])
    with pytest.raises(ValueError, match="boundary"):
        field.with_faces(closed=[(cx.face_cell[c], cx.face_local[c])])
    with pytest.raises(ValueError, match="both"):
        field.with_faces(closed=faces, opened=faces)


def test_closing_every_door_of_the_goal_room_leaves_the_rest_unreachable():
    env = ALL_MAPS["maze"]()
    field = jf.build_field(env)
    cx, plan = field.info.complex, field.info.plan
    g = plan.goal_cell
    faces = [(g, j) for j in range(cx.face_counts[g]) if cx.neighbors[g][j] >= 0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jf.UnreachableCellsWarning)
        shut = field.with_faces(closed=faces)
    assert shut.info.plan.n_unreachable == cx.n_cells - 1
    assert jf.certify(shut).ok  # the goal cell alone still carries its guarantee


# which update each case takes, and why: a small box away from the goal touches
# one cell, which is re-decomposed in place (both methods). Removing the table
# frees a region that meets 11 convex cells, repaired in place; for trapezoids the
# repaired region's vertical cuts end inside the neighbours' faces (a T-junction,
# which a cell complex may not have); growing the region over those cells would
# replace more than a quarter of the cells, so the field is rebuilt
UPDATES = {"convex": ("local", "local"), "trapezoids": ("local", "rebuild")}


@pytest.mark.parametrize("method", ["convex", pytest.param("trapezoids", marks=pytest.mark.slow)])
def test_add_and_remove_obstacle(method):
    env = ALL_MAPS["rooms"]()
    field = jf.build_field(env, method=method)
    ob = shapely.box(1.0, 1.0, 1.6, 1.5)
    new = jf.add_obstacle(field, ob)
    assert new.info.options["update"] == UPDATES[method][0], new.info.options.get("update_reason")
    assert jf.certify(new).ok
    free = new.info.environment.free
    assert not free.intersects(ob.buffer(-1e-9))
    starts = sample_free(new.info.environment, 16, seed=2)
    r = jf.rollout(new, starts, dt=0.02, steps=5000)
    p = np.asarray(r.positions)
    assert np.asarray(r.reached).all()
    c = collisions(free, p)
    assert not c, str(c)
    # removing a table frees its area
    table = shapely.Polygon(env.free.interiors[0])
    more = jf.remove_obstacle(field, table)
    assert more.info.options["update"] == UPDATES[method][1], more.info.options.get("update_reason")
    if UPDATES[method][1] == "rebuild":
        assert "T-junction" in more.info.options["update_reason"]
    assert jf.certify(more).ok
    freed = more.info.environment.free
    assert freed.contains(table.representative_point())
    # starts inside the removed obstacle (free now, not before) reach the goal
    # through the freed area without collision
    inside = table.difference(env.free).buffer(-0.02)
    lo, hi = np.asarray(inside.bounds).reshape(2, 2)
    q = lo + (hi - lo) * np.random.default_rng(3).random((4000, 2))
    q = q[shapely.contains_xy(inside, q[:, 0], q[:, 1])][:12]
    assert len(q) == 12 and not shapely.intersects_xy(env.free, q[:, 0], q[:, 1]).any()
    r = jf.rollout(more, q, dt=0.02, steps=5000)
    assert np.asarray(r.reached).all()
    c = collisions(freed, r.positions)
    assert not c, str(c)
    assert (np.asarray(r.cells) >= 0).all()
    # the old field has no vector there: those points were in the obstacle
    assert np.isnan(np.asarray(jf.evaluate(field, q))).all()


def test_local_repair_grows_over_its_t_junctions():
    """On route-split trapezoids (slanted cuts between the vertical ones), the new
    cells' vertical cuts end inside kept cells' faces; the repair takes those cells
    in until no T-junction is left, and stays local."""
    env = ALL_MAPS["rooms"]()
    field = jf.build_field(env, method="trapezoids", plan="auto")
    ob = shapely.box(1.0, 1.0, 1.6, 1.5)
    met = shapely.STRtree(field.info.complex.polygons()).query(ob, predicate="intersects")
    new = jf.add_obstacle(field, ob)
    o = new.info.options
    assert o["update"] == "local", o.get("update_reason")
    assert o["cells_replaced"] > len(met)
    assert len(new.info.complex.t_junctions()[0]) == 0 and jf.certify(new).ok


def test_local_repair_is_local_and_goal_change_rebuilds():
    env = ALL_MAPS["rooms"]()
    field = jf.build_field(env)
    new = jf.add_obstacle(field, shapely.box(1.0, 1.0, 1.6, 1.5))
    assert new.info.options["update"] == "local"
    assert new.info.options["cells_replaced"] < field.n_cells // 4
    gx, gy = env.goal
    near_goal = jf.add_obstacle(field, shapely.box(gx + 0.15, gy - 0.1, gx + 0.4, gy + 0.1))
    assert near_goal.info.options["update"] == "rebuild" and jf.certify(near_goal).ok
