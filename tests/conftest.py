"""Shared pytest setup: one tolerance helper, CPU only, compile caches per module."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402
import jax.numpy as jnp  # noqa: E402


def tol_for(dtype) -> float:
    """The one tolerance helper: a comparison tolerance for arrays of `dtype`."""
    return 1e-10 if jnp.dtype(dtype) == jnp.float64 else 2e-4


def assert_close(a, b, dtype=None, scale=1.0):
    a, b = np.asarray(a), np.asarray(b)
    t = tol_for(dtype if dtype is not None else a.dtype) * scale
    np.testing.assert_allclose(a, b, atol=t, rtol=t)
