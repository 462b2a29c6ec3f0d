"""certify(): every default field certifies; each hand-broken condition is reported
with the right cell, face and condition; strict=True refuses; region vertices are exact."""

import dataclasses

import numpy as np
import pytest
import shapely
import jax.numpy as jnp

import jaxfield as jf
from jaxfield._checks.certify import region_vertices
from maps import ALL_MAPS, sample_free


@pytest.fixture(scope="module")
def rooms():
    env = ALL_MAPS["rooms"]()
    return env, jf.build_field(env)


def _with(field, attractor=None, face_vectors=None, **geom):
    p = field.params
    if attractor is not None:
        p = dataclasses.replace(p, attractor=jnp.asarray(attractor, field.dtype))
    if face_vectors is not None:
        p = dataclasses.replace(p, face_vectors=jnp.asarray(face_vectors, field.dtype))
    g = dataclasses.replace(field.geometry, **{k: jnp.asarray(v) for k, v in geom.items()})
    return dataclasses.replace(field, params=p, geometry=g)


def _found(cert, cell, face, condition):
    return any(v.cell == cell and v.face == face and v.condition == condition for v in cert.violations)


def _intermediate_with_intermediate_successor(field):
    plan = field.info.plan
    for c in np.flatnonzero(plan.exit_face >= 0):
        m = plan.successor[c]
        if m != plan.goal_cell:
            return int(c), int(plan.exit_face[c]), int(m)
    raise AssertionError("no such cell")


@pytest.mark.parametrize("method", ["convex", "triangles", "trapezoids"])
@pytest.mark.parametrize("name", sorted(ALL_MAPS))
def test_default_field_certifies(name, method):
    field = jf.build_field(ALL_MAPS[name](), method=method)
    cert = jf.certify(field)
    assert cert.ok, cert.summary()
    assert cert.min_margin >= 0 and not cert.violations
    assert cert.n_cells_checked == field.n_cells - field.info.plan.n_unreachable
    assert {"plan", "def3-exit", "def3-inward", "def3-bisector", "prop2-exit", "prop2-side",
            "goal-inward", "goal-cone", "goal-zero", "thm1-bisector"} <= set(cert.margins)


def test_attractor_inside_cell_is_reported(rooms):
    _, field = rooms
    c, e, _ = _intermediate_with_intermediate_successor(field)
    att = np.asarray(field.params.attractor).copy()
    att[c] = field.info.complex.centroids[c]
    cert = jf.certify(_with(field, attractor=att))
    assert not cert.ok
    assert _found(cert, c, e, "prop2-exit"), cert.summary()
    assert {v.cell for v in cert.violations} == {c}
    v = next(v for v in cert.violations if v.condition == "prop2-exit")
    assert v.margin < 0 and f"cell {c}" in v.message and "exit face" in v.message


def test_attractor_beyond_side_face_is_reported(rooms):
    _, field = rooms
    c, e, _ = _intermediate_with_intermediate_successor(field)
    cx = field.info.complex
    j = next(j for j in range(cx.face_counts[c]) if j != e)
    att = np.asarray(field.params.attractor).copy()
    att[c] = cx.face_centroid(c, e) + 0.5 * (cx.offsets[c][j] - cx.normals[c][j] @ cx.face_centroid(c, e) + 1.0) * cx.normals[c][j] * 2
    cert = jf.certify(_with(field, attractor=att))
    assert _found(cert, c, j, "prop2-side"), cert.summary()
    assert {v.cell for v in cert.violations} == {c}


def test_outward_face_field_on_boundary_face_is_reported(rooms):
    _, field = rooms
    cx, plan = field.info.complex, field.info.plan
    slot = np.asarray(field.geometry.face_slot)
    c = next(c for c in np.flatnonzero(plan.exit_face >= 0) if np.any(cx.neighbors[c] < 0))
    j = int(np.flatnonzero(cx.neighbors[c] < 0)[0])
    fv = np.asarray(field.params.face_vectors).copy()
    fv[slot[c, j]] = cx.normals[c][j]  # outward
    cert = jf.certify(_with(field, face_vectors=fv))
    assert _found(cert, c, j, "def3-inward"), cert.summary()
    assert {(v.cell, v.face) for v in cert.violations} == {(c, j)}


def test_exit_face_field_pointing_back_is_reported_in_both_cells(rooms):
    _, field = rooms
    c, e, m = _intermediate_with_intermediate_successor(field)
    cx = field.info.complex
    mj = int(cx.neighbor_faces[c][e])
    slot = np.asarray(field.geometry.face_slot)
    fv = np.asarray(field.params.face_vectors).copy()
    fv[slot[c, e]] = -cx.normals[c][e]
    cert = jf.certify(_with(field, face_vectors=fv))
    assert _found(cert, c, e, "def3-exit"), cert.summary()
    assert _found(cert, m, mj, "def3-inward"), cert.summary()


