"""Tuning (issue 5): differentiable rollouts, the guarantee-preserving
parameterisation, the path-quality losses, `tune` / `make_step`, the CLI."""

import numpy as np
import jax
import jax.numpy as jnp
import optax
import pytest

import jaxfield as jf
from jaxfield import losses
from jaxfield._rollout import Rollout
from helpers import collisions
from maps import spiral, u_trap, sample_free
from conftest import assert_close


@pytest.fixture(scope="module")
def trap():
    env = u_trap()
    field = jf.build_field(env)
    return env, field


@pytest.fixture(scope="module")
def tuned_run(trap):
    """One short tuning run whose every iterate is certified (compiled once)."""
    env, field = trap
    starts = sample_free(env, 24, seed=3)
    certs = []

    def check(k, f, value):
        certs.append((k, jf.certify(f), value))

    tuned, hist = jf.tune(field, starts, loss="bending", steps=12, horizon=160,
                          learning_rate=0.05, callback=check)
    return starts, tuned, hist, certs


def _rollout_of(x, dt=0.1):
    x = jnp.asarray(x, jnp.float32)
    n, t = x.shape[0], x.shape[1]
    return Rollout(x, jnp.zeros((n, t), jnp.int32), jnp.ones(n, bool),
                   jnp.full(n, t - 1, jnp.int32), jnp.asarray(dt, jnp.float32))


# ---- losses on known polylines ------------------------------------------------


def test_bending_and_length_of_known_polylines():
    # a staircase: right, up, right, up (3 turns of +-90 degrees), then frozen
    pts = np.array([[0, 0], [1, 0], [1, 1], [2, 1], [2, 2], [2, 2], [2, 2]], float)
    r = _rollout_of(pts[None])
    assert_close(losses.bending(r), 3 * np.pi / 2, scale=10)
    assert_close(losses.length(r), 4.0, scale=10)
    # a straight line bends by nothing
    line = np.stack([np.linspace(0, 1, 20), np.linspace(0, 2, 20)], 1)
    assert float(losses.bending(_rollout_of(line[None]))) < 1e-5
    assert float(losses.curvature(_rollout_of(line[None]))) < 1e-5


def test_curvature_of_a_circle_arc():
    # int kappa^2 ds over an arc of angle A on a circle of radius R is A / R
    R, A = 2.0, np.pi
    t = np.linspace(0, A, 400)
    arc = R * np.stack([np.cos(t), np.sin(t)], 1)
    r = _rollout_of(arc[None])
    np.testing.assert_allclose(float(losses.curvature(r)), A / R, rtol=2e-2)
    np.testing.assert_allclose(float(losses.bending(r)), A, rtol=2e-2)


def test_per_trajectory_and_weighted(trap):
    _, field = trap
    pts = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 0], [2, 0]]], float)
    r = _rollout_of(pts)
    per = np.asarray(losses.bending(r, reduce="none"))
    assert per.shape == (2,) and per[0] > 1.5 and per[1] < 1e-6
    w = losses.weighted({"bending": 2.0, "length": 0.5})
    assert_close(w(r), 2 * per.mean() + 0.5 * 2.0, scale=10)
    with pytest.raises(ValueError, match="reduce"):
        losses.bending(r, reduce="max")


def test_control_effort_is_zero_at_rest_and_grows_with_turns():
    still = _rollout_of(np.zeros((1, 30, 2)))
    assert float(losses.control_effort(still)) == 0.0
    t = np.linspace(0, 3, 31)
    straight = np.stack([t, 0 * t], 1)
    zigzag = np.stack([t, 0.3 * np.sign(np.sin(4 * t))], 1)
    e_line = float(losses.control_effort(_rollout_of(straight[None])))
    e_zig = float(losses.control_effort(_rollout_of(zigzag[None])))
    assert 0 < e_line < e_zig


def test_clearance_penalises_the_boundary(trap):
    env, field = trap
    lo = np.asarray(env.free.bounds[:2])
    inner = sample_free(env, 1, seed=5)[0]
    # one trajectory hugging the outer wall, one far from everything (the centre of a cell)
    near = np.array([lo[0] + 1e-3, inner[1]])
    far = np.asarray(field.info.complex.centroids[np.argmax(
        [np.ptp(v, axis=0).min() for v in field.info.complex.vertices])])
    pts = np.stack([np.repeat(near[None], 5, 0), np.repeat(far[None], 5, 0)])
    cells = np.asarray(jf.locate(field, pts.reshape(-1, 2))).reshape(2, 5)
    r = Rollout(jnp.asarray(pts, field.dtype), jnp.asarray(cells), jnp.ones(2, bool),
                jnp.zeros(2, jnp.int32), jnp.asarray(0.1, field.dtype))
    pen = np.asarray(losses.clearance(r, field, radius=0.3, reduce="none"))
    assert pen[0] > 0.3 and pen[1] == 0.0
    with pytest.raises(ValueError, match="needs the field"):
        losses.clearance(r)


# ---- the parameterisation keeps the guarantee ----------------------------------


