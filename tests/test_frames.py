"""Coordinates far from the origin and at other scales, in float32: a field keeps a
float64 origin of its own, the user's coordinates go in and come out."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import shapely
from shapely import affinity

import jaxfield as jf

import maps

OFFSET = np.array([5e5, 5e6])   # UTM-like metres: float32 resolves 0.5 there


def moved(env, offset, scale):
    free = affinity.affine_transform(env.free, [scale, 0, 0, scale, offset[0], offset[1]])
    return jf.Environment(free, np.asarray(env.goal) * scale + offset, None)


def _office_run(**build):
    """The office map, its field, 40 starts and their trajectories at the origin."""
    env = jf.example_environment("office")
    field = jf.build_field(env, **build)
    starts = maps.sample_free(env, 40, seed=2)
    r = jf.rollout(field, starts, dt=0.02, steps=3000)
    return env, field, starts, np.asarray(r.positions, np.float64)


def _diameter(env):
    return float(np.linalg.norm(np.ptp(np.asarray(env.free.bounds).reshape(2, 2), axis=0)))


@pytest.fixture(scope="module")
def office():
    return _office_run()


@pytest.mark.parametrize("offset,scale", [(OFFSET, 1.0), (OFFSET, 1e-3), (OFFSET, 1e3),
                                          (np.zeros(2), 1e-3)])
def test_far_and_scaled_maps_give_the_same_trajectories_in_float32(office, offset, scale):
    env0, field0, starts0, P0 = office
    env = moved(env0, offset, scale)
    field = jf.build_field(env)
    assert field.dtype == np.float32
    assert jf.certify(field).ok
    diam = _diameter(env0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # float64 NumPy starts: no precision warning
        r = jf.rollout(field, starts0 * scale + offset, dt=0.02 * scale, steps=3000)
    P = np.asarray(r.positions, np.float64)
    assert bool(np.asarray(r.reached).all())
    assert int(np.sum(~shapely.covered_by(shapely.linestrings(P), env.free))) == 0
    n = min(P.shape[1], P0.shape[1])
    dev = np.max(np.abs((P[:, :n] - offset) / scale - P0[:, :n])) / diam
    assert dev < 1e-4


@pytest.fixture(scope="module")
def office_geodesic():
    return _office_run(plan="geodesic")


@pytest.mark.parametrize("scale", [1.0, 1e-3])
def test_far_and_scaled_geodesic_fields_are_the_same(office_geodesic, scale):
    """The geodesic field (route splits, plan votes, anchors) far from the origin:
    the same cells, plan and anchors as at the origin, the same trajectories. Far
    away, rounding of `face_offset - n . x` once moved anchors off the cells'
    corners and the plan changed (8 of 40 trajectories 1-5 % of the diagonal off)."""
    env0, field0, starts0, P0 = office_geodesic
    env = moved(env0, OFFSET, scale)
    field = jf.build_field(env, plan="geodesic")
    assert field.n_cells == field0.n_cells
    np.testing.assert_array_equal(field.info.plan.successor, field0.info.plan.successor)
    np.testing.assert_array_equal(field.info.plan.anchor, field0.info.plan.anchor)
    r = jf.rollout(field, starts0 * scale + OFFSET, dt=0.02 * scale, steps=3000)
    P = np.asarray(r.positions, np.float64)
    assert bool(np.asarray(r.reached).all())
    n = min(P.shape[1], P0.shape[1])
    assert np.max(np.abs((P[:, :n] - OFFSET) / scale - P0[:, :n])) / _diameter(env0) < 1e-4


def test_origin_survives_save_load_and_public_functions(office, tmp_path):
    env0, field0, starts0, _ = office
    env = moved(env0, OFFSET, 1.0)
    field = jf.build_field(env)
    assert field.info.origin is not None and field0.info.origin is None
    np.testing.assert_allclose(field.goal, env.goal, rtol=0, atol=0)
    pts = starts0[:5] + OFFSET
    v = np.asarray(jf.evaluate(field, pts))
    v0 = np.asarray(jf.evaluate(field0, starts0[:5]))
    np.testing.assert_allclose(v, v0, atol=2e-3)
    path = tmp_path / "far.npz"
    jf.save_field(field, path)
    back = jf.load_field(path)
    np.testing.assert_array_equal(back.info.origin, field.info.origin)
    np.testing.assert_array_equal(np.asarray(jf.evaluate(back, pts)), v)
    chk = jf.check_field(back, starts=pts, dt=0.02, steps=3000)
    assert chk.ok and chk.continuity_defect < 1e-4


def test_float32_points_far_from_the_origin_warn(office):
    env = moved(office[0], OFFSET, 1.0)
    field = jf.build_field(env)
    pts = (office[2][:3] + OFFSET).astype(np.float32)
    with pytest.warns(jf.CoordinatePrecisionWarning, match="float32"):
        jf.evaluate(field, pts)