def test_face_field_good_for_one_cell_bad_for_its_neighbour(rooms):
    """Out of the exiting cell (fine there), inward in the entering cell, but across
    the entering cell's bisector with ITS exit face: only the neighbour is violated."""
    _, field = rooms
    cx, plan = field.info.complex, field.info.plan
    slot = np.asarray(field.geometry.face_slot)
    for c in np.flatnonzero(plan.exit_face >= 0):
        e, m = int(plan.exit_face[c]), int(plan.successor[c])
        if m == plan.goal_cell:
            continue
        ne, nem = cx.normals[c][e], cx.normals[m][plan.exit_face[m]]
        w = np.array([-ne[1], ne[0]])
        if abs(w @ nem) > 0.2:
            break
    T = 2 * (1 + ne @ nem) / abs(w @ nem)
    v = ne - np.sign(w @ nem) * T * w
    assert v @ ne > 0 and v @ (nem + ne) < 0
    mj = int(cx.neighbor_faces[c][e])
    fv = np.asarray(field.params.face_vectors).copy()
    fv[slot[c, e]] = v
    cert = jf.certify(_with(field, face_vectors=fv))
    assert not cert.ok
    assert _found(cert, m, mj, "def3-bisector"), cert.summary()
    assert all(v.cell == m for v in cert.violations), cert.summary()
    assert "shared" in cert.violations[0].message


def test_plan_cycle_is_reported(rooms):
    _, field = rooms
    c, e, m = _intermediate_with_intermediate_successor(field)
    ex = np.asarray(field.geometry.exit_face).copy()
    ex[m] = field.info.complex.neighbor_faces[c][e]  # m now exits back into c
    cert = jf.certify(_with(field, exit_face=ex.astype(np.int32)))
    cyc = [v for v in cert.violations if v.condition == "plan"]
    assert cyc and "cycle" in cyc[0].message, cert.summary()
    assert {c, m} <= {v.cell for v in cyc}


def test_unshared_crossed_face_is_reported(rooms):
    _, field = rooms
    c, e, m = _intermediate_with_intermediate_successor(field)
    mj = int(field.info.complex.neighbor_faces[c][e])
    slot = np.asarray(field.geometry.face_slot).copy()
    other = int(slot[c, (e + 1) % field.info.complex.face_counts[c]])
    slot[m, mj] = other
    cert = jf.certify(_with(field, face_slot=slot.astype(np.int32)))
    assert _found(cert, c, e, "shared-face"), cert.summary()


def test_goal_cell_conditions_fire(rooms):
    _, field = rooms
    cx, plan = field.info.complex, field.info.plan
    g = plan.goal_cell
    slot = np.asarray(field.geometry.face_slot)
    fv = np.asarray(field.params.face_vectors).copy()
    fv[slot[g, 0]] = cx.normals[g][0]  # outward
    cert = jf.certify(_with(field, face_vectors=fv))
    assert _found(cert, g, 0, "goal-inward") and _found(cert, g, 0, "goal-cone")
    # inward but sliding along the face, away from the goal at one end of the face
    n = cx.normals[g][1]
    fv = np.asarray(field.params.face_vectors).copy()
    fv[slot[g, 1]] = -0.05 * n + np.array([-n[1], n[0]])
    cert = jf.certify(_with(field, face_vectors=fv))
    assert _found(cert, g, 1, "goal-cone"), cert.summary()
    assert not _found(cert, g, 1, "goal-inward")
    cert = jf.certify(_with(field, goal_radius=jnp.asarray(10.0, field.dtype)))
    assert _found(cert, g, -1, "goal-radius")


def test_zero_face_vector_is_reported(rooms):
    _, field = rooms
    fv = np.asarray(field.params.face_vectors).copy()
    fv[3] = 0
    cert = jf.certify(_with(field, face_vectors=fv))
    assert any(v.condition == "face-vector" for v in cert.violations)


def test_constant_cell_field_conditions_fire():
    """Exact constant cell fields (Definition 2): the family certifies; a direction
    pointing back through the exit face, or out through a side face, is reported."""
    env = ALL_MAPS["u_trap"]()
    field = jf.build_field(env, cell_field="constant")
    kind = np.asarray(field.geometry.cell_kind)
    assert (kind == 2).sum() >= 3
    cert = jf.certify(field)
    assert cert.ok, cert.summary()
    assert {"def2-exit", "def2-side", "def2-transitions"} <= set(cert.margins)
    c = int(np.flatnonzero(kind == 2)[0])
    cx, plan = field.info.complex, field.info.plan
    e = int(plan.exit_face[c])
    att = np.asarray(field.params.attractor).copy()
    att[c] = -np.asarray(cx.normals[c][e])  # straight back across the exit face
    cert = jf.certify(_with(field, attractor=att))
    assert _found(cert, c, e, "def2-exit")
    side = next(j for j in range(len(cx.offsets[c])) if j != e)
    att[c] = np.asarray(cx.normals[c][e]) + 2 * np.asarray(cx.normals[c][side])
    cert = jf.certify(_with(field, attractor=att))
    assert _found(cert, c, side, "def2-side")