def test_every_unconstrained_value_is_admissible(trap):
    _, field = trap
    par = jf.parameterize(field)
    z0 = par.unconstrain(field.params)
    assert jf.certify(par.field(field, z0)).ok
    for seed, scale in [(0, 1.0), (1, 30.0), (2, 1e4)]:
        k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
        z = jf.Unconstrained(scale * jax.random.normal(k1, z0.attractor.shape),
                             scale * jax.random.normal(k2, z0.face_vectors.shape))
        cert = jf.certify(par.field(field, z))
        assert cert.ok, cert.summary()


def test_optimiser_pushed_to_an_inadmissible_attractor_stays_admissible(trap):
    """Adam drives every attractor towards a point far behind its exit face (and
    outside the side faces): the parameterisation lands on the boundary, never beyond."""
    _, field = trap
    par = jf.parameterize(field)
    cx, plan = field.info.complex, field.info.plan
    cells = np.flatnonzero(plan.exit_face >= 0)
    target = np.asarray(field.params.attractor).copy()
    for c in cells:  # the far side of the cell, well outside it
        target[c] = 2 * cx.centroids[c] - target[c] + 5 * (cx.centroids[c] - target[c])
    target = jnp.asarray(target, field.dtype)

    def loss(z):
        return jnp.sum((par.constrain(z).attractor - target) ** 2)

    opt = optax.adam(0.5)
    z = par.unconstrain(field.params)
    state = opt.init(z)
    first = float(loss(z))
    for k in range(60):
        g = jax.grad(loss)(z)
        upd, state = opt.update(g, state, z)
        z = optax.apply_updates(z, upd)
        if k % 15 == 14:
            cert = jf.certify(par.field(field, z))
            assert cert.ok, cert.summary()
    assert float(loss(z)) < first  # it did move towards the target, as far as allowed
    p = np.asarray(par.constrain(z).attractor)
    for c in cells:  # on or beyond the exit face, within the other faces
        e = plan.exit_face[c]
        assert cx.normals[c][e] @ p[c] >= cx.offsets[c][e] - 1e-5


def test_tuning_run_certifies_every_iterate(tuned_run):
    _, tuned, hist, certs = tuned_run
    assert len(certs) == 13  # 12 updates + the final parameters
    bad = [(k, c.summary()) for k, c, _ in certs if not c.ok]
    assert not bad, bad[0]
    assert jf.certify(tuned).ok
    assert hist.loss.shape == (13,) and np.all(np.isfinite(hist.loss))
    assert hist.loss[hist.best_step] < hist.loss[0]  # tuning reduced the training loss


def test_tuned_field_is_an_ordinary_field(trap, tuned_run, tmp_path):
    env, _ = trap
    starts, tuned, _, _ = tuned_run
    # the training starts and as many held-out ones (one compiled rollout): all
    # arrive, and no saved state or chord between saved states leaves the free space
    held_out = sample_free(env, len(starts), seed=11)
    for s in (starts, held_out):
        r = jf.rollout(tuned, s, dt=0.05, steps=800)
        assert bool(np.all(r.reached))
        c = collisions(env.free, r.positions)
        assert not c, str(c)
    jf.save_field(tuned, tmp_path / "t.npz")
    back = jf.load_field(tmp_path / "t.npz")
    assert_close(jf.evaluate(back, starts), jf.evaluate(tuned, starts), scale=10)


def test_make_step_user_loop(trap, tuned_run):
    env, field = trap
    starts = jnp.asarray(sample_free(env, 24, seed=3), field.dtype)
    ts = jf.make_step(field, loss="bending", learning_rate=0.05, horizon=160)
    z, state = ts.init()
    values = []
    for _ in range(3):
        z, state, v = ts.step(z, state, starts)
        values.append(float(v))
    # the same loss and update as tune's first steps (same compiled step)
    _, _, hist, _ = tuned_run
    np.testing.assert_allclose(values, hist.loss[:3], rtol=1e-4)
    assert jf.certify(ts.field(z)).ok


# ---- gradients -------------------------------------------------------------------


@pytest.fixture(scope="module")
def small64():
    with jax.enable_x64(True):
        env = spiral(turns=1)
        field = jf.build_field(env)
        starts = jnp.asarray(sample_free(env, 8, seed=2), jnp.float64)
        yield env, field, starts


H64 = dict(dt=0.05, steps=30, stop_when_done=False, integrator="euler")  # one compilation


def _loss_fn(field, starts, loss=losses.curvature):
    def f(att, fv):
        ff = field.replace(params=jf.FieldParams(att, fv))
        r = jf.rollout(ff, starts, **H64)
        return loss(r, ff) + 0.1 * losses.length(r, ff)
    return f


def test_differentiable_scan_gets_through_cells_thinner_than_its_substeps():
    """The fixed-length scan that tuning differentiates redoes a suspect step in
    adaptive substeps (down to dt/512): on a clutter map whose thin cells stall a
    single level of 8 substeps, every start reaches the goal."""
    from jaxfield._rollout import _rollout
    from maps import random_clutter

    env = random_clutter(seed=0, n_obstacles=60)
    field = jf.build_field(env)
    starts = jnp.asarray(sample_free(env, 48, seed=1), field.dtype)
    args = (jnp.asarray(0.05, field.dtype), jnp.asarray(0.25 * float(field.geometry.goal_radius),
                                                         field.dtype))
    kw = dict(steps=300, save_every=1, stop_when_done=False, integrator="heun",
              summary_only=True, safe=False)
    one = _rollout(field, starts, *args, refine=(8,), **kw)
    assert not np.asarray(one.reached).all()  # 44 of 48: the test can fail
    adaptive = _rollout(field, starts, *args, **kw)
    assert np.asarray(adaptive.reached).all()


