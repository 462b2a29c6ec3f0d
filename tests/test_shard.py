"""Scale-out: sharded and single-device results are identical (2 forced CPU devices).

`XLA_FLAGS=--xla_force_host_platform_device_count=2` must be set before JAX
initialises, so the comparison runs in a fresh interpreter (`sys.executable`).
The in-process tests check the single-device mesh path and the helpers.
"""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import jax
import pytest

import jaxfield as jf
from helpers import subprocess_env
from maps import maze, sample_free

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    """
    import json, sys
    sys.path[:0] = [{root!r}, {tests!r}]
    import numpy as np, jax, jax.numpy as jnp
    import jaxfield as jf
    from maps import maze, sample_free

    assert len(jax.devices()) == 2, jax.devices()
    env = maze(0)
    field = jf.build_field(env)
    pts = sample_free(env, 301, 1)          # odd: the sharded path pads
    pts[7] = [-5.0, -5.0]                   # outside the free space
    pts[8] = np.nan
    mesh = jf.make_mesh()
    same = lambda a, b: bool(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True))
    out = {{}}
    c1 = jf.locate(field, pts)
    out["locate"] = same(c1, jf.locate(field, pts, mesh=mesh))
    out["evaluate"] = same(jf.evaluate(field, pts), jf.evaluate(field, pts, mesh=mesh))
    out["evaluate_cells"] = same(jf.evaluate(field, pts, cells=c1),
                                 jf.evaluate(field, pts, cells=c1, mesh=mesh))
    # points already split over the devices: their mesh is used, output stays split
    sp, n = jf.shard_points(jnp.asarray(pts[:300], field.dtype), mesh)
    v = jf.evaluate(field, sp)
    out["auto_split"] = len(v.sharding.device_set) == 2 and not v.sharding.is_fully_replicated
    out["auto_same"] = same(v, jf.evaluate(field, pts[:300]))
    starts = pts[:41]
    kw = dict(dt=0.02, steps=600, save_every=20)
    r1 = jf.rollout(field, starts, **kw)
    r2 = jf.rollout(field, starts, mesh=mesh, **kw)
    out["rollout"] = all(same(a, b) for a, b in zip(jax.tree.leaves(r1), jax.tree.leaves(r2)))
    print(json.dumps(out))
    """
)


def test_sharded_equals_unsharded_on_two_forced_cpu_devices():
    env = subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    code = SCRIPT.format(root=str(ROOT), tests=str(ROOT / "tests"))
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert all(out.values()), out


CAD_SCRIPT = textwrap.dedent(
    """
    import json, sys
    sys.path[:0] = [{root!r}]
    import numpy as np, jax, sympy
    import jaxfield as jf
    import jaxfield.cad as jc

    assert len(jax.devices()) == 2, jax.devices()
    x, y, z = sympy.symbols("x y z")
    def same(a, b):  # same NaN pattern, equal to float32 rounding (XLA may fuse the
        a, b = np.asarray(a), np.asarray(b)  # per-device batch differently)
        if not np.issubdtype(a.dtype, np.floating):
            return bool(np.array_equal(a, b))
        if not np.array_equal(np.isnan(a), np.isnan(b)):
            return False
        ok = ~np.isnan(a)
        out["max_diff"] = max(out.get("max_diff", 0.0), float(np.max(np.abs(a[ok] - b[ok]), initial=0)))
        return bool(np.allclose(a[ok], b[ok], rtol=0, atol=2e-6))
    mesh = jf.make_mesh()
    out = {{}}
    cases = {{
        "2d": lambda: (jc.decompose([x**2 + y**2 - 1], ((-3, 3), (-3, 3))), (0.3, -2.4)),
        "3d": lambda: (jc.decompose([x**2 + y**2 + z**2 - 1], ((-3, 3), (-3, 3), (-3, 3))),
                       (0.1, 0.05, -1.6)),
    }}
    for name in {names!r}:
        cad, goal = cases[name]()
        field = jc.build_field(cad, goal)
        d = len(goal)
        pts = np.random.default_rng(1).uniform(-2.9, 2.9, (301, d))   # odd: the sharded path pads
        pts = pts[np.linalg.norm(pts, axis=1) > 1.05]
        pts[3] = np.nan
        c1 = jf.locate(field, pts)
        out[name + "_locate"] = same(c1, jf.locate(field, pts, mesh=mesh))
        out[name + "_evaluate"] = same(jf.evaluate(field, pts), jf.evaluate(field, pts, mesh=mesh))
        out[name + "_evaluate_cells"] = same(jf.evaluate(field, pts, cells=c1),
                                             jf.evaluate(field, pts, cells=c1, mesh=mesh))
        kw = dict(dt=0.05, steps=400, save_every=20)
        r1 = jf.rollout(field, pts[4:25], **kw)
        r2 = jf.rollout(field, pts[4:25], mesh=mesh, **kw)
        out[name + "_rollout"] = all(same(a, b) for a, b in zip(jax.tree.leaves(r1), jax.tree.leaves(r2)))
        out[name + "_reached"] = bool(np.asarray(r1.reached).all())
    print(json.dumps(out))
    """
)


# each case compiles its own locate, evaluate and rollout programs twice (one and
# two devices): 2-D ~25 s, 3-D ~60 s, so both are slow (and in CI's slow run,
# conftest.CI_SLOW); the fast suite splits polygonal fields over two devices above
@pytest.mark.slow
@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_cad_fields_sharded_equals_unsharded_on_two_forced_cpu_devices(dim):
    pytest.importorskip("sympy")
    env = subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    code = CAD_SCRIPT.format(root=str(ROOT), names=[dim])
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    diff = out.pop("max_diff")
    assert all(out.values()) and diff <= 2e-6, (out, diff)


@pytest.fixture(scope="module")
def maze_field():
    env = maze(0)
    return env, jf.build_field(env)


def test_single_device_mesh_path_matches(maze_field):
    env, field = maze_field
    pts = sample_free(env, 57, 3)
    mesh = jf.make_mesh(jax.devices()[:1])
    np.testing.assert_array_equal(np.asarray(jf.locate(field, pts, mesh=mesh)),
                                  np.asarray(jf.locate(field, pts)))
    np.testing.assert_array_equal(np.asarray(jf.evaluate(field, pts, mesh=mesh)),
                                  np.asarray(jf.evaluate(field, pts)))


def test_shard_points_pads_and_replicate(maze_field):
    _, field = maze_field
    mesh = jf.make_mesh()
    x, n = jf.shard_points(np.zeros((5, 2), np.float32), mesh)
    assert n == 5 and x.shape[0] % mesh.size == 0
    f2 = jf.replicate(field, mesh)
    assert f2.geometry.normals.sharding.is_fully_replicated
    # leading shape kept on the mesh path
    pts = np.full((2, 3, 2), 0.5)
    assert jf.locate(field, pts, mesh=mesh).shape == (2, 3)
    assert jf.evaluate(field, pts, mesh=mesh).shape == (2, 3, 2)