def test_strict_refuses_user_parameters(rooms):
    env, field = rooms
    att = np.asarray(field.params.attractor).copy()
    c, _, _ = _intermediate_with_intermediate_successor(field)
    att[c] = field.info.complex.centroids[c]
    with pytest.raises(jf.CertificationError, match="prop2-exit|exit face"):
        jf.build_field(env, cell_field=att, strict=True)
    loose = jf.build_field(env, cell_field=att)  # not strict: built, reported by certify
    assert not jf.certify(loose).ok
    assert jf.certify(jf.build_field(env, strict=True)).ok


def test_region_vertices_are_the_voronoi_regions():
    env = ALL_MAPS["clutter"]()
    cx = jf.decompose(env)
    rng = np.random.default_rng(0)
    for c in rng.choice(cx.n_cells, 10, replace=False):
        n, o, v = cx.normals[c], cx.offsets[c], cx.vertices[c]
        regions = [shapely.Polygon(region_vertices(n, o, v, j)) for j in range(len(o))]
        cell = shapely.Polygon(v)
        assert abs(sum(r.area for r in regions) - cell.area) < 1e-9 * max(cell.area, 1)
        pts = np.asarray(v).mean(0) + (rng.random((200, 2)) - 0.5) * np.ptp(v, axis=0)
        pts = pts[shapely.contains_xy(cell, pts[:, 0], pts[:, 1])]
        nearest = np.argmin(o - pts @ n.T, axis=1)
        for p, j in zip(pts, nearest):
            assert regions[j].distance(shapely.Point(p)) < 1e-9


def test_check_field_samples(rooms):
    env, field = rooms
    chk = jf.check_field(field, n=24, seed=1, steps=3000)
    assert chk.ok and chk.collisions == 0 and chk.success_rate == 1.0
    assert chk.min_clearance > 0 and chk.continuity_defect < 1e-5
    # a field with every attractor moved far away: certify refuses it
    att = np.asarray(field.params.attractor).copy()
    bad = dataclasses.replace(field, params=dataclasses.replace(
        field.params, attractor=jnp.asarray(att + 50.0, field.dtype)))
    assert not jf.certify(bad).ok


def _cell_with_boundary_side(field):
    """The largest intermediate cell with a boundary face other than its exit
    face, and that face (the longest such)."""
    cx, plan = field.info.complex, field.info.plan
    best = None
    for c in np.flatnonzero(plan.exit_face >= 0):
        e = int(plan.exit_face[c])
        sides = [j for j in range(cx.face_counts[c]) if j != e and cx.neighbors[c][j] < 0]
        if sides:
            area = shapely.Polygon(cx.vertices[c]).area
            if best is None or area > best[0]:
                j = max(sides, key=lambda j: np.ptp(cx.face_vertices[c][j], axis=0).max())
                best = (area, int(c), int(j))
    return best[1], best[2]


def test_check_field_rejects_an_attractor_behind_a_wall(rooms):
    """One attractor moved outside Proposition 2's set, 3 beyond a boundary face
    of its cell: the cell field pulls into the wall, the inward face field pushes
    back, and trajectories started in that cell stall before the exit.
    `check_field` reports exactly those starts as not reached (the same starts
    reach the goal on the unbroken field; the others start in cells whose route
    to the goal does not pass through that cell)."""
    env, field = rooms
    cx = field.info.complex
    c, j = _cell_with_boundary_side(field)
    poly = shapely.Polygon(cx.vertices[c]).buffer(-0.05)
    lo, hi = np.asarray(poly.bounds).reshape(2, 2)
    q = lo + (hi - lo) * np.random.default_rng(0).random((2000, 2))
    q = q[shapely.contains_xy(poly, q[:, 0], q[:, 1])][:6]
    # 24 starts and 3000 steps, as in test_check_field_samples: one compiled rollout
    others = sample_free(env, 60, seed=4)
    succ = field.info.plan.successor
    clear = np.ones(cx.n_cells, bool)   # cells whose route to the goal avoids c
    for k in range(cx.n_cells):
        m = k
        while m >= 0 and clear[k]:
            clear[k] = m != c
            m = succ[m]
    others = others[clear[np.asarray(jf.locate(field, others))]][:18]
    starts = np.concatenate([q, others])
    good = jf.check_field(field, starts=starts, steps=3000)
    assert good.ok, str(good)
    att = np.asarray(field.params.attractor).copy()
    att[c] = cx.face_centroid(c, j) + 3.0 * cx.normals[c][j]
    bad = _with(field, attractor=att)
    assert _found(jf.certify(bad), c, j, "prop2-side")
    chk = jf.check_field(bad, starts=starts, steps=3000)
    assert not chk.ok and chk.success_rate < 1, str(chk)
    assert chk.not_reached == tuple(range(len(q))), str(chk)


