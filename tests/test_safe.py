"""What users receive stays in the free space: safe stepping (saved states and the
chords between them), the exact segment walk it rests on, and the field's
continuity across crossed faces in float32."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import jax

import jaxfield as jf
from jaxfield._field.locate import segment_free

import maps


def chords_outside(free, positions) -> int:
    """Trajectories with a saved state or a chord between saved states outside `free`."""
    P = np.asarray(positions, np.float64)
    lines = shapely.linestrings(P)
    return int(np.sum(~shapely.covered_by(lines, free)))


@pytest.fixture(scope="module")
def clutter():
    env = maps.random_clutter(0, n_obstacles=50)
    return env, jf.build_field(env)


@pytest.fixture(scope="module")
def clutter_starts(clutter):
    return maps.sample_free(clutter[0], 150, seed=3)


@pytest.mark.parametrize("save_every", [1, 4])
def test_safe_stepping_keeps_states_and_chords_free_at_coarse_dt(clutter, clutter_starts, save_every):
    env, field = clutter
    lo, hi = np.asarray(env.free.bounds).reshape(2, 2)
    dt = float(np.linalg.norm(hi - lo)) / 60      # coarse: ~5 steps across a gap
    kw = dict(dt=dt, steps=1200, save_every=save_every)
    plain = jf.rollout(field, clutter_starts, safe=False, **kw)
    safe = jf.rollout(field, clutter_starts, **kw)
    # the test bites: plain fixed steps cut corners at this dt
    assert chords_outside(env.free, plain.positions) > 0
    assert plain.shortened is None
    assert not np.asarray(safe.halted).any()
    assert chords_outside(env.free, safe.positions) == 0
    assert bool(np.asarray(safe.reached).all())
    short = np.asarray(safe.shortened)
    assert short.shape == (len(clutter_starts),) and short.sum() > 0


def test_safe_stepping_changes_nothing_where_no_chord_is_at_risk(clutter, clutter_starts):
    """At a fine dt on a field whose plain chords are all free, a step is shortened
    only where its chord really left the free space: the paths agree."""
    env, field = clutter
    kw = dict(dt=0.01, steps=4000)
    plain = jf.rollout(field, clutter_starts[:40], safe=False, **kw)
    safe = jf.rollout(field, clutter_starts[:40], **kw)
    P0, P1 = np.asarray(plain.positions), np.asarray(safe.positions)
    clean = ~np.asarray(safe.shortened).astype(bool)
    assert clean.sum() >= 30
    np.testing.assert_array_equal(P0[clean], P1[clean])
    assert chords_outside(env.free, safe.positions) == 0


def test_corner_hugging_field_is_safe(clutter_starts, clutter):
    """Attractors 3 % of the exit face from its end (the corner a shortest path
    bends around) and face fields aimed at the exit: trajectories graze obstacle
    corners; their chords stay free with safe stepping, and some steps had to be
    shortened. (At exit_point=0.0 the attractor is the obstacle's corner itself:
    the certificate's Proposition 2 margin is 0 and trajectories converge to the
    corner, 6 of 20 not arriving in 3,000 steps even with plain stepping.)"""
    env, _ = clutter
    field = jf.build_field(env, cell_field="exit-point", face_field="toward-exit",
                           field_options=dict(exit_point=0.03), strict=True)
    r = jf.rollout(field, clutter_starts, dt=0.05, steps=3000, save_every=2)
    assert chords_outside(env.free, r.positions) == 0
    assert bool(np.asarray(r.reached).all())
    assert int(np.asarray(r.shortened).sum()) > 0


@pytest.fixture(scope="module")
def spiral():
    env = maps.spiral(0)
    lo, hi = np.asarray(env.free.bounds).reshape(2, 2)
    return env, float(np.linalg.norm(hi - lo)), maps.sample_free(env, 64, seed=3)


@pytest.mark.parametrize("margin, passes", [pytest.param(0.05, False, marks=pytest.mark.slow), (None, True)])
def test_default_geodesic_field_keeps_trajectories_off_corners(spiral, margin, passes):
    """Where a crossed face meets a wall at an obstacle corner, face vectors within
    `geodesic_margin` of the face (and of the wall) make the flow contract into the
    corner. With 0.05 (the old default) the spiral's trajectories passed its corners
    4e-6 to 8e-5 diagonals away, closer than a coarse step can follow (5 of these
    64 starts halted at dt = diagonal / 100, after every retry level at every step
    near the corner: ~80x the default's wall time); the default keeps them >= 1e-4
    diagonals off, and every start arrives at the coarse step (the old margin's
    case is `slow`: it bites, and it is slow)."""
    env, diag, starts = spiral
    opts = None if margin is None else dict(geodesic_margin=margin)
    field = jf.build_field(env, field_options=opts)
    fine = jf.rollout(field, starts[:16], dt=diag / 1000, steps=8000, save_every=4)
    P = np.asarray(fine.positions, np.float64).reshape(-1, 2)
    clearance = float(shapely.distance(shapely.points(P), env.free.boundary).min()) / diag
    coarse = jf.rollout(field, starts, dt=diag / 100, steps=1200)
    ok = bool(np.asarray(coarse.reached).all()) and not np.asarray(coarse.halted).any()
    assert (clearance >= 1e-4 and ok) == passes, (clearance, np.asarray(coarse.halted).sum())
    assert chords_outside(env.free, coarse.positions) == 0


def test_rows_that_cannot_move_are_reported_halted(clutter_starts, clutter):
    """At exit_point=0 the attractor is the obstacle's corner itself (Proposition
    2's margin is 0, the field is not certified): trajectories run into corners,
    where no shortened step keeps its chord free. Such a row is halted (it would
    wait there at every later step): reported, not reached, resting at a corner."""
    env, _ = clutter
    field = jf.build_field(env, cell_field="exit-point", face_field="toward-exit",
                           field_options=dict(exit_point=0.0))
    r = jf.rollout(field, clutter_starts[:6], dt=0.05, steps=3000, save_every=2)
    reached, halted = np.asarray(r.reached), np.asarray(r.halted)
    assert halted.any() and reached.any()          # both kinds occur in these starts
    assert not np.any(reached & halted)
    assert np.all(reached | halted)                # nothing else stopped them
    last = np.asarray(r.positions)[halted, -1]
    gap = shapely.distance(shapely.points(last), env.free.boundary)
    assert np.all(gap < 1e-3)                      # halted at the boundary, inside
    assert np.all(shapely.covered_by(shapely.points(last), env.free))


def test_segment_walk_agrees_with_shapely(clutter):
    env, field = clutter
    rng = np.random.default_rng(0)
    a = maps.sample_free(env, 400, seed=5)
    b = a + rng.normal(scale=0.8, size=a.shape)
    inside = shapely.intersects_xy(env.free, b[:, 0], b[:, 1])
    a, b = a[inside], b[inside]
    ca, cb = np.asarray(jf.locate(field, a)), np.asarray(jf.locate(field, b))
    walk = jax.vmap(segment_free, in_axes=(None, 0, 0, 0, 0, None))
    free = np.asarray(walk(field.geometry, jax.numpy.asarray(a, field.dtype), ca,
                           jax.numpy.asarray(b, field.dtype), cb, 64))
    truth = shapely.covered_by(shapely.linestrings(np.stack([a, b], 1)), env.free)
    assert truth.sum() > 40 and (~truth).sum() > 40   # both kinds are tested
    # a segment called free is free; a blocked one is never called free
    assert not np.any(free & ~truth)
    assert np.mean(free == truth) > 0.99  # disagreements only where a chord grazes a corner


def test_segment_walk_sees_chords_grazing_a_corner_through_doors():
    """Chords between saved states (save_every=10, dt=0.02) of the soak run
    (experiments/soak.py) on clutter400, each passing an obstacle corner on the
    obstacle's side by less than a float32 ulp (depth 2e-8 - 8e-7 at coordinates
    ~9.4), across a door that ends at the corner: which face at the corner the
    chord crosses is decided within rounding. The first three entered the cell
    beyond the corner outside one of its walls (the entry test sees them); the
    last two went from door to door, skipping the cells that hold the corner's
    walls (the corner test: `face_corner`)."""
    env = maps.random_clutter(0, n_obstacles=400)
    field = jf.build_field(env)
    a = np.array([[9.385945320129395, 9.789783477783203], [9.382543563842773, 9.788064002990723],
                  [9.385821342468262, 9.789895057678223], [6.72545862197876, 9.751593589782715],
                  [6.718563079833984, 9.7420015335083]], np.float32)
    b = np.array([[9.314600944519043, 9.749688148498535], [9.325328826904297, 9.754088401794434],
                  [9.307280540466309, 9.744224548339844], [6.795454978942871, 9.717452049255371],
                  [6.788423538208008, 9.726236343383789]], np.float32)
    truth = shapely.covered_by(shapely.linestrings(np.stack([a, b], 1).astype(np.float64)), env.free)
    assert not truth.any()   # each grazes the corner on the obstacle's side
    ca, cb = np.asarray(jf.locate(field, a)), np.asarray(jf.locate(field, b))
    assert np.all(ca >= 0) and np.all(cb >= 0) and np.all(ca != cb)
    walk = jax.vmap(segment_free, in_axes=(None, 0, 0, 0, 0))
    free = np.asarray(walk(field.geometry, jax.numpy.asarray(a), ca, jax.numpy.asarray(b), cb))
    assert not free.any()
    # the corners are flagged where the free space's boundary has them
    corner = np.asarray(field.geometry.face_corner)
    assert corner.any() and not (corner & ~np.asarray(field.geometry.face_mask)).any()


def test_segment_walk_in_3d_box_world():
    bounds = np.array([[0, 4], [0, 4], [0, 4]], float)
    boxes = [np.array([[1, 3], [1, 3], [0, 2.5]], float)]
    cx = jf.decompose_boxes(bounds, boxes)
    field = jf.build_field(cx, goal=np.array([3.5, 3.5, 3.5]))
    a = np.array([[0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [0.5, 0.5, 3.0]])
    b = np.array([[3.5, 3.5, 1.0], [0.5, 3.5, 1.0], [3.5, 3.5, 3.0]])   # through the box; around; over
    ca, cb = np.asarray(jf.locate(field, a)), np.asarray(jf.locate(field, b))
    walk = jax.vmap(segment_free, in_axes=(None, 0, 0, 0, 0, None))
    free = np.asarray(walk(field.geometry, jax.numpy.asarray(a, field.dtype), ca,
                           jax.numpy.asarray(b, field.dtype), cb, 64))
    assert free.tolist() == [False, True, True]


@pytest.mark.parametrize("name", ["clutter", "office", "maze"])
def test_float32_field_continuous_across_crossed_faces(name):
    """Short segments across every crossed face (away from its ends) in float32:
    the field on the two sides agrees to 1e-4 (it equals the shared face vector
    there). Points just beyond a face used to be located in the cell they had left.
    Points within 100 segment lengths of another face's line of either cell are
    left out: there the blend of two faces changes over that distance (clutter has
    a wall and an exit face 0.2 degrees from collinear, where the field, continuous,
    turns by 0.26 rad within 3e-5 of the face in float64 too)."""
    env = {"clutter": lambda: maps.random_clutter(0, n_obstacles=50),
           "office": lambda: jf.example_environment("office"),
           "maze": lambda: maps.maze(0)}[name]()
    field = jf.build_field(env)
    assert field.dtype == np.float32
    cx, plan = field.info.complex, field.info.plan
    c = np.flatnonzero(plan.exit_face >= 0)
    t = np.linspace(0.1, 0.9, 9)
    fv = np.stack([np.asarray(cx.face_vertices[k][plan.exit_face[k]]) for k in c])  # (M, 2, 2)
    p = (1 - t)[None, :, None] * fv[:, None, 0] + t[None, :, None] * fv[:, None, 1]
    n = np.stack([cx.normals[k][plan.exit_face[k]] for k in c])[:, None, :]
    scale = float(np.max(np.abs(cx.bounds)))
    delta = 3e-6 * scale     # a few float32 ulps at the map's coordinates
    # distance of each point to the lines of the other faces of its two cells
    room = np.full(p.shape[:2], np.inf)
    for m, k in enumerate(c):
        for cell, skip in ((k, plan.exit_face[k]), (plan.successor[k], None)):
            N, O = np.asarray(cx.normals[cell]), np.asarray(cx.offsets[cell])
            d = np.abs(p[m] @ N.T - O)   # (9, faces)
            other = [j for j in range(len(O)) if j != skip and not np.all(d[:, j] < 1e-9 * scale)]
            room[m] = np.minimum(room[m], d[:, other].min(axis=1))
    keep = (room > 100 * delta).reshape(-1)
    assert keep.mean() > 0.9, keep.mean()
    before = (p - delta * n).reshape(-1, 2)[keep]
    after = (p + delta * n).reshape(-1, 2)[keep]
    va = np.asarray(jf.evaluate(field, before))
    vb = np.asarray(jf.evaluate(field, after))
    jump = np.linalg.norm(va - vb, axis=1)
    assert np.all(np.isfinite(jump))
    assert jump.max() < 1e-4, (jump.max(), before[np.argmax(jump)])
