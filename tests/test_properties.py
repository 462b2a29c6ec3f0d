"""Property tests (hypothesis) over random environments and all decompositions."""

import numpy as np
import shapely
from hypothesis import HealthCheck, given, settings, strategies as st

import jaxfield as jf
from helpers import collisions, shared


@st.composite
def environments(draw):
    """A box minus a few random axis-aligned and rotated obstacles, goal in free space."""
    n = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    box = shapely.box(0, 0, 10, 10)
    obs = []
    for _ in range(n):
        c = rng.uniform(1, 9, 2)
        w, h = rng.uniform(0.3, 2.0, 2)
        o = shapely.box(c[0] - w, c[1] - h, c[0] + w, c[1] + h)
        o = shapely.affinity.rotate(o, rng.uniform(0, 90))
        obs.append(o)
    free = box.difference(shapely.union_all(obs))
    if free.geom_type == "MultiPolygon":
        free = max(free.geoms, key=lambda g: g.area)
    # a goal well inside the free space, off any vertex coordinate
    for _ in range(1000):
        g = rng.uniform(0.5, 9.5, 2)
        if free.contains(shapely.Point(g)) and free.boundary.distance(shapely.Point(g)) > 0.2:
            break
    method = draw(st.sampled_from(["convex", "triangles", "trapezoids"]))
    return jf.Environment(free=free, goal=tuple(g)), method, seed


def crossing_faces(field):
    plan = field.info.plan
    return [(c, int(plan.exit_face[c]), int(plan.successor[c])) for c in np.flatnonzero(plan.exit_face >= 0)]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(environments())
def test_field_properties_on_random_maps(case):
    import jax

    with jax.enable_x64(True):  # eps-close comparisons across faces of thin cells
        _check_field_properties(*case)


class _Queries:
    """Points to evaluate, gathered so that each map costs two `evaluate` calls (one
    located, one with known cells), not one per checked point: each call shape is a
    compilation per map, and one call per point compiled ~8 programs per map."""

    def __init__(self):
        self.pts, self.cells, self.n = {True: [], False: []}, [], {True: 0, False: 0}

    def add(self, x, cell=None):
        """Queue points `x (k, 2)` (in `cell` if given); returns their rows' slice."""
        known, x = cell is not None, np.atleast_2d(x)
        self.pts[known].append(x)
        if known:
            self.cells.append(np.full(len(x), cell))
        lo = self.n[known]
        self.n[known] += len(x)
        return known, slice(lo, lo + len(x))

    def run(self, field):
        """Evaluate everything queued; returns `get(query) -> its rows`."""
        out = {}
        for known, lst in self.pts.items():
            if lst:
                kw = dict(cells=np.concatenate(self.cells)) if known else {}
                out[known] = np.asarray(jf.evaluate(field, np.concatenate(lst), **kw))
        return lambda q: out[q[0]][q[1]]


