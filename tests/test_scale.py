"""Location and rollouts at scale, on small maps: location agrees with shapely
(points on faces and vertices included), reached trajectories stop moving,
chunked and summary-only rollouts give the same summaries as one batch, the
integrator choice, and the CLI progress bar."""

import numpy as np
import pytest
import shapely
import jax

import jaxfield as jf
from helpers import collisions
from maps import maze, random_clutter, sample_free


@pytest.fixture(scope="module")
def clutter():
    env = random_clutter(1, n_obstacles=30)
    return env, jf.build_field(env, method="triangles")


def _probe_points(cx, rng, n_random):
    """Random points in the bounding box, every cell vertex, points on faces."""
    lo, hi = cx.bounds
    pts = [lo + (hi - lo) * rng.random((n_random, 2))]
    verts = np.concatenate(cx.vertices)
    pts.append(verts)
    for v in cx.vertices:  # a random point on every edge of every cell
        t = rng.random((len(v), 1))
        pts.append(v + t * (np.roll(v, -1, axis=0) - v))
    return np.concatenate(pts)


def test_locate_agrees_with_shapely_including_faces_and_vertices(clutter):
    env, field = clutter
    cx = field.info.complex
    rng = np.random.default_rng(0)
    pts = _probe_points(cx, rng, 4000).astype(np.float32).astype(np.float64)
    got = np.asarray(jf.locate(field, pts))
    polys = cx.polygons()
    tree = shapely.STRtree(polys)
    geoms = shapely.points(pts)
    # the distance of each point to its located cell, and to the free space
    tol = 1e-4 * env.diameter
    found = got >= 0
    d_cell = shapely.distance(np.asarray(polys, dtype=object)[got[found]], geoms[found])
    assert d_cell.max() <= tol, "a located cell does not contain its point"
    d_free = shapely.distance(env.free, geoms)
    assert found[d_free == 0].all(), "a point of the closed free space (faces, vertices) got -1"
    assert np.all(~found[d_free > tol]), "a point outside the free space got a cell"
    assert (d_free > tol).sum() > 100 and (d_free == 0).sum() > 2000  # both kinds were probed
    # strictly interior points: the unique cell that shapely finds
    pi, ci = tree.query(geoms, predicate="contains_properly")
    unique = np.bincount(pi, minlength=len(pts)) == 1
    sel = unique[pi]
    np.testing.assert_array_equal(got[pi[sel]], ci[sel])
    # deterministic tie-breaking: the same cells in any batch order
    perm = rng.permutation(len(pts))
    np.testing.assert_array_equal(np.asarray(jf.locate(field, pts[perm])), got[perm])


KW = dict(dt=0.02, steps=2000, save_every=50, stop_when_done=False)


@pytest.fixture(scope="module")
def one_batch(clutter):
    env, field = clutter
    starts = sample_free(env, 37, 6)
    starts[3] = [-1.0, -1.0]  # outside: stays lost
    return starts, jf.rollout(field, starts, **KW)


def test_reached_trajectories_stop_moving(one_batch):
    _, r = one_batch
    p = np.asarray(r.positions)
    reached = np.asarray(r.reached)
    assert reached.mean() > 0.8
    hit = np.asarray(r.steps_to_goal)
    for i in np.flatnonzero(reached):
        k = -(-hit[i] // 50)  # first saved row at or after the hit
        assert np.all(p[i, k:] == p[i, k]), f"trajectory {i} moved after reaching the goal"
    assert np.all(np.asarray(r.cells)[3] == -1)


def test_chunked_and_summary_rollouts_match_one_batch(clutter, one_batch):
    env, field = clutter
    starts, full = one_batch
    kw = KW
    calls = []
    chunked = jf.rollout(field, starts, chunk_size=16, progress=lambda a, b: calls.append((a, b)),
                         summary_only=True, **kw)
    assert calls == [(16, 37), (32, 37), (37, 37)]
    assert chunked.positions.shape == (37, 2, 2) and chunked.cells.shape == (37, 2)
    np.testing.assert_array_equal(np.asarray(chunked.reached), np.asarray(full.reached))
    np.testing.assert_array_equal(np.asarray(chunked.steps_to_goal), np.asarray(full.steps_to_goal))
    np.testing.assert_array_equal(np.asarray(chunked.positions[:, -1]),
                                  np.asarray(full.positions[:, -1]))
    np.testing.assert_array_equal(np.asarray(chunked.cells), np.asarray(full.cells[:, [0, -1]]))
    assert int(chunked.cells[3, 0]) == -1 and not bool(chunked.reached[3])


@pytest.mark.parametrize("integrator", ["heun", "euler"])
def test_integrators_reach_the_goal_without_collision(integrator):
    env = maze(0)
    field = jf.build_field(env)
    starts = sample_free(env, 16, 2)
    # every state saved: the chords between saved states are the integrator's steps
    r = jf.rollout(field, starts, dt=0.02, steps=4000, integrator=integrator)
    assert np.asarray(r.reached).all()
    c = collisions(env.free, r.positions)
    assert not c, str(c)


def test_rollout_option_errors(clutter):
    _, field = clutter
    with pytest.raises(ValueError, match="integrator"):
        jf.rollout(field, [[1.0, 1.0]], integrator="rk45")
    with pytest.raises(ValueError, match="chunk_size"):
        jf.rollout(field, [[1.0, 1.0]], chunk_size=0)


def test_cli_rollout_progress(tmp_path, capsys):
    from jaxfield.cli import main

    env = maze(0)
    field = jf.build_field(env)
    f = tmp_path / "f.npz"
    jf.save_field(field, f)
    out = tmp_path / "t.npz"
    assert main(["rollout", str(f), "--starts", "40", "--steps", "1000", "--save-every", "50",
                 "--chunk-size", "16", "--progress", "--summary-only", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "40/40" in err
    with np.load(out) as z:
        assert z["positions"].shape == (40, 2, 2)
        assert z["reached"].shape == (40,)


@pytest.mark.slow  # reverse-mode compilation of the rollout takes ~30 s
def test_fixed_length_rollout_is_reverse_differentiable(clutter):
    import dataclasses

    env, field = clutter
    starts = sample_free(env, 3, 9)

    def loss(att):
        f = field.replace(params=dataclasses.replace(field.params, attractor=att))
        r = jf.rollout(f, starts, dt=0.02, steps=20, stop_when_done=False, summary_only=True)
        return (r.positions[:, -1] ** 2).sum()

    g = jax.grad(loss)(field.params.attractor)
    assert np.all(np.isfinite(np.asarray(g))) and float(np.abs(np.asarray(g)).sum()) > 0
