"""Ball-box numerically (Theorem 1.7) and vectorised growth-vector maps."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ._flag import DEFAULT_RTOL, growth_vectors
from ._privileged import PrivilegedCoordinates, privileged_coordinates
from ._system import ControlSystem

__all__ = ["BallBox", "reachable_box", "growth_map", "degree_map"]


@dataclass(frozen=True)
class BallBox:
    """Result of [`reachable_box`][].

    Attributes:
        eps: the radii (L1 norms of the controls).
        extent: `(len(eps), n)`: max over the samples of |z_j(endpoint)|.
        exponents: `(n,)`: least-squares slopes of log extent_j against log eps.
        weights: the weights w_j at q (Theorem 1.7 says exponents -> weights).
        coords: the privileged coordinates used.
    """

    eps: np.ndarray
    extent: np.ndarray
    exponents: np.ndarray
    weights: tuple
    coords: PrivilegedCoordinates


def _sample_controls(rng, m, pieces, S, kind):
    if kind == "bang-bang":
        which = rng.integers(0, m, size=(S, pieces))
        sign = rng.choice([-1.0, 1.0], size=(S, pieces))
        u = np.zeros((S, pieces, m))
        np.put_along_axis(u, which[..., None], sign[..., None], axis=2)
        tau = rng.dirichlet(np.ones(pieces), size=S)  # sum = 1 = L1 norm (|u| = 1)
    elif kind == "piecewise":
        u = rng.normal(size=(S, pieces, m))
        tau = np.full((S, pieces), 1.0 / pieces)
        l1 = np.sum(tau * np.abs(u).sum(axis=2), axis=1)
        u = u / l1[:, None, None]
    else:
        raise ValueError(f"kind must be 'bang-bang' or 'piecewise', got {kind!r}")
    return u, tau


def reachable_box(sys: ControlSystem, q, eps=None, samples: int = 4000, pieces: int | None = None,
                  kind: str = "bang-bang", substeps: int = 4, seed: int = 0,
                  coords: PrivilegedCoordinates | None = None) -> BallBox:
    """Sample admissible controls of L1 norm eps (the boundary of the ball-box), integrate
    from q (RK4, jit + vmap, float64), and measure the extent of the endpoints along each
    privileged coordinate; fit the exponents as eps -> 0.

    `kind="bang-bang"`: each of `pieces` intervals drives one input at +-1 (random input,
    sign and Dirichlet-distributed durations); `"piecewise"`: random constant controls on
    equal intervals, rescaled to L1 norm eps. The same samples are used at every eps,
    so the fit sees only the change of scale. `pieces` defaults to 2 * max weight + 2.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    pc = coords or privileged_coordinates(sys, q)
    w = pc.weights
    eps = np.geomspace(0.01, 0.08, 5) if eps is None else np.asarray(eps, dtype=np.float64)
    pieces = pieces or 2 * max(w) + 2
    rng = np.random.default_rng(seed)
    u, tau = _sample_controls(rng, sys.m, pieces, samples, kind)
    with jax.enable_x64(True):
        fields = sys.fields

        def vel(x, uk):
            return sum(uk[i] * fields[i](x) for i in range(len(fields)))

        def one(x0, uu, tt, e):
            def piece(x, ut):
                uk, tk = ut
                h = tk * e / substeps

                def step(x, _):
                    k1 = vel(x, uk)
                    k2 = vel(x + 0.5 * h * k1, uk)
                    k3 = vel(x + 0.5 * h * k2, uk)
                    k4 = vel(x + h * k3, uk)
                    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

                x, _ = jax.lax.scan(step, x, None, length=substeps)
                return x, None

            x, _ = jax.lax.scan(piece, x0, (uu, tt))
            return x

        run = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, None)))
        ext = []
        for e in eps:
            X = run(jnp.asarray(q), jnp.asarray(u), jnp.asarray(tau), float(e))
            Z = np.asarray(pc(X))
            ext.append(np.abs(Z).max(axis=0))
    ext = np.array(ext)
    le = np.log(eps)
    expo = np.array([np.polyfit(le, np.log(np.maximum(ext[:, j], 1e-300)), 1)[0]
                     for j in range(sys.dim)])
    return BallBox(eps=eps, extent=ext, exponents=expo, weights=w, coords=pc)


def growth_map(sys: ControlSystem, Q, max_length: int, rtol: float = DEFAULT_RTOL,
               chunk: int = 2500) -> np.ndarray:
    """`dims (B, max_length)`: the growth vectors at the configurations `Q` `(B, n)`,
    computed in chunks of `chunk` points (one batched Taylor expansion per chunk)."""
    Q = np.atleast_2d(np.asarray(Q, dtype=np.float64))
    out = [growth_vectors(sys, Q[i:i + chunk], max_length, rtol)[0]
           for i in range(0, len(Q), chunk)]
    return np.concatenate(out, axis=0)


def degree_map(sys: ControlSystem, Q, max_length: int, rtol: float = DEFAULT_RTOL,
               chunk: int = 2500) -> np.ndarray:
    """Degree of nonholonomy at each configuration of `Q` (-1 where L^max_length(q) is
    not the whole space)."""
    dims = growth_map(sys, Q, max_length, rtol, chunk)
    full = dims == sys.dim
    return np.where(full.any(axis=1), np.argmax(full, axis=1) + 1, -1)
