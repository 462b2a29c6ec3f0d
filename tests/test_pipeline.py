"""End to end on the seeded maps: every start reaches the goal, nothing collides.

Collisions are judged by shapely on the environment's free space, never by the
library's own point location: every saved state and every chord between
consecutive saved states (`helpers.collisions`).
"""

import numpy as np
import pytest
import shapely
import jax.numpy as jnp

import jaxfield as jf
from helpers import collisions, shared
from maps import ALL_MAPS, sample_free


def run_map(env, method, n, seed=0, steps=4000):
    """Build and roll out; the field rolled out is padded to the sizes the maps of
    this module share (`helpers.shared`: the same trajectories, one compilation)."""
    field = jf.build_field(env, method=method)
    starts = sample_free(env, n, seed)
    r = jf.rollout(shared(field), starts, dt=0.02, steps=steps)
    return field, starts, r


def assert_no_collision(env, r):
    p = np.asarray(r.positions)
    assert np.all(np.isfinite(p)), "a trajectory went NaN"
    c = collisions(env.free, p)
    assert not c, str(c)


def assert_steps_to_goal(field, r, tol):
    """`steps_to_goal` is the first saved index (save_every=1) within `tol` of the
    goal: that state is within it, the one before is not."""
    p = np.asarray(r.positions, np.float64)
    stg = np.asarray(r.steps_to_goal)
    dist = np.linalg.norm(p - np.asarray(field.goal, np.float64), axis=-1)
    rows = np.arange(len(p))
    assert np.all(stg >= 1), "a start counted as at the goal"  # the starts are sampled away
    assert np.all(dist[rows, stg] <= tol * (1 + 1e-5))
    assert np.all(dist[rows, stg - 1] > tol * (1 - 1e-5)), "steps_to_goal is late"


@pytest.mark.parametrize("name", sorted(ALL_MAPS))
def test_500_starts_reach_goal_without_collision(name):
    env = ALL_MAPS[name]()
    field, starts, r = run_map(env, "convex", 500)
    reached = np.asarray(r.reached)
    assert reached.all(), f"{(~reached).sum()} of 500 starts did not reach the goal"
    assert_no_collision(env, r)
    # the final states really are at the goal, and steps_to_goal is consistent
    final = np.asarray(r.positions)[:, -1]
    tol = 0.25 * float(field.geometry.goal_radius)
    assert np.all(np.linalg.norm(final - np.asarray(env.goal), axis=1) <= tol * (1 + 1e-5))
    assert_steps_to_goal(field, r, tol)


@pytest.mark.parametrize("method", ["triangles", "trapezoids"])
@pytest.mark.parametrize("name", ["clutter", "spiral"])
def test_other_decompositions_reach_goal(name, method):
    env = ALL_MAPS[name]()
    _, _, r = run_map(env, method, 100, seed=1)
    assert np.asarray(r.reached).all()
    assert_no_collision(env, r)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["triangles", "trapezoids"])
@pytest.mark.parametrize("name", sorted(ALL_MAPS))
def test_every_map_every_method_500(name, method):
    env = ALL_MAPS[name]()
    _, _, r = run_map(env, method, 500)
    assert np.asarray(r.reached).all()
    assert_no_collision(env, r)


@pytest.fixture(scope="module")
def office():
    env = jf.example_environment("office")
    return env, jf.build_field(env)


def test_office_field_basics(office):
    env, field = office
    assert field.info.plan.n_unreachable == 0
    assert field.n_cells == field.info.complex.n_cells
    # the cell holding the goal strictly contains it
    g = field.info.plan.goal_cell
    cx = field.info.complex
    assert np.max(cx.normals[g] @ env.goal - cx.offsets[g]) < 0
    r = jf.rollout(field, env.starts, dt=0.02, steps=3000)
    assert np.asarray(r.reached).all()
    assert_no_collision(env, r)


def test_rollout_cells_follow_the_plan(office):
    """Consecutive saved cells are equal or successors (the plan is followed)."""
    env, field = office
    r = jf.rollout(field, env.starts, dt=0.01, steps=4000)
    succ = field.info.plan.successor
    cells = np.asarray(r.cells)
    for row in cells:
        for a, b in zip(row[:-1], row[1:]):
            if a != b:
                # a step may pass a thin cell, so walk the successor chain
                chain, c = [], a
                while c >= 0 and len(chain) < 4:
                    c = succ[c]
                    chain.append(c)
                assert b in chain, f"jumped from cell {a} to {b}, not along the plan"


def test_rollout_save_every_and_stop(office):
    env, field = office
    full = jf.rollout(field, env.starts, dt=0.02, steps=600)
    thin = jf.rollout(field, env.starts, dt=0.02, steps=600, save_every=10)
    assert thin.positions.shape == (len(env.starts), 61, 2)
    np.testing.assert_allclose(np.asarray(thin.positions), np.asarray(full.positions)[:, ::10], atol=1e-5)
    fixed = jf.rollout(field, env.starts, dt=0.02, steps=600, stop_when_done=False)
    np.testing.assert_array_equal(np.asarray(fixed.positions), np.asarray(full.positions))
    # stopping when done, the step count is traced: 700 steps run the 600-step
    # program (one bucketed buffer of saved states), and its first 601 states are
    # those of the 600-step run
    from jaxfield import _rollout as R

    n_programs = R._rollout._cache_size()
    longer = jf.rollout(field, env.starts, dt=0.02, steps=700)
    assert R._rollout._cache_size() == n_programs
    assert longer.positions.shape == (len(env.starts), 701, 2)
    np.testing.assert_array_equal(np.asarray(longer.positions)[:, :601], np.asarray(full.positions))
    hit = np.asarray(full.steps_to_goal)
    np.testing.assert_array_equal(np.asarray(longer.steps_to_goal)[hit >= 0], hit[hit >= 0])
    with pytest.raises(ValueError, match="multiple"):
        jf.rollout(field, env.starts, steps=601, save_every=10)
    with pytest.raises(ValueError, match="dt"):
        jf.rollout(field, env.starts, dt=0.0)


