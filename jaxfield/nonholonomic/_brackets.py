"""Lie brackets: as JAX functions, and at points through truncated Taylor arithmetic.

Sign convention of the text: `[X, Y] = DY . X - DX . Y`, i.e. `[X, Y] f = X(Y f) - Y(X f)`.

Two engines evaluate brackets at points:

* `method="jvp"`: the brackets are JAX functions built by nesting `jax.jvp`
  ([`bracket`][]), jitted and `vmap`-ed over points. Simple and exact, but the cost of
  a bracket of length k grows roughly like 3^k (each level evaluates both operands and
  both directional derivatives), and so does the compile time: practical to length ~5.
* `method="taylor"` (default): the base fields are expanded once at each point to
  total degree `L - 1` by [`taylor_expand`][jaxfield.nonholonomic._taylor.taylor_expand]
  (exact Taylor arithmetic over the field's jaxpr, in the variables the fields depend
  on), and every bracket is computed exactly in the truncated polynomial algebra: a
  bracket of length l is kept to degree `L - l`, which is all that brackets of total
  length <= L can need. Sub-brackets are shared through the Hall (Lyndon) basis. Cost
  is polynomial in L; lengths 8 (car with 3 trailers) and 13 (4 trailers) take about a
  second or less.
"""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ._system import ControlSystem
from ._taylor import ring, taylor_expand

__all__ = [
    "bracket",
    "iterated_bracket",
    "lyndon_words",
    "hall_basis",
    "left_normed",
    "right_normed",
    "tree_length",
    "tree_str",
    "bracket_values",
    "active_variables",
]


# ------------------------------------------------------------------------------------
# brackets as functions
# ------------------------------------------------------------------------------------


def bracket(X, Y):
    """The vector field `[X, Y] = DY . X - DX . Y` (a JAX function of one point)."""

    def Z(q):
        _, dY = jax.jvp(Y, (q,), (X(q),))
        _, dX = jax.jvp(X, (q,), (Y(q),))
        return dY - dX

    return Z


def iterated_bracket(fields, word):
    """Left-normed bracket `[X_{i1}, X_{i2}, ..., X_{ik}] = [[...[X_{i1}, X_{i2}], ...], X_{ik}]`
    (the notation of Theorem 2.5) as a JAX function. `fields` is a sequence of vector
    fields or a [`ControlSystem`][]; `word` is the list of indices (0-based)."""
    if isinstance(fields, ControlSystem):
        fields = fields.fields
    word = list(word)
    if not word:
        raise ValueError("empty word")
    Z = fields[word[0]]
    for i in word[1:]:
        Z = bracket(Z, fields[i])
    return Z


# ------------------------------------------------------------------------------------
# bracket trees: an int i is the generator X_i, a pair (A, B) is [A, B]
# ------------------------------------------------------------------------------------


def tree_length(t) -> int:
    return 1 if isinstance(t, int) else tree_length(t[0]) + tree_length(t[1])


def tree_str(t, names=None) -> str:
    if isinstance(t, int):
        return names[t] if names else f"X{t + 1}"
    return f"[{tree_str(t[0], names)}, {tree_str(t[1], names)}]"


def left_normed(word):
    """Tree of `[[...[X_{w1}, X_{w2}], ...], X_{wk}]`."""
    t = int(word[0])
    for i in word[1:]:
        t = (t, int(i))
    return t


def right_normed(word):
    """Tree of `[X_{w1}, [X_{w2}, [..., X_{wk}]]]` (the form (15) of Theorem 1.5)."""
    t = int(word[-1])
    for i in reversed(word[:-1]):
        t = (int(i), t)
    return t


@lru_cache(maxsize=64)
def lyndon_words(m: int, L: int) -> tuple:
    """All Lyndon words over {0..m-1} of length <= L, by length then lexicographically
    (Duval's algorithm)."""
    words = []
    w = [-1]
    while w:
        w[-1] += 1
        words.append(tuple(w))
        k = len(w)
        while len(w) < L:
            w.append(w[len(w) - k])
        while w and w[-1] == m - 1:
            w.pop()
    return tuple(sorted(words, key=lambda x: (len(x), x)))


def _standard_bracketing(w, lyn):
    if len(w) == 1:
        return w[0]
    # w = u v with v the longest proper suffix that is a Lyndon word
    for i in range(1, len(w)):
        if w[i:] in lyn:
            return (_standard_bracketing(w[:i], lyn), _standard_bracketing(w[i:], lyn))
    raise AssertionError(w)  # pragma: no cover


@lru_cache(maxsize=64)
def hall_basis(m: int, L: int) -> tuple:
    """The Lyndon basis (a Hall basis) of the free Lie algebra on m generators, up to
    length L, as bracket trees sorted by length. Every bracket of length k of the
    generators is a real linear combination of the basis elements of length k, so
    their values at q span L^k(q) (the flag of §1.6)."""
    words = lyndon_words(m, L)
    lyn = set(words)
    return tuple(_standard_bracketing(w, lyn) for w in words)


# ------------------------------------------------------------------------------------
# evaluation at points
# ------------------------------------------------------------------------------------