# ---- each goal-cell and Theorem 1 condition, broken alone ------------------------


def test_goal_zero_is_reported(rooms):
    """`goal_radius = 0`: the goal decay is 0 / 0 at the goal, so the field there is
    NaN, not 0; only "goal-zero" fails (the radius check is a closed one)."""
    _, field = rooms
    g = field.info.plan.goal_cell
    assert jf.certify(field).margins["goal-zero"] > 0
    bad = _with(field, goal_radius=jnp.asarray(0.0, field.dtype))
    v = np.asarray(jf.evaluate(bad, np.asarray(bad.goal)[None], cells=[g]))[0]
    assert not np.all(v == 0)
    cert = jf.certify(bad)
    assert not cert.ok and _found(cert, g, -1, "goal-zero"), cert.summary()
    assert {v.condition for v in cert.violations} == {"goal-zero"}


@pytest.mark.parametrize("where", ["vertex", "other-cell"])
def test_goal_inside_is_reported(rooms, where):
    """The goal moved onto a vertex of the goal cell, or into another cell: the
    goal cell no longer holds it strictly ("goal-inside")."""
    _, field = rooms
    cx, g = field.info.complex, field.info.plan.goal_cell
    goal = cx.vertices[g][0] if where == "vertex" else cx.centroids[(g + 1) % cx.n_cells]
    cert = jf.certify(_with(field, goal=np.asarray(goal)))
    assert not cert.ok
    assert any(v.cell == g and v.condition == "goal-inside" for v in cert.violations), cert.summary()
    v = next(v for v in cert.violations if v.condition == "goal-inside")
    assert v.margin <= 0 and "not strictly inside" in v.message


def test_goal_regions_is_reported(rooms):
    """Face weights of the goal cell set to 1 (the generalised Voronoi regions
    instead of the cones from the goal): only "goal-regions" fails."""
    _, field = rooms
    g = field.info.plan.goal_cell
    w = np.asarray(field.geometry.face_weight).copy()
    assert not np.allclose(w[g][np.asarray(field.geometry.face_mask)[g]], 1.0)
    w[g] = np.where(np.asarray(field.geometry.face_mask)[g], 1.0, 0.0)
    cert = jf.certify(_with(field, face_weight=w))
    assert not cert.ok and _found(cert, g, -1, "goal-regions"), cert.summary()
    assert {v.condition for v in cert.violations} == {"goal-regions"}


def test_thm1_exit_is_reported(rooms):
    """An attractor at its cell's centroid: on the exit face's region of influence
    the cell field points away from the exit face at the face's own vertices."""
    _, field = rooms
    c, e, _ = _intermediate_with_intermediate_successor(field)
    assert jf.certify(field).margins["thm1-exit"] >= 0
    att = np.asarray(field.params.attractor).copy()
    att[c] = field.info.complex.centroids[c]
    cert = jf.certify(_with(field, attractor=att))
    assert not cert.ok and _found(cert, c, e, "thm1-exit"), cert.summary()
    v = next(v for v in cert.violations if v.condition == "thm1-exit")
    assert v.margin < 0 and "points away from the exit face" in v.message


def test_thm1_bisector_is_reported(rooms):
    """An attractor on the exit face's line but beyond a side face j (past the
    exit face's end at the vertex shared with j): the exit condition of Theorem 1
    still holds (p is on the exit line), the bisector condition on j's region
    fails, with Proposition 2's side condition for the same face."""
    _, field = rooms
    c, e, _ = _intermediate_with_intermediate_successor(field)
    cx = field.info.complex
    a, b = np.asarray(cx.face_vertices[c][e], np.float64)
    # the side face through vertex b: the other face of c with b as an end
    j = next(k for k in range(cx.face_counts[c]) if k != e and
             np.min(np.linalg.norm(np.asarray(cx.face_vertices[c][k]) - b, axis=1)) < 1e-9)
    att = np.asarray(field.params.attractor).copy()
    att[c] = b + 0.5 * (b - a)
    cert = jf.certify(_with(field, attractor=att))
    assert not cert.ok
    assert _found(cert, c, j, "thm1-bisector") and _found(cert, c, j, "prop2-side"), cert.summary()
    assert not any(v.condition in ("thm1-exit", "prop2-exit") for v in cert.violations)
    v = next(v for v in cert.violations if v.condition == "thm1-bisector")
    assert v.margin < 0 and "back across the bisector" in v.message