def test_rollout_from_outside_is_marked(office):
    env, field = office
    starts = np.array([[-5.0, -5.0], [np.nan, 1.0], env.starts[0]])
    r = jf.rollout(field, starts, dt=0.02, steps=3000)
    assert list(np.asarray(r.reached)) == [False, False, True]
    assert np.asarray(r.cells)[0, 0] == -1 and np.asarray(r.steps_to_goal)[0] == -1


def test_unreachable_component_is_nan():
    box = shapely.box(0, 0, 4, 4)
    island = shapely.box(6, 0, 8, 2)
    env = jf.Environment(free=shapely.MultiPolygon([box, island]), goal=(1.3, 1.7))
    with pytest.warns(jf.UnreachableCellsWarning, match="not connected"):
        field = jf.build_field(env)
    assert field.info.plan.n_unreachable >= 1
    v = np.asarray(jf.evaluate(field, np.array([[7.1, 1.1], [2.1, 2.2]])))
    assert np.all(np.isnan(v[0])) and np.all(np.isfinite(v[1]))
    # still located: it is free space, just not connected to the goal
    assert np.asarray(jf.locate(field, np.array([[7.1, 1.1]])))[0] >= 0


def test_build_field_goal_override_and_errors(office):
    env, _ = office
    f2 = jf.build_field(env, goal=(2.3, 2.1))
    np.testing.assert_allclose(np.asarray(f2.goal), [2.3, 2.1], atol=1e-6)
    with pytest.raises(jf.GoalError):
        jf.build_field(env, goal=(-3.0, -3.0))
    with pytest.raises(jf.GoalError):
        jf.build_field(env.free)  # a bare polygon has no goal
    bare = jf.build_field(shapely.box(0, 0, 3, 2), goal=(1.1, 0.7))
    assert bare.info.environment is not None and bare.n_cells >= 1
    with pytest.raises(jf.GoalError, match="boundary"):
        jf.build_field(shapely.box(0, 0, 3, 2), goal=(3.0, 0.7))
    with pytest.raises(ValueError, match="method"):
        jf.build_field(env, method="voronoi")
    with pytest.raises(ValueError, match="plan"):
        jf.build_field(env, plan="astar")


def test_bfs_plan_also_converges(office):
    env, _ = office
    field = jf.build_field(env, plan="bfs")
    r = jf.rollout(field, env.starts, dt=0.02, steps=4000)
    assert np.asarray(r.reached).all()
    assert_no_collision(env, r)


def test_inflated_robot_clears_obstacles(office):
    env, _ = office
    radius = 0.2
    cspace = env.inflate(radius)
    field = jf.build_field(cspace)
    starts = sample_free(cspace, 100, 3)
    r = jf.rollout(field, starts, dt=0.02, steps=4000)
    assert np.asarray(r.reached).all()
    p = np.asarray(r.positions).reshape(-1, 2)
    # the disc of the robot stays inside the ORIGINAL free space
    d = shapely.distance(env.free.boundary, shapely.points(p))
    assert np.all(shapely.contains_xy(env.free, p[:, 0], p[:, 1]))
    assert d.min() >= radius * (1 - 1e-6)
    # and along the chords: each segment stays in the inflated free space
    assert_no_collision(cspace, r)


def test_save_load_round_trip(office, tmp_path):
    env, field = office
    path = tmp_path / "f.npz"
    jf.save_field(field, path)
    back = jf.load_field(path)
    pts = sample_free(env, 50, 4)
    np.testing.assert_array_equal(np.asarray(jf.evaluate(field, pts)), np.asarray(jf.evaluate(back, pts)))
    assert back.info.complex.n_cells == field.n_cells
    assert back.info.plan.goal_cell == field.info.plan.goal_cell
    assert back.info.environment is not None


def test_load_rejects_corrupt_and_foreign_version(office, tmp_path):
    import json

    env, field = office
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(jf.FieldFileError, match="not a readable"):
        jf.load_field(bad)
    with pytest.raises(jf.FieldFileError, match="no such"):
        jf.load_field(tmp_path / "missing.npz")
    path = tmp_path / "f.npz"
    jf.save_field(field, path)
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    meta["version"] = 999
    data["meta"] = np.array(json.dumps(meta))
    other = tmp_path / "v999.npz"
    np.savez(other, **data)
    with pytest.raises(jf.FieldFileError, match="version 999"):
        jf.load_field(other)
    np.savez(tmp_path / "foreign.npz", a=np.arange(3))
    with pytest.raises(jf.FieldFileError):
        jf.load_field(tmp_path / "foreign.npz")


def test_float64_pipeline(office):
    import jax

    env, _ = office
    with jax.enable_x64(True):
        field = jf.build_field(env)
        assert field.dtype == jnp.float64
        v = jf.evaluate(field, env.starts)
        assert v.dtype == jnp.float64
        np.testing.assert_allclose(np.linalg.norm(np.asarray(v), axis=1), 1.0, atol=1e-12)
        r = jf.rollout(field, env.starts, dt=0.02, steps=3000)
        assert np.asarray(r.reached).all()
