"""The field families of section IV-D: every face x cell combination certifies and
reaches the goal without collision (a fast subset by default; 500 starts on every
map and decomposition in the slow test)."""

import itertools

import numpy as np
import pytest

import jaxfield as jf
from helpers import collisions
from maps import ALL_MAPS, sample_free

COMBOS = list(itertools.product(jf.FACE_FIELDS, jf.CELL_FIELDS))


@pytest.mark.parametrize("name", sorted(ALL_MAPS))
def test_every_combination_certifies(name):
    env = ALL_MAPS[name]()
    for ff, cf in COMBOS:
        cert = jf.certify(jf.build_field(env, face_field=ff, cell_field=cf))
        assert cert.ok and cert.margins["def3-inward"] > 0 and cert.margins["def3-bisector"] > 0


def _run(env, field, starts, steps=4000):
    r = jf.rollout(field, starts, dt=0.02, steps=steps)
    p = np.asarray(r.positions)
    assert np.all(np.isfinite(p))
    c = collisions(env.free, p)  # saved states and the chords between them
    assert not c, str(c)
    assert np.asarray(r.reached).all(), f"{(~np.asarray(r.reached)).sum()} starts did not arrive"
    return p


def test_every_combination_reaches_goal_fast():
    env = ALL_MAPS["u_trap"]()
    starts = sample_free(env, 16, seed=7)
    for ff, cf in COMBOS:
        _run(env, jf.build_field(env, face_field=ff, cell_field=cf), starts, steps=3000)
    env = ALL_MAPS["rooms"]()
    starts = sample_free(env, 16, seed=7)
    for ff, cf in zip(jf.FACE_FIELDS, jf.CELL_FIELDS):  # a diagonal of the matrix
        _run(env, jf.build_field(env, face_field=ff, cell_field=cf), starts)


def test_families_differ_and_keep_their_character():
    env = ALL_MAPS["rooms"]()
    normal = jf.build_field(env, face_field="normal")
    fv0 = np.asarray(normal.params.face_vectors)
    geom = normal.geometry
    S = int(np.asarray(geom.face_slot)[np.asarray(geom.face_mask)].max()) + 1  # real slots
    assert np.all(fv0[S:] == 0)  # rows past the real slots are bucket padding
    for ff in ("toward-exit", "away-from-exit", "centroid", "geodesic"):
        fv = np.asarray(jf.build_field(env, face_field=ff).params.face_vectors)
        assert fv.shape == fv0.shape and np.abs(fv - fv0).max() > 0.1, ff
        assert np.allclose(np.linalg.norm(fv[:S], axis=1), 1, atol=1e-5)
    # toward-exit gives shorter paths than away-from-exit (the paper's observation)
    starts = sample_free(env, 24, seed=3)
    L = {}
    for ff in ("toward-exit", "away-from-exit"):
        p = _run(env, jf.build_field(env, face_field=ff), starts)
        L[ff] = np.linalg.norm(np.diff(p, axis=1), axis=-1).sum(1).mean()
    assert L["toward-exit"] < L["away-from-exit"]
    # beyond-exit attractors lie strictly beyond the exit face; exit-point ones on it
    cert = jf.certify(jf.build_field(env, cell_field="beyond-exit"))
    assert cert.margins["prop2-exit"] > 0
    cert = jf.certify(jf.build_field(env, cell_field="exit-point", field_options=dict(exit_point=0.0)))
    assert cert.ok and abs(cert.margins["prop2-exit"]) == 0


def test_margin_option_and_bad_names():
    env = ALL_MAPS["u_trap"]()
    f = jf.build_field(env, face_field="toward-exit", field_options=dict(margin=0.5))
    cert = jf.certify(f)
    assert cert.ok and cert.margins["def3-inward"] >= 0.5 - 1e-5  # normal's inward margin is 1
    with pytest.raises(ValueError, match="face_field"):
        jf.build_field(env, face_field="sideways")
    with pytest.raises(ValueError, match="cell_field"):
        jf.build_field(env, cell_field="middle")
    with pytest.raises(ValueError, match="field_options"):
        jf.build_field(env, field_options=dict(bogus=1))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["convex", "triangles", "trapezoids"])
@pytest.mark.parametrize("name", sorted(ALL_MAPS))
def test_every_combination_500_starts(name, method):
    """Every face x cell family with strict=True (certified at build time), 500
    starts: all arrive, no saved state and no chord leaves the free space. Every
    combination is rolled out before the assertion, so a failure lists them all."""
    env = ALL_MAPS[name]()
    starts = sample_free(env, 500, seed=11)
    bad = []
    for ff, cf in COMBOS:
        field = jf.build_field(env, method=method, face_field=ff, cell_field=cf, strict=True)
        r = jf.rollout(field, starts, dt=0.02, steps=6000)
        c = collisions(env.free, r.positions)
        missed = int((~np.asarray(r.reached)).sum())
        if c or missed or not np.isfinite(np.asarray(r.positions)).all():
            bad.append(f"{ff} x {cf}: {missed} not reached, {c}")
    assert not bad, "\n".join(bad)
