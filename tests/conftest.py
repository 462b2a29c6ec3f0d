"""Shared pytest setup: one tolerance helper, CPU only, compile caches per module,
JAX's persistent compilation cache for the suite (opt-in, `JAXFIELD_TEST_CACHE=1`),
and the slow tests CI runs (`CI_SLOW`, marked `ci_slow`)."""

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402


def tol_for(dtype) -> float:
    """The one tolerance helper: a comparison tolerance for arrays of `dtype`."""
    return 1e-10 if jnp.dtype(dtype) == jnp.float64 else 2e-4


def assert_close(a, b, dtype=None, scale=1.0):
    a, b = np.asarray(a), np.asarray(b)
    t = tol_for(dtype if dtype is not None else a.dtype) * scale
    np.testing.assert_allclose(a, b, atol=t, rtol=t)


# The slow tests CI runs after the fast suite (`pytest -m ci_slow`): one or two
# cases per property that only a slow test guards, so that every such property is
# checked within ~15 minutes on 2 cores. The other slow cases are larger variants
# of these (more maps, methods, shapes or starts). A listed id that a collected
# file does not have is an error, so the list cannot silently go stale.
CI_SLOW = {
    # non-convex decompositions, 500 starts, every map's hardest method
    "test_pipeline.py::test_every_map_every_method_500[maze-trapezoids]",
    "test_pipeline.py::test_every_map_every_method_500[rooms-triangles]",
    # the only strict=True sweep, and the non-default families on triangles and
    # trapezoids (clutter-trapezoids: the case whose exit-point / beyond-exit
    # chords cut corners)
    "test_families.py::test_every_combination_500_starts[clutter-trapezoids]",
    "test_families.py::test_every_combination_500_starts[u_trap-triangles]",
    # wheeled robots: the misaligned disc's margin, the car-like tracker's bounds,
    # feedback against open-loop replay, chained-form round trips with trailers
    "test_wheeled.py::test_misaligned_disc_stays_within_the_margin",
    "test_wheeled.py::test_car_like_tracking_respects_its_bounds",
    "test_wheeled.py::test_feedback_recovers_where_replay_does_not",
    "test_wheeled.py::test_chained_round_trip_trailers_slow[3]",
    # gradients through the CAD fields (2-D grad, 3-D jacfwd) and CAD rollout options
    "test_cad.py::test_gradients_finite",
    "test_cad.py::test_rollout_options",
    "test_cad.py::test_plot",
    "test_cad3.py::test_jit_grad_finite",
    # 3-D CAD shapes: cross terms, a tangency, a sphere through a tube; check_field
    # on thin cells
    "test_cad_shapes.py::test_shape_field[tilted_ellipsoid]",
    "test_cad_shapes.py::test_shape_field[tangent_spheres]",
    "test_cad_shapes.py::test_shape_field[sphere_crossing_tube]",
    "test_cad_shapes.py::test_check_field_passes[crossing_spheres]",
    # 3-D arrangements
    "test_nd.py::test_arrangement_3d_tetrahedron",
    # CAD fields on two forced CPU devices, 2-D and 3-D (the fast suite runs the
    # polygonal fields on two devices)
    "test_shard.py::test_cad_fields_sharded_equals_unsharded_on_two_forced_cpu_devices[2d]",
    "test_shard.py::test_cad_fields_sharded_equals_unsharded_on_two_forced_cpu_devices[3d]",
    # the reverse-differentiable fixed-length rollout, and its vjp in float64 against
    # numerical derivatives (jax.test_util.check_grads)
    "test_tune.py::test_check_grads_rollout_loss_float64",
    "test_scale.py::test_fixed_length_rollout_is_reverse_differentiable",
    # local repair / rebuild of a trapezoidal field
    "test_dynamic.py::test_add_and_remove_obstacle[trapezoids]",
    # Jean's strata against exact brackets (the slow half)
    "test_nonholonomic.py::test_trailers_strata_against_exact_brackets[generic-on-pi_2]",
    "test_nonholonomic.py::test_trailers_strata_against_exact_brackets[wrong-sign-rule3]",
    "test_nonholonomic.py::test_trailers_strata_against_exact_brackets[pi_2,-pi_2]",
    "test_nonholonomic.py::test_trailers_strata_against_exact_brackets[all-perpendicular]",
}


def pytest_configure(config):
    """JAX's persistent compilation cache for the suite, opt-in: with
    `JAXFIELD_TEST_CACHE=1` the compiled programs go to `.pytest_cache/jaxfield-xla`
    of the checkout (shared by the xdist workers and the shard tests' subprocesses;
    `pytest --cache-clear` empties it). A second run then loads them: the suite
    took 3 min 26 s warm against 9 min 28 s cold on 2 cores. Off by default because
    one warm run of the suite lost a worker to a segfault inside JAX's cache write
    (`executable.serialize()` in `compilation_cache.put_executable_and_time`, jax
    0.10.2, CPU), not reproduced since; CI and a first run compile everything.
    Set through `jax.config`, not the environment, so the processes that tests
    start (the CLI cache tests, jaxfield.distributed) keep their own settings."""
    from jaxfield._cache import enable_compilation_cache, truthy

    if not truthy(os.environ.get("JAXFIELD_TEST_CACHE")):
        return

    root = Path(str(config.rootpath))
    enable_compilation_cache(root / ".pytest_cache" / "jaxfield-xla")


def pytest_collection_modifyitems(config, items):
    files = {item.path.name for item in items}
    found = set()
    for item in items:
        key = f"{item.path.name}::{item.name}"
        if key in CI_SLOW:
            item.add_marker(pytest.mark.ci_slow)
            found.add(key)
    if any("::" in str(a) for a in config.args):
        return   # single tests picked by id: the rest of their files is not collected
    stale = {k for k in CI_SLOW - found if k.split("::")[0] in files}
    if stale:
        raise pytest.UsageError(f"CI_SLOW lists tests that do not exist: {sorted(stale)}")
