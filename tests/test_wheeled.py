"""Wheeled robots on the smooth field (issue 8): tracking laws, chained form,
sinusoidal and Reeds–Shepp steering, approximation of holonomic paths."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from scipy.integrate import solve_ivp

import jaxfield as jf
from jaxfield import nonholonomic as nh
from jaxfield._field.kernel import vector_at
from maps import sample_free, u_trap


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def _bare(env):
    return jf.Environment(env.free, env.goal)


def _disc_clearance(env, xy):
    """Smallest distance of the polyline `xy` to the obstacles; -1 if it leaves the
    free space (exact, shapely)."""
    line = shapely.LineString(xy)
    if not env.free.covers(line):
        return -1.0
    return float(shapely.distance(line, env.free.boundary))


# ---------------------------------------------------------------- tracking


@pytest.fixture(scope="module")
def trap():
    model = nh.Unicycle(v_max=1.0, omega_max=4.0, radius=0.15)
    env = _bare(u_trap())
    envi = env.inflate(model.inflation)
    return env, envi, jf.build_field(envi), model


N, STEPS = 12, 2000


@pytest.fixture(scope="module")
def tracked():
    """One float64 tracking run (one compilation) shared by the fast tests: N starts
    aligned with the field, then N with random headings, on the U-trap map."""
    with jax.enable_x64(True):
        model = nh.Unicycle(v_max=1.0, omega_max=4.0, radius=0.15)
        env = _bare(u_trap())
        envi = env.inflate(model.inflation)
        field = jf.build_field(envi)
        a = sample_free(envi, N, seed=11, margin=0.02)
        b = sample_free(envi, N, seed=2, margin=1e-3)
        rng = np.random.default_rng(0)
        th = np.r_[np.asarray(nh.heading_of(field, a)), rng.uniform(-np.pi, np.pi, N)]
        poses = np.c_[np.r_[a, b], th]
        r = nh.track(field, poses, model, dt=0.02, steps=STEPS)
        r = jax.tree_util.tree_map(np.asarray, r)
    return env, envi, field, model, poses, r


def test_aligned_start_follows_integral_curve_exactly(tracked):
    """Started aligned, the heading stays on theta_V (float64, up to the RK4
    truncation): the position follows an integral curve of V, reparametrised."""
    env, envi, field, model, poses, r = tracked
    err = r.heading_error[:N]
    hit = np.where(r.steps_to_goal[:N] < 0, STEPS + 1, r.steps_to_goal[:N])
    moving = np.isfinite(err) & (np.arange(STEPS + 1)[None] < hit[:, None])  # before arrival
    assert moving.sum() > 1500
    # 2.1e-6 on the default (geodesic) field, whose curves turn harder at corners
    assert np.max(np.abs(err[moving])) < 5e-6
    # the robot moved along the field: its velocity is v (cos, sin)(theta_V)
    assert np.median(np.linalg.norm(r.positions[:N, -1, :2] - poses[:N, :2], axis=1)) > 1.0
    # a misaligned start is not exact (the test can fail)
    assert np.nanmax(np.abs(r.heading_error[N:])) > 0.1


def test_tracking_bounded_inputs_never_collide(tracked):
    env, envi, field, model, poses, r = tracked
    assert bool(np.all(r.reached)), np.flatnonzero(~r.reached)
    u = r.inputs
    assert np.all(np.abs(u[..., 0]) <= model.v_max + 1e-9)
    assert np.all(np.abs(u[..., 1]) <= model.omega_max + 1e-9)
    assert np.any(np.abs(u[..., 1]) > 0.9 * model.omega_max)  # the bound is active
    P = r.positions
    for i in range(len(poses)):
        # the disc of the robot never touches an obstacle (exact, shapely)
        assert _disc_clearance(env, P[i, :, :2]) >= model.radius
        # the centre stays within the margin of the field's domain
        out = shapely.distance(envi.free, shapely.points(P[i, :, :2]))
        assert np.max(out) <= model.margin
    # heading errors never grow: |e| is non-increasing along each trajectory (up to
    # the integration error), the property the margin bound rests on
    e = np.abs(r.heading_error[N:])
    e = np.where(np.isfinite(e), e, 0.0)
    assert np.max(np.diff(e, axis=1)) < 5e-6   # 1.7e-6 on the default field


@pytest.mark.slow
def test_misaligned_disc_stays_within_the_margin(trap):
    """Started facing away from the field, the centre leaves the field's domain by at
    most the margin (here the field is built on the map inflated by the radius only)."""
    env, envi, field, model = trap
    tight = env.inflate(model.radius)
    f2 = jf.build_field(tight)
    pts = sample_free(tight, N, seed=4, margin=1e-3)
    # face away from the field, the worst case for the excursion
    th = np.asarray(nh.heading_of(f2, pts)) + np.pi * 0.9
    r = nh.track(f2, np.c_[pts, th], model, dt=0.02, steps=STEPS)
    P = np.asarray(r.positions)
    out = max(float(np.max(shapely.distance(tight.free, shapely.points(P[i, :, :2]))))
              for i in range(len(pts)))
    assert 0 <= out <= model.margin


def test_robot_whose_step_rounds_away_is_reported_halted(trap, tracked):
    """A step that leaves the pose exactly as it was (here dt = 1e-9 in float32:
    every increment rounds away) leaves it so at every later step: such rows are
    `halted`, not reached, and stepping ends for them. With noise the next step
    differs, so nothing halts; in a normal run nothing does either."""
    env, envi, field, model = trap
    pts = sample_free(envi, 4, seed=7, margin=1e-2)
    poses = np.c_[pts, np.full(4, 2.0)]         # |theta| >= 1: 4e-9 rad rounds away too
    r = nh.track(field, poses, model, dt=1e-9, steps=STEPS)
    assert field.dtype == np.float32
    assert np.asarray(r.halted).all() and not np.asarray(r.reached).any()
    np.testing.assert_array_equal(np.asarray(r.positions)[:, -1], np.asarray(r.positions)[:, 0])
    noisy = nh.track(field, poses, model, dt=1e-9, steps=STEPS, noise=(0.1, 0.1))  # one compile
    assert not np.asarray(noisy.halted).any()
    assert not np.asarray(tracked[-1].halted).any()


def test_track_errors(trap):
    env, envi, field, model = trap
    with pytest.raises(nh.TrackingError, match="shape"):
        nh.track(field, np.zeros((3, 2)), model)
    with pytest.raises(jf.StartError, match="outside"):
        nh.track(field, np.array([[-5.0, -5.0, 0.0]]), model)
    with pytest.raises(nh.TrackingError, match="omega_max"):
        nh.Unicycle(omega_max=0.0)
    with pytest.raises(nh.TrackingError, match="r_min"):
        nh.CarLike(r_min=-1.0)
    pose = np.c_[sample_free(envi, 1, seed=3, margin=0.05), [0.0]]
    for bad in ((8, 60), (64, 8), (0, 8)):  # each level a multiple of the one before
        with pytest.raises(nh.TrackingError, match="refine"):
            nh.track(field, pose, model, refine=bad)


def test_field_jacobian_curvature_matches_finite_differences():
    with jax.enable_x64(True):
        env = _bare(u_trap()).inflate(0.2)
        field = jf.build_field(env)
        pts = sample_free(env, 12, seed=3, margin=0.02)
        kappa = np.asarray(nh.field_curvature(field, pts))
        cells = np.asarray(jf.locate(field, pts))
        g, p = field.geometry, field.params
        h = 1e-6
        vat = jax.jit(vector_at)
        for x, c, k in zip(pts, cells, kappa):
            f = lambda y: np.asarray(vat(g, p, jnp.asarray(y), int(c)))  # noqa: E731
            V = f(x)
            J = np.stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
            JV = J @ V
            ref = (V[0] * JV[1] - V[1] * JV[0]) / np.linalg.norm(V) ** 3
            assert abs(ref - k) <= 1e-5 * max(1.0, abs(ref))


def test_curvature_check(trap):
    env, envi, field, _ = trap
    chk = nh.curvature_check(field, 1.0, n=4000)
    assert chk.max_curvature > 0 and chk.n_samples == 4000
    loose = nh.curvature_check(field, 0.5 / chk.max_curvature, n=4000)
    tight = nh.curvature_check(field, 2.0 / chk.max_curvature, n=4000)
    assert loose.ok and not tight.ok and tight.fraction_over > 0


@pytest.mark.slow
def test_car_like_tracking_respects_its_bounds(trap):
    env, envi, field, _ = trap
    car = nh.CarLike(r_min=0.3, v_max=1.0)
    pts = sample_free(envi, N, seed=6, margin=1e-3)
    th = np.asarray(nh.heading_of(field, pts))
    r = nh.track(field, np.c_[pts, th], car, dt=0.02, steps=STEPS)
    u = np.asarray(r.inputs)
    assert np.all(u[..., 0] >= -1e-9) and np.all(u[..., 0] <= car.v_max + 1e-9)
    assert np.all(np.abs(u[..., 1]) <= u[..., 0] / car.r_min + 1e-6)
    assert np.mean(np.asarray(r.reached)) >= 0.5


@pytest.mark.slow
def test_feedback_recovers_where_replay_does_not(trap):
    env, envi, field, model = trap
    pts = sample_free(envi, N, seed=8, margin=5e-3)
    th = np.asarray(nh.heading_of(field, pts))
    poses = np.c_[pts, th]
    nominal = nh.track(field, poses, model, dt=0.02, steps=2 * STEPS)
    assert bool(np.all(nominal.reached))
    perturbed = poses + np.array([0.0, 0.0, 0.4])
    noise = (0.05, 0.3)
    closed = nh.track(field, perturbed, model, dt=0.02, steps=2 * STEPS, noise=noise, seed=1)
    opened = nh.replay(perturbed, nominal.inputs, 0.02, noise=noise, seed=1)
    goal = np.asarray(field.geometry.goal)
    tol = 0.25 * float(field.geometry.goal_radius)
    end_open = np.linalg.norm(np.asarray(opened[:, -1, :2]) - goal, axis=1)
    assert np.mean(np.asarray(closed.reached)) == 1.0
    P = np.asarray(closed.positions)
    assert min(_disc_clearance(env, P[i, :, :2]) for i in range(N)) >= model.radius
    assert np.mean(end_open <= tol) < 0.5


# ---------------------------------------------------------------- chained form


def _random_poses(system, n, rng, spread=1.0):
    q = np.zeros((n, system.dim))
    q[:, :2] = rng.normal(size=(n, 2))
    q[:, 2] = rng.uniform(-1.2, 1.2, n)
    trailers = system.info["model"] == "car_with_trailers"
    for i in range(3, system.dim):
        q[:, i] = (q[:, i - 1] if trailers else 0.0) + rng.uniform(-spread, spread, n)
    return q


@pytest.mark.parametrize("name", [pytest.param("unicycle", marks=pytest.mark.slow), "car4",
                                  pytest.param("trailers1", marks=pytest.mark.slow)])
def test_chained_round_trip_and_dynamics(name):
    system = {"unicycle": nh.unicycle(), "car4": nh.car(wheelbase=0.7),
              "trailers1": nh.car_with_trailers(1, r=0.8)}[name]
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        q = _random_poses(system, 64, rng)
        assert bool(np.all(nh.chained_domain(system, q)))
        z = np.asarray(nh.to_chained(system, q))
        q2 = np.asarray(nh.from_chained(system, z))
        np.testing.assert_allclose(q2, q, atol=1e-10)
        # the other way: chained coordinates -> poses -> chained coordinates
        zr = z + 0.1 * rng.normal(size=z.shape)
        np.testing.assert_allclose(np.asarray(nh.to_chained(system, nh.from_chained(system, zr))),
                                   zr, atol=1e-9, rtol=1e-9)
        chain = nh.chained_form(system.dim)
        u = rng.normal(size=(64, 2))

        def check(qq, uu):
            zdot = jax.jvp(lambda p: nh.to_chained(system, p), (qq,),
                           (system.velocity(qq, uu),))[1]
            v = nh.chained_inputs(system, qq, uu)
            return (zdot - chain.velocity(nh.to_chained(system, qq), v),
                    nh.inputs_from_chained(system, qq, v) - uu)

        e1, e2 = jax.vmap(check)(jnp.asarray(q), jnp.asarray(u))
        assert float(jnp.max(jnp.abs(e1))) < 1e-9
        assert float(jnp.max(jnp.abs(e2))) < 1e-9
        if name == "unicycle":
            np.testing.assert_allclose(z, np.c_[q[:, 0], np.tan(q[:, 2]), q[:, 1]], atol=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("n", [2, 3])
def test_chained_round_trip_trailers_slow(n):
    system = nh.car_with_trailers(n, r=[0.5, 1.0, 0.8][:n])
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        q = _random_poses(system, 100, rng, spread=0.8)
        q2 = np.asarray(nh.from_chained(system, nh.to_chained(system, q)))
        np.testing.assert_allclose(q2, q, atol=1e-6)


def test_chained_errors():
    with pytest.raises(nh.ChainedFormError, match="no chained form"):
        nh.to_chained(nh.brockett(), np.zeros(3))
    with pytest.raises(nh.ChainedFormError, match="shape"):
        nh.to_chained(nh.unicycle(), np.zeros(4))


# ---------------------------------------------------------------- steering


@pytest.mark.parametrize("n", [3, 4, 5])
def test_steer_sin_reaches_goal_and_respects_lemma_7_1(n):
    rng = np.random.default_rng(n)
    for _ in range(4):
        z0 = 0.5 * rng.normal(size=n)
        z1 = z0 + 0.3 * rng.normal(size=n)
        a1 = float(rng.uniform(0.2, 1.0)) * (1 if rng.random() < 0.5 else -1)
        p = nh.steer_sin(z0, z1, a1=a1, T=1.5)
        np.testing.assert_allclose(p.z[-1], z1, atol=1e-10)

        def f(t, z):
            w = p.omega
            v1 = p.a0 + p.a1 * np.sin(w * t)
            v2 = p.b[0] + sum(p.b[k] * np.cos(k * w * t) for k in range(1, n - 1))
            return np.r_[v1, v2, z[1:n - 1] * v1]

        ref = solve_ivp(f, (0, p.T), z0, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(ref.y[:, -1], z1, atol=1e-7)
        A = nh.lemma71_bound(p)
        dev = np.max(np.abs(p.z - z0), axis=0)
        assert np.all(dev <= A * (1 + 1e-9))
        assert dev[0] >= abs(p.a0 * p.T) * (1 - 1e-9)  # z_1 moves by a0 T over the period


def test_steer_sin_errors():
    with pytest.raises(nh.SteeringError, match="a1 = 0"):
        nh.steer_sin(np.zeros(3), np.ones(3), a1=0.0)
    with pytest.raises(nh.SteeringError, match="within"):
        nh.steer_sin_car([0, 0, 0], [1, 0, 2.0])


def test_steer_sin_car_is_feasible():
    q0, q1 = np.array([1.0, 2.0, 0.3]), np.array([1.8, 2.4, 1.1])
    sp = nh.steer_sin_car(q0, q1, samples=2049)
    np.testing.assert_allclose(sp.poses[0], q0, atol=1e-12)
    np.testing.assert_allclose(sp.poses[-1], q1, atol=1e-9)
    np.testing.assert_allclose(sp.poses[-2], q1, atol=5e-3)  # the end is reached, not pasted
    feas = nh.check_feasible(sp.poses)
    assert feas.lateral < 1e-7
    # a path that slides sideways is caught by the same check
    slide = np.stack([np.linspace(0, 0, 50), np.linspace(0, 1, 50), np.zeros(50)], 1)
    assert nh.check_feasible(slide).slip > 0.99
    assert sp.length >= np.linalg.norm(q1[:2] - q0[:2])


def test_reeds_shepp_steering():
    import rsplan  # noqa: F401  (in the test extra; for users: pip install "jaxfield[wheeled]")
    rng = np.random.default_rng(0)
    for _ in range(10):
        q0 = np.r_[rng.normal(size=2), rng.uniform(-np.pi, np.pi)]
        q1 = np.r_[rng.normal(size=2), rng.uniform(-np.pi, np.pi)]
        sp = nh.reeds_shepp(q0, q1, 0.7, step=0.01)
        np.testing.assert_allclose(sp.poses[0], q0, atol=1e-9)
        np.testing.assert_allclose(sp.poses[-1, :2], q1[:2], atol=1e-6)
        assert abs(_wrap(sp.poses[-1, 2] - q1[2])) < 1e-6
        feas = nh.check_feasible(sp.poses)
        assert feas.lateral < 1e-9 and feas.curvature <= 1 / 0.7 * (1 + 1e-3)
        seg = np.linalg.norm(np.diff(sp.poses[:, :2], axis=0), axis=1).sum()
        assert abs(seg - sp.length) < 1e-3 * sp.length + 1e-6
        assert sp.cusps == nh.count_cusps(sp.directions)
        # moving forward means the heading points along the motion
        d = np.diff(sp.poses[:, :2], axis=0)
        th = 0.5 * (sp.poses[1:, 2] + sp.poses[:-1, 2])
        fwd = d[:, 0] * np.cos(th) + d[:, 1] * np.sin(th)
        assert np.all(np.sign(fwd[np.abs(fwd) > 1e-9]) == sp.directions[np.abs(fwd) > 1e-9])


# ---------------------------------------------------------------- approximation


@pytest.fixture(scope="module")
def trap_car():
    env = _bare(u_trap())
    radius = 0.1
    envi = env.inflate(radius + 0.1)
    return env, envi, jf.build_field(envi), radius


@pytest.mark.parametrize("steering", ["sinusoidal", "reeds-shepp"])
def test_approximate_path_feasible_and_collision_free(trap_car, steering):
    if steering == "reeds-shepp":
        import rsplan  # noqa: F401
    env, envi, field, radius = trap_car
    pts = sample_free(envi, 3, seed=9, margin=5e-3)
    rng = np.random.default_rng(1)
    goal = np.asarray(field.geometry.goal, np.float64)
    r_min = 0.5
    for p in pts:
        start = np.r_[p, rng.uniform(-np.pi, np.pi)]
        gpose = np.r_[goal, rng.uniform(-np.pi, np.pi)]
        fp = nh.approximate_path(field, start, gpose, steering=steering, env=env,
                                 r_min=r_min, radius=radius)
        np.testing.assert_allclose(fp.poses[0], start, atol=1e-9)
        np.testing.assert_allclose(fp.poses[-1, :2], gpose[:2], atol=1e-6)
        assert abs(_wrap(fp.poses[-1, 2] - gpose[2])) < 1e-6
        feas = nh.check_feasible(fp.poses)
        assert feas.lateral < 1e-4
        if steering == "reeds-shepp":
            assert feas.curvature <= (1 + 1e-3) / r_min
        # exact collision check of the robot's disc along the sampled path
        assert _disc_clearance(env, fp.poses[:, :2]) >= radius
        assert fp.maneuvers == nh.count_cusps(fp.directions) and fp.pieces >= 1
        planar = np.linalg.norm(np.diff(fp.holonomic[:, :2], axis=0), axis=1).sum()
        assert fp.length >= 0.9 * planar


def test_approximation_refuses_a_path_without_clearance(trap_car):
    env, envi, field, radius = trap_car
    # a straight line through the U obstacle
    H = np.array([[1.0, 3.0, 0.0], [8.0, 3.0, 0.0]])
    with pytest.raises(nh.ApproximationError, match="not collision-free"):
        nh.approximate_holonomic(H, env, steering="sinusoidal", radius=radius)


def test_metric_complexity_of_a_lateral_path():
    H = np.stack([np.zeros(11), np.linspace(0, 2, 11), np.zeros(11)], 1)
    assert nh.metric_complexity(H, 0.1) == pytest.approx(2 / 0.01)
    H[:, 2] = np.pi / 2  # driving along the path: no lateral motion
    assert nh.metric_complexity(H, 0.1) == pytest.approx(0.0, abs=1e-9)


def test_parking_maneuvers_grow_as_the_corridor_narrows():
    import rsplan  # noqa: F401
    counts = []
    for eps in (0.4, 0.2):
        strip = shapely.box(-eps / 2, -0.05, eps / 2, 0.55)
        H = np.stack([np.zeros(21), np.linspace(0, 0.5, 21), np.zeros(21)], 1)
        fp = nh.approximate_holonomic(H, strip, steering="reeds-shepp", r_min=1.0,
                                      step=0.005, strategy="greedy")
        assert _disc_clearance(jf.Environment(strip, (0.0, 0.25)), fp.poses[:, :2]) >= 0
        counts.append(fp.maneuvers)
    assert counts[1] > 2.5 * counts[0]  # theory: x4
