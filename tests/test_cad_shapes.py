"""The 3-D CAD inputs docs/cad.md lists as "tried by hand", as tests.

Each shape is decomposed in the default suite (fast: ~0.2 s each): the exact
locator agrees with the polynomial signs and the free cells are connected
through their faces. The field of each shape (decompose, build, roll out 16
random free starts, `locate` against the exact locator, `check_field`) costs
~10-40 s of compilation per shape, so those tests are marked slow (a few are
in the CI subset, `CI_SLOW` in conftest.py).

The shapes are this file's own choice of what the docs name (an ellipsoid, a
tilted ellipsoid, a cylinder with a horizontal tilted axis, a paraboloid, tangent
spheres, a sphere touching a box wall, a sphere touching a cylinder, a sphere
crossing a pillar or a tube; `check_field` also on two crossing spheres and on
single cylinders along x, y and z).
"""

import numpy as np
import pytest
import sympy

import jaxfield as jf
from jaxfield import cad as jc
from helpers import collisions_sampled

x, y, z = sympy.symbols("x y z")
R = sympy.Rational
BOX = ((-2, 2), (-2, 2), (-2, 2))
C, S = R(3, 5), R(4, 5)  # cos and sin of the tilt


def sphere(cx, cy, cz, r):
    return (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2 - r**2


# name: (obstacles, goal, free 3-cells)
SHAPES = {
    "ellipsoid": ([(x / R(6, 5)) ** 2 + (y / R(4, 5)) ** 2 + (z / R(3, 5)) ** 2 - 1],
                  (1.5, 1.5, 1.5), 6),
    # rotated about the y axis (x z cross terms)
    "tilted_ellipsoid": ([((C * x + S * z) / R(6, 5)) ** 2 + (y / R(4, 5)) ** 2
                          + ((-S * x + C * z) / R(1, 2)) ** 2 - 1], (1.5, 1.5, 1.5), 10),
    # axis (3/5, 4/5, 0) at height z = 1/5, radius 1/2, through the box walls
    "tilted_horizontal_cylinder": ([x**2 + y**2 + (z - R(1, 5)) ** 2 - ((3 * x + 4 * y) / 5) ** 2
                                    - R(1, 4)], (1.5, -1.5, 1.5), 10),
    # everything below the bowl z = x^2 + y^2 - 3/2 (a graph: degree 1 in z)
    "paraboloid": ([z + R(3, 2) - x**2 - y**2], (0.1, 0.2, 1.5), 1),
    "tangent_spheres": ([sphere(R(-1, 2), 0, 0, R(1, 2)), sphere(R(1, 2), 0, 0, R(1, 2))],
                        (1.5, 1.5, 1.5), 10),
    "sphere_touching_wall": ([sphere(0, 0, -1, 1)], (1.5, 1.5, 1.5), 10),
    "sphere_touching_cylinder": ([x**2 + y**2 - R(1, 4), sphere(R(6, 5), 0, 0, R(7, 10))],
                                 (1.5, 1.5, 1.5), 8),
    "sphere_crossing_pillar": ([x**2 + y**2 - R(4, 25), sphere(R(3, 5), 0, 0, R(3, 5))],
                               (-1.5, 1.5, 1.5), 16),
    "sphere_crossing_tube": ([y**2 + z**2 - R(4, 25), sphere(0, R(1, 2), 0, R(3, 5))],
                             (1.5, 1.5, 1.5), 44),
}

SLOW = pytest.mark.slow


def random_points(n, seed=0):
    return np.random.default_rng(seed).uniform(-2, 2, (n, 3)) * 0.999


def connected(cad):
    seen, todo = {0}, [0]
    while todo:
        c = todo.pop()
        for *_, o in cad.cells[c].neighbors:
            if o not in seen:
                seen.add(o)
                todo.append(o)
    return len(seen) == len(cad.cells)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_shape_decomposes(name):
    obs, _, n_free = SHAPES[name]
    cad = jc.decompose(obs, BOX)
    assert cad.counts["free_3"] == n_free
    assert connected(cad)
    p = random_points(200)
    exact = np.array([cad.locate_exact(q) for q in p])
    np.testing.assert_array_equal(exact >= 0, cad.is_free(p))
    assert (exact >= 0).sum() > 20  # both kinds of points were probed
    assert (exact < 0).sum() > 0 or name == "sphere_touching_wall"


@pytest.mark.parametrize("name", [pytest.param(n, marks=SLOW) for n in sorted(SHAPES)])
def test_shape_field(name):
    """16 random free starts reach the goal; no saved state and no chord (4 points
    each) in an obstacle by the polynomial signs; `locate` equals the exact locator
    on 100 random points; `check_field` passes."""
    obs, goal, _ = SHAPES[name]
    cad = jc.decompose(obs, BOX)
    f = jc.build_field(cad, goal)
    p = random_points(4000)
    starts = p[cad.is_free(p)][:16]
    r = jf.rollout(f, starts, dt=0.02, steps=2000)
    reached = np.asarray(r.reached)
    assert reached.all(), f"starts {np.flatnonzero(~reached)} did not reach the goal: " \
        f"they end at {np.asarray(r.positions)[~reached, -1]}"
    col = collisions_sampled(cad.is_free, r.positions, per_chord=4)
    assert not col, str(col)
    q = p[:100]
    np.testing.assert_array_equal(np.asarray(jf.locate(f, q)), [cad.locate_exact(v) for v in q])
    rep = jc.check_field(f)
    assert rep["ok"], {k: v for k, v in rep.items() if isinstance(v, dict) and not v.get("ok", True)}


@pytest.mark.parametrize("obstacle", [
    pytest.param(y**2 + z**2 - 1, id="along_x", marks=SLOW),
    pytest.param(x**2 + z**2 - 1, id="along_y", marks=SLOW),
    pytest.param(x**2 + y**2 - 1, id="along_z", marks=SLOW),
    pytest.param([sphere(0, 0, 0, 1), sphere(R(7, 10), R(3, 10), R(2, 5), R(4, 5))],
                 id="crossing_spheres", marks=SLOW),
])
def test_check_field_passes(obstacle):
    """`check_field` on single cylinders along x, y, z and on two crossing spheres
    (thin cells next to their intersection circle), also with 64 samples per face."""
    obs = obstacle if isinstance(obstacle, list) else [obstacle]
    cad = jc.decompose(obs, BOX)
    f = jc.build_field(cad, (1.8, 1.8, 1.8))
    for spf in (16, 64):
        rep = jc.check_field(f, samples_per_face=spf)
        assert rep["ok"], rep
        assert rep["inward"]["samples"] > 0