def _check_field_properties(env, method, seed):
    field = jf.build_field(env, method=method)
    cx = field.info.complex
    rng = np.random.default_rng(seed)
    Q = _Queries()
    # unit length away from the goal, NaN nowhere in free space
    pts = []
    for v in cx.vertices:
        w = rng.dirichlet(np.ones(len(v)), size=3)
        pts.append(w @ v)
    pts = np.concatenate(pts)
    q_unit = Q.add(pts)
    # continuity across every face the plan crosses, and the face field on it
    fv = np.asarray(field.params.face_vectors)
    q_faces = []
    for c, j, m in crossing_faces(field):
        a, b = cx.face_vertices[c][j]
        n = cx.normals[c][j]
        x = a + rng.uniform(0.2, 0.8) * (b - a)
        eps = 1e-9
        want = fv[int(field.geometry.face_slot[c, j])]
        q_faces.append((Q.add(np.stack([x - eps * n, x + eps * n])), Q.add(x, m), want))
    # on a generalised Voronoi bisector inside a cell, the field is the cell field:
    # near each vertex, the inward angle bisector of its two faces
    att = np.asarray(field.params.attractor)
    q_bis = []
    for c in range(cx.n_cells):
        if c == field.info.plan.goal_cell:
            continue
        v, nrm, off = cx.vertices[c], cx.normals[c], cx.offsets[c]
        edge = np.linalg.norm(np.roll(v, -1, 0) - v, axis=1).min()
        for j in range(len(v)):
            d = -(nrm[j - 1] + nrm[j])
            x = v[j] + 1e-2 * edge * d / np.linalg.norm(d)
            rho = off - nrm @ x
            others = np.delete(rho, [j - 1 if j else len(v) - 1, j])
            if others.size and others.min() <= rho[j] * (1 + 1e-9):
                continue  # another face is as near: not on this bisector's GVD face
            q_bis.append((Q.add(x, c), (att[c] - x) / np.linalg.norm(att[c] - x)))
    assert q_bis
    # smooth along straight segments crossing faces: one-sided differences agree
    q_smooth = []
    for c, j, m in crossing_faces(field)[:10]:
        a, b = cx.face_vertices[c][j]
        x0 = a + rng.uniform(0.3, 0.7) * (b - a)
        # the step must be small against the local scale of both cells (slivers of
        # a vertical decomposition can be far thinner than the map)
        local = [np.delete(cx.offsets[k] - cx.normals[k] @ x0, f).min()
                 for k, f in ((c, j), (m, int(cx.neighbor_faces[c][j])))]
        if m == field.info.plan.goal_cell:
            # the goal cell's face distances are weighted by 1 / (the goal's distance
            # to the face): its blend turns within (nearest other weighted distance) /
            # (the entry face's weight) of the entry face, which a goal near that face
            # makes far thinner than the cell (a goal 0.008 from it: 4e-3 at 2.2 away)
            f = int(cx.neighbor_faces[c][j])
            w = np.asarray(field.geometry.face_weight[m])[:len(cx.offsets[m])]
            rho = w * (cx.offsets[m] - cx.normals[m] @ x0)
            local.append(np.delete(rho, f).min() / w[f])
        h = 1e-4 * min(min(local), np.linalg.norm(b - a))
        u = cx.normals[c][j] + 0.3 * rng.normal(size=2)
        u /= np.linalg.norm(u)
        xs = np.stack([x0 - 2 * h * u, x0 - h * u, x0 + h * u, x0 + 2 * h * u])
        q_smooth.append((Q.add(xs), h))
    # the field points into the free space on its boundary
    q_wall = []
    for c in range(cx.n_cells):
        for j in np.flatnonzero(cx.neighbors[c] < 0):
            a, b = cx.face_vertices[c][j]
            q_wall.append((Q.add(0.5 * (a + b), c), cx.normals[c][j]))

    get = Q.run(shared(field))
    vals = get(q_unit)
    assert np.all(np.isfinite(vals))
    far = np.linalg.norm(pts - env.goal, axis=1) > float(field.geometry.goal_radius) * 1.01
    np.testing.assert_allclose(np.linalg.norm(vals[far], axis=1), 1.0, atol=1e-12)
    for q_both, q_on, want in q_faces:
        both = get(q_both)
        np.testing.assert_allclose(both[0], both[1], atol=1e-6)
        np.testing.assert_allclose(get(q_on)[0], want / np.linalg.norm(want), atol=1e-12)
    for q, want in q_bis:
        np.testing.assert_allclose(get(q)[0], want, atol=1e-9)
    for q, h in q_smooth:
        vs = get(q)
        left, right = (vs[1] - vs[0]) / h, (vs[3] - vs[2]) / h
        assert np.abs(left - right).max() <= 1e-2 * (1 + np.abs(left).max())
    for q, nrm in q_wall:
        assert get(q)[0] @ nrm < 0


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(environments())
def test_random_maps_converge(case):
    env, method, seed = case
    field = jf.build_field(env, method=method)
    rng = np.random.default_rng(seed)
    starts = []
    while len(starts) < 40:
        p = rng.uniform(0, 10, 2)
        if env.free.contains(shapely.Point(p)) and env.free.boundary.distance(shapely.Point(p)) > 1e-2:
            starts.append(p)
    r = jf.rollout(shared(field), np.array(starts), dt=0.02, steps=4000)
    assert np.asarray(r.reached).all()
    c = collisions(env.free, r.positions)  # saved states and the chords between them
    assert not c, str(c)