def active_variables(sys: ControlSystem, q=None, seed: int = 0) -> np.ndarray:
    """Indices of the coordinates the fields depend on (non-zero Jacobian column at
    three random points). Brackets of fields that ignore a coordinate ignore it too,
    so the Taylor engine expands in these variables only."""
    rng = np.random.default_rng(seed)
    n = sys.dim
    pts = rng.normal(size=(3, n)) * 1.3 + 0.1
    if q is not None:
        pts = np.concatenate([pts, np.atleast_2d(np.asarray(q, np.float64))[:1]])
    used = np.zeros(n, bool)
    for f in sys.fields:
        # degree-1 Taylor coefficients = the Jacobian (exact zeros where f ignores q_j)
        J = taylor_expand(f, pts, np.arange(n), 1).c[..., 1:]
        used |= np.any(J != 0.0, axis=(0, 1))
    return np.flatnonzero(used)


class TaylorBrackets:
    """Brackets of the fields of `sys` as truncated polynomials about points `q` (B, n).

    `poly(tree)` returns coefficients `(B, n, M)` valid to degree `L - length(tree)`.
    Host side (numpy float64); not jitted.
    """

    def __init__(self, sys: ControlSystem, q, L: int, active=None):
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        self.sys, self.q, self.L = sys, q, int(L)
        self.active = active_variables(sys) if active is None else np.asarray(active)
        self.m = len(self.active)
        self.K = max(self.L - 1, 0)
        self.R = ring(max(self.m, 1), self.K)
        self._memo = {}
        for i, f in enumerate(sys.fields):
            if self.m == 0:
                c = np.zeros((q.shape[0], sys.dim, 1))
                with jax.enable_x64(True):
                    c[..., 0] = np.asarray(jax.vmap(f)(jnp.asarray(q)))
                self._memo[i] = c
            else:
                self._memo[i] = taylor_expand(f, q, self.active, self.K).c

    def precision(self, tree) -> int:
        return self.L - tree_length(tree)

    def poly(self, tree):
        if tree in self._memo:
            return self._memo[tree]
        A = self.poly(tree[0])
        B = self.poly(tree[1])
        K = self.precision(tree)
        out = self._bracket(A, B, K)
        self._memo[tree] = out
        return out

    def _bracket(self, X, Y, K):
        """[X, Y]_i = sum_j X_j d_j Y_i - Y_j d_j X_i, to degree K >= 0."""
        R, act = self.R, self.active
        M = R.size(K)
        if self.m == 0:
            return np.zeros(X.shape[:-1] + (1,))
        A, Bi, starts, npairs = R.mul_table()
        P = npairs[K]
        a, b = A[:P], Bi[:P]
        # derivative tables (degree K from degree K + 1) and the active components
        dY = np.stack([R.deriv(Y, j, K) for j in range(self.m)], axis=1)  # (B, m, n, M)
        dX = np.stack([R.deriv(X, j, K) for j in range(self.m)], axis=1)
        Xa = X[:, act, :M]  # (B, m, M)
        Ya = Y[:, act, :M]
        prods = np.einsum("bjp,bjip->bip", Xa[:, :, a], dY[:, :, :, b], optimize=True)
        prods -= np.einsum("bjp,bjip->bip", Ya[:, :, a], dX[:, :, :, b], optimize=True)
        return np.add.reduceat(prods, starts[:M], axis=-1)

    def value(self, tree) -> np.ndarray:
        """`(B, n)` values at the points."""
        if tree_length(tree) > self.L:
            raise ValueError(f"bracket of length {tree_length(tree)} > L = {self.L}")
        return self.poly(tree)[..., 0]


def _jvp_tree_fn(fields, tree):
    if isinstance(tree, int):
        return fields[tree]
    return bracket(_jvp_tree_fn(fields, tree[0]), _jvp_tree_fn(fields, tree[1]))


def bracket_values(sys: ControlSystem, q, trees, method: str = "taylor") -> np.ndarray:
    """Values of the brackets `trees` (ints / nested pairs, see [`hall_basis`][]) at the
    points `q` `(n,)` or `(B, n)`: an array `(B, len(trees), n)` (float64).

    `method="taylor"` (default, any length) or `"jvp"` (nested `jax.jvp`, jit + vmap;
    practical to length ~5)."""
    q = np.asarray(q, dtype=np.float64)
    single = q.ndim == 1
    q2 = np.atleast_2d(q)
    trees = list(trees)
    if method == "taylor":
        L = max(tree_length(t) for t in trees)
        tb = TaylorBrackets(sys, q2, L)
        out = np.stack([tb.value(t) for t in trees], axis=1)
    elif method == "jvp":
        with jax.enable_x64(True):
            fns = [_jvp_tree_fn(sys.fields, t) for t in trees]

            @jax.jit
            def all_vals(p):
                return jax.vmap(lambda x: jnp.stack([f(x) for f in fns]))(p)

            out = np.asarray(all_vals(jnp.asarray(q2)))
    else:
        raise ValueError(f"method must be 'taylor' or 'jvp', got {method!r}")
    return out[0] if single else out