# three compilations of the float64 rollout (forward, linearised, transposed): in
# CI's slow run (conftest.CI_SLOW); the fast suite's reverse-mode check is the
# finite-difference test below
@pytest.mark.slow
def test_check_grads_rollout_loss_float64(small64):
    from jax.test_util import check_grads

    _, field, starts = small64
    with jax.enable_x64(True):
        f = _loss_fn(field, starts)
        check_grads(f, (field.params.attractor, field.params.face_vectors), order=1,
                    modes=["rev"], eps=1e-6, atol=1e-4, rtol=1e-4)


def test_bending_gradient_matches_finite_differences(small64):
    _, field, starts = small64
    with jax.enable_x64(True):
        par = jf.parameterize(field)
        z = par.unconstrain(field.params)

        def f(z):
            ff = par.field(field, z)
            r = jf.rollout(ff, starts, **H64)
            return losses.bending(r, ff)

        g = jax.grad(f)(z)
        k1, k2 = jax.random.split(jax.random.PRNGKey(0))
        d = jf.Unconstrained(jax.random.normal(k1, z.attractor.shape),
                             jax.random.normal(k2, z.face_vectors.shape))
        eps = 1e-6
        shift = lambda s: jax.tree_util.tree_map(lambda a, b: a + s * b, z, d)  # noqa: E731
        fd = (f(shift(eps)) - f(shift(-eps))) / (2 * eps)
        an = sum(float(jnp.vdot(a, b)) for a, b in zip(jax.tree_util.tree_leaves(g),
                                                       jax.tree_util.tree_leaves(d)))
        np.testing.assert_allclose(an, float(fd), rtol=1e-4, atol=1e-6)


def test_gradients_finite_on_faces_bisectors_and_goal(small64):
    """Starts on shared faces, on face vertices, exactly at the goal and within the
    goal tolerance (already reached): every gradient is finite."""
    _, field, _ = small64
    with jax.enable_x64(True):
        cx = field.info.complex
        inner = np.flatnonzero(cx.face_neighbor >= 0)
        on_faces = cx.face_centroids[inner[:4]]
        fv = np.asarray(cx.face_vertices[int(cx.face_cell[inner[0]])][int(cx.face_local[inner[0]])])
        goal = np.asarray(field.goal)
        tol = 0.25 * float(field.geometry.goal_radius)
        pts = np.concatenate([on_faces, 0.999 * fv[:1] + 0.001 * goal[None], goal[None],
                              goal[None] + [0.5 * tol, 0], goal[None] + [2 * tol, 0]])
        starts = jnp.asarray(pts, jnp.float64)
        every = losses.weighted({name: 1.0 for name in losses.NAMES})
        g = jax.grad(_loss_fn(field, starts, loss=every), argnums=(0, 1))(
            field.params.attractor, field.params.face_vectors)
        for leaf in g:
            assert bool(jnp.all(jnp.isfinite(leaf)))
        assert float(jnp.abs(g[0]).max()) > 0  # and not all zero


# ---- errors and the command line ------------------------------------------------


def test_bad_inputs_raise(trap):
    env, field = trap
    good = sample_free(env, 4, seed=1)
    with pytest.raises(jf.StartError, match="outside the free space"):
        jf.tune(field, np.array([[-5.0, -5.0]]), steps=1)
    with pytest.raises(jf.StartError, match="NaN"):
        jf.tune(field, np.array([[np.nan, 1.0]]), steps=1)
    with pytest.raises(ValueError, match="loss must be one of"):
        jf.tune(field, good, loss="wiggle", steps=1)
    with pytest.raises(ValueError, match="integrator"):
        jf.make_step(field, integrator="leapfrog")
    with pytest.raises(ValueError, match="margin"):
        jf.parameterize(field, margin=0.0)


def test_cli_tune_writes_field_and_figure(tmp_path, tuned_run):
    import json

    from jaxfield.cli import main

    env_path = tmp_path / "trap.geojson"
    env_path.write_text(json.dumps(u_trap().to_geojson()))
    out = tmp_path / "tuned.npz"
    # the training batch, horizon and rate of `tuned_run`: the compiled step is reused
    rc = main(["tune", str(env_path), "--loss", "bending", "--steps", "3", "--train", "24",
               "--test", "16", "--horizon", "160", "--lr", "0.05", "--out", str(out)])
    assert rc == 0
    tuned = jf.load_field(out)
    assert jf.certify(tuned).ok
    summary = json.loads((tmp_path / "tuned.json").read_text())
    assert summary["certified"] is True and summary["steps"] == 3
    assert (tmp_path / "tuned.png").stat().st_size > 10_000
