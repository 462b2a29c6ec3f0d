"""Truncated multivariate Taylor arithmetic (host side, numpy, float64; not jitted).

A *truncated polynomial* in ``m`` variables of total degree ``<= K`` is stored as its
coefficient array, last axis indexed by the monomials of a [`PolyRing`][] in graded
order (degree 0, then degree 1, ...). Because the order is graded, truncating to a
lower degree ``K'`` is the prefix ``[..., :ring.size(K')]``, and the multiplication
table (pairs of monomials whose product has degree ``<= K``, sorted by the product)
restricted to degree ``K'`` is a prefix too: one table serves every precision.

[`taylor_expand`][] evaluates a JAX function on such polynomials by interpreting its
jaxpr primitive by primitive (add, mul, sin, cos, exp, log, pow, slicing,
concatenation, ...). The coefficients it returns are those of the exact Taylor
expansion (up to float64 rounding, no finite differences, no interpolation), for a
batch of base points at once (leading axis ``B``).
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import Literal as _Literal

__all__ = ["PolyRing", "TP", "taylor_expand", "ring"]


class PolyRing:
    """Monomials of degree <= K in m variables, in graded order, with the tables
    for products and partial derivatives."""

    def __init__(self, m: int, K: int):
        self.m, self.K = m, K
        exps = []
        for deg in range(K + 1):
            # all exponent vectors of total degree `deg`, lexicographically descending
            for c in itertools.combinations_with_replacement(range(m), deg):
                e = [0] * m
                for j in c:
                    e[j] += 1
                exps.append(tuple(e))
        self.exps = np.array(exps, dtype=np.int64).reshape(len(exps), m)
        self.index = {e: i for i, e in enumerate(exps)}
        self.degree = self.exps.sum(axis=1)
        self._sizes = [int(np.sum(self.degree <= k)) for k in range(K + 1)]
        self._mul = None
        self._der = None

    def size(self, k: int) -> int:
        """Number of monomials of degree <= k."""
        return self._sizes[min(k, self.K)]

    # -- tables (built lazily: the product table is the largest object) ----------
    def mul_table(self):
        if self._mul is None:
            M = len(self.exps)
            a_l, b_l = [], []
            for a in range(M):
                da = self.degree[a]
                nb = self.size(self.K - da)
                a_l.append(np.full(nb, a, dtype=np.int64))
                b_l.append(np.arange(nb, dtype=np.int64))
            A = np.concatenate(a_l)
            B = np.concatenate(b_l)
            prod = self.exps[A] + self.exps[B]
            # index of the product monomial: encode exponents in a mixed radix
            base = self.K + 1
            code = prod @ (base ** np.arange(self.m, dtype=np.int64))
            allcode = self.exps @ (base ** np.arange(self.m, dtype=np.int64))
            order_codes = np.argsort(allcode)
            C = order_codes[np.searchsorted(allcode[order_codes], code)]
            order = np.argsort(C, kind="stable")
            A, B, C = A[order], B[order], C[order]
            starts = np.searchsorted(C, np.arange(M))
            # number of pairs whose product has degree <= k, for each k
            npairs = [int(np.searchsorted(C, self.size(k))) for k in range(self.K + 1)]
            self._mul = (A, B, starts, npairs)
        return self._mul

    def der_table(self):
        """For each variable j: `src[j][c]` = index of monomial c + e_j (degree <= K),
        `fac[j][c]` = exponent of x_j in it, for c of degree <= K - 1."""
        if self._der is None:
            M1 = self.size(self.K - 1) if self.K >= 1 else 0
            src = np.zeros((self.m, M1), dtype=np.int64)
            fac = np.zeros((self.m, M1))
            for c in range(M1):
                e = list(self.exps[c])
                for j in range(self.m):
                    e[j] += 1
                    src[j, c] = self.index[tuple(e)]
                    fac[j, c] = e[j]
                    e[j] -= 1
            self._der = (src, fac)
        return self._der

    # -- arithmetic on coefficient arrays --------------------------------------
    def mul(self, a: np.ndarray, b: np.ndarray, K: int | None = None) -> np.ndarray:
        """Product of truncated polynomials (broadcast over leading axes), degree <= K."""
        K = self.K if K is None else K
        M = self.size(K)
        A, B, starts, npairs = self.mul_table()
        P = npairs[K]
        a = a[..., :M]
        b = b[..., :M]
        prods = a[..., A[:P]] * b[..., B[:P]]
        return np.add.reduceat(prods, starts[:M], axis=-1)

    def deriv(self, a: np.ndarray, j: int, K: int) -> np.ndarray:
        """Partial derivative along variable j of a polynomial known to degree K + 1,
        returned to degree K."""
        src, fac = self.der_table()
        M = self.size(K)
        return a[..., src[j, :M]] * fac[j, :M]


@lru_cache(maxsize=16)
def ring(m: int, K: int) -> PolyRing:
    """A cached [`PolyRing`][] (building the tables is the costly part)."""
    return PolyRing(m, K)


class TP:
    """A truncated Taylor polynomial with an array shape: coefficients `(B, *shape, M)`."""

    __slots__ = ("c", "R")

    def __init__(self, c: np.ndarray, R: PolyRing):
        self.c = c
        self.R = R

    @property
    def shape(self):
        return self.c.shape[1:-1]


# ------------------------------------------------------------------------------------
# jaxpr interpreter
# ------------------------------------------------------------------------------------


def _lift(x, R: PolyRing, B: int):
    """Constant (numpy array, shape `shape` or `(B, *shape)`-compatible) -> TP."""
    x = np.asarray(x, dtype=np.float64)
    c = np.zeros((B,) + x.shape + (len(R.exps),))
    c[..., 0] = x
    return TP(c, R)


def _bshape(x):
    return x.shape if isinstance(x, TP) else np.shape(x)


def _series(t: TP, coefs, R: PolyRing) -> TP:
    """sum_k coefs[k] t^k for t with zero constant term (truncated at degree K)."""
    out = np.zeros_like(t.c)
    out[..., 0] = coefs[0]
    p = None
    for k in range(1, R.K + 1):
        p = t.c if p is None else R.mul(p, t.c)
        out = out + coefs[k] * p
    return TP(out, R)


def _split(t: TP):
    c0 = t.c[..., 0].copy()
    h = t.c.copy()
    h[..., 0] = 0.0
    return c0, TP(h, t.R)


def _unary(name, x: TP, R: PolyRing, params) -> TP:
    K = R.K
    c0, h = _split(x)
    c0e = c0[..., None]
    if name == "sin" or name == "cos":
        ck = [(-1) ** (k // 2) / math.factorial(k) if k % 2 == 0 else 0.0 for k in range(K + 1)]
        sk = [(-1) ** (k // 2) / math.factorial(k) if k % 2 == 1 else 0.0 for k in range(K + 1)]
        C = _series(h, ck, R).c
        S = _series(h, sk, R).c
        if name == "sin":
            return TP(np.sin(c0e) * C + np.cos(c0e) * S, R)
        return TP(np.cos(c0e) * C - np.sin(c0e) * S, R)
    if name == "exp":
        E = _series(h, [1.0 / math.factorial(k) for k in range(K + 1)], R).c
        return TP(np.exp(c0e) * E, R)
    if name == "log":
        t = TP(h.c / c0e, R)
        L = _series(t, [0.0] + [(-1) ** (k + 1) / k for k in range(1, K + 1)], R).c
        L[..., 0] += np.log(c0)
        return TP(L, R)
    if name in ("pow_const", "sqrt", "rsqrt", "recip", "integer_pow"):
        if name == "sqrt":
            p = 0.5
        elif name == "rsqrt":
            p = -0.5
        elif name == "recip":
            p = -1.0
        else:
            p = params
        if name == "integer_pow" and p >= 0:
            out = _lift(np.ones(x.shape), R, x.c.shape[0]).c
            for _ in range(int(p)):
                out = R.mul(out, x.c)
            return TP(out, R)
        t = TP(h.c / c0e, R)
        coefs = [1.0]
        for k in range(1, K + 1):
            coefs.append(coefs[-1] * (p - k + 1) / k)
        P = _series(t, coefs, R).c
        return TP(np.power(c0e, p) * P, R)
    if name == "tanh":
        # tanh = 1 - 2 / (exp(2x) + 1)
        e = _unary("exp", TP(2.0 * x.c, R), R, None)
        e.c[..., 0] += 1.0
        r = _unary("recip", e, R, None)
        out = -2.0 * r.c
        out[..., 0] += 1.0
        return TP(out, R)
    raise NotImplementedError(name)


_UNARY = {
    "sin": "sin",
    "cos": "cos",
    "exp": "exp",
    "log": "log",
    "sqrt": "sqrt",
    "rsqrt": "rsqrt",
    "tanh": "tanh",
}


def _to_tp(x, R, B):
    return x if isinstance(x, TP) else _lift(x, R, B)


def _align(a: np.ndarray, b: np.ndarray):
    """Coefficient arrays (B, *s, M) of different ranks: insert axes after B so that the
    array axes broadcast as in numpy (right-aligned)."""
    ra, rb = a.ndim, b.ndim
    if ra < rb:
        a = a.reshape(a.shape[:1] + (1,) * (rb - ra) + a.shape[1:])
    elif rb < ra:
        b = b.reshape(b.shape[:1] + (1,) * (ra - rb) + b.shape[1:])
    return np.broadcast_arrays(a, b)


def _binary(name, x, y, R: PolyRing, B: int):
    xt, yt = isinstance(x, TP), isinstance(y, TP)
    if not xt and not yt:
        raise AssertionError
    if name in ("add", "sub"):
        xc = x.c if xt else _lift(x, R, B).c
        yc = y.c if yt else _lift(y, R, B).c
        xc, yc = _align(xc, yc)
        return TP(xc + yc if name == "add" else xc - yc, R)
    if name == "mul":
        if xt and yt:
            xc, yc = _align(x.c, y.c)
            return TP(R.mul(xc, yc), R)
        if xt:
            return TP(x.c * np.asarray(y, dtype=np.float64)[..., None], R)
        return TP(y.c * np.asarray(x, dtype=np.float64)[..., None], R)
    if name == "div":
        if not yt:
            return TP(x.c / np.asarray(y, dtype=np.float64)[..., None], R)
        r = _unary("recip", y, R, None)
        return _binary("mul", x, r, R, B)
    if name == "pow":
        if yt:
            raise NotImplementedError("pow with a variable exponent")
        yv = np.asarray(y, dtype=np.float64)
        if yv.ndim and not np.all(yv == yv.flat[0]):
            raise NotImplementedError("pow with a non-uniform exponent")
        return _unary("pow_const", x, R, float(yv.flat[0]))
    raise NotImplementedError(name)


def _struct(prim, args, params, R, B):
    """Shape primitives act on the array axes (1 .. ndim) and leave B and M alone."""
    name = prim.name

    def arr(x):
        return x.c if isinstance(x, TP) else None

    x = args[0]
    if not isinstance(x, TP) and name not in ("concatenate", "stack"):
        return None  # handled by constant evaluation
    if name == "slice":
        sl = [slice(None)]
        strides = params["strides"] or (1,) * len(params["start_indices"])
        for s, e, st in zip(params["start_indices"], params["limit_indices"], strides):
            sl.append(slice(s, e, st))
        return TP(x.c[tuple(sl)], R)
    if name == "squeeze":
        return TP(np.squeeze(x.c, axis=tuple(d + 1 for d in params["dimensions"])), R)
    if name == "reshape":
        return TP(x.c.reshape((B,) + tuple(params["new_sizes"]) + (x.c.shape[-1],)), R)
    if name == "expand_dims":
        return TP(np.expand_dims(x.c, tuple(d + 1 for d in params["dimensions"])), R)
    if name == "rev":
        return TP(np.flip(x.c, axis=tuple(d + 1 for d in params["dimensions"])), R)
    if name == "transpose":
        perm = (0,) + tuple(p + 1 for p in params["permutation"]) + (len(x.c.shape) - 1,)
        return TP(np.transpose(x.c, perm), R)
    if name == "broadcast_in_dim":
        shape = tuple(params["shape"])
        bd = params["broadcast_dimensions"]
        c = x.c
        # insert singleton axes, then broadcast
        new = [1] * len(shape)
        for i, d in enumerate(bd):
            new[d] = c.shape[1 + i]
        c = c.reshape((B,) + tuple(new) + (c.shape[-1],))
        return TP(np.broadcast_to(c, (B,) + shape + (c.shape[-1],)).copy(), R)
    if name == "concatenate":
        dim = params["dimension"] + 1
        cs = [_to_tp(a, R, B).c for a in args]
        cs = [np.broadcast_to(c, (B,) + c.shape[1:]) for c in cs]
        return TP(np.concatenate(cs, axis=dim), R)
    if name == "stack":
        ax = params["axis"] + 1
        cs = [_to_tp(a, R, B).c for a in args]
        shp = np.broadcast_shapes(*[c.shape for c in cs])
        return TP(np.stack([np.broadcast_to(c, shp) for c in cs], axis=ax), R)
    if name in ("convert_element_type", "copy", "copy_p", "optimization_barrier"):
        return x
    if name == "reduce_sum":
        return TP(np.sum(x.c, axis=tuple(a + 1 for a in params["axes"])), R)
    if name in ("cumsum", "cumprod"):
        ax = params["axis"] + 1
        c = np.flip(x.c, ax) if params.get("reverse") else x.c
        if name == "cumsum":
            out = np.cumsum(c, axis=ax)
        else:
            parts = [np.take(c, [0], axis=ax)]
            for i in range(1, c.shape[ax]):
                parts.append(R.mul(parts[-1], np.take(c, [i], axis=ax)))
            out = np.concatenate(parts, axis=ax)
        return TP(np.flip(out, ax) if params.get("reverse") else out, R)
    if name == "dot_general":
        y = args[1]
        if isinstance(y, TP):
            raise NotImplementedError("dot_general of two variable operands")
        (lc, rc), (lb, rb) = params["dimension_numbers"]
        if lb or rb:
            raise NotImplementedError("batched dot_general")
        yv = np.asarray(y, dtype=np.float64)
        out = np.tensordot(x.c, yv, axes=([a + 1 for a in lc], list(rc)))
        # result axes: B, x-free..., M, y-free... -> move M last
        nyf = yv.ndim - len(rc)
        out = np.moveaxis(out, out.ndim - nyf - 1, -1)
        return TP(out, R)
    return None


def _eval_jaxpr(jaxpr, consts, args, R: PolyRing, B: int):
    env = {}

    def read(v):
        if isinstance(v, _Literal):
            return np.asarray(v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = np.asarray(c)
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        prim = eqn.primitive
        name = prim.name
        if not any(isinstance(a, TP) for a in ins):
            # constant subexpression: evaluate with JAX itself
            outs = prim.bind(*[jnp.asarray(a) for a in ins], **eqn.params)
            outs = outs if prim.multiple_results else [outs]
            outs = [np.asarray(o) for o in outs]
        elif name in ("pjit", "jit", "closed_call", "core_call", "remat", "checkpoint",
                      "custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr"):
            sub = eqn.params.get("jaxpr") or eqn.params.get("call_jaxpr") or eqn.params.get(
                "fun_jaxpr")
            if hasattr(sub, "jaxpr"):
                outs = _eval_jaxpr(sub.jaxpr, sub.consts, ins, R, B)
            else:
                outs = _eval_jaxpr(sub, [], ins, R, B)
        elif name in _UNARY:
            outs = [_unary(_UNARY[name], ins[0], R, None)]
        elif name == "neg":
            outs = [TP(-ins[0].c, R)]
        elif name == "integer_pow":
            outs = [_unary("integer_pow", ins[0], R, eqn.params["y"])]
        elif name == "square":
            outs = [_unary("integer_pow", ins[0], R, 2)]
        elif name == "tan":
            s = _unary("sin", ins[0], R, None)
            c = _unary("cos", ins[0], R, None)
            outs = [_binary("div", s, c, R, B)]
        elif name in ("add", "sub", "mul", "div", "pow", "add_any"):
            outs = [_binary("add" if name == "add_any" else name, ins[0], ins[1], R, B)]
        elif name == "select_n" and not isinstance(ins[0], TP):
            pred = np.asarray(ins[0])
            cases = [_to_tp(a, R, B) for a in ins[1:]]
            if pred.ndim == 0:
                outs = [cases[int(pred)]]
            else:
                shp = np.broadcast_shapes(*[c.c.shape for c in cases])
                stacked = np.stack([np.broadcast_to(c.c, shp) for c in cases])
                idx = np.broadcast_to(pred.astype(int)[None, None, ..., None], (1,) + shp)
                outs = [TP(np.take_along_axis(stacked, idx, 0)[0], R)]
        else:
            r = _struct(prim, ins, eqn.params, R, B)
            if r is None:
                raise NotImplementedError(
                    f"taylor_expand: primitive `{name}` is not supported on Taylor "
                    "polynomials; use method='jvp' or rewrite the field with "
                    "elementwise jnp operations"
                )
            outs = [r]
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def taylor_expand(f, q: np.ndarray, active: np.ndarray, K: int) -> TP:
    """Taylor coefficients of `f: (n,) -> (n,)` about each point of `q` `(B, n)` in the
    variables `active` (indices; the others are held fixed), to total degree `K`.

    Returns a `TP` with coefficients `(B, n_out, M)` in `ring(len(active), K)`.
    Host side (numpy); the jaxpr of `f` is traced once in float64.
    """
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    B, n = q.shape
    m = len(active)
    R = ring(m, K)
    with jax.enable_x64(True):
        closed = jax.make_jaxpr(f)(jnp.zeros(n, dtype=jnp.float64))
        c = np.zeros((B, n, len(R.exps)))
        c[:, :, 0] = q
        for k, j in enumerate(active):
            if K >= 1:
                c[:, j, 1 + k] = 1.0  # degree-1 monomials follow the constant, in order
        (out,) = _eval_jaxpr(closed.jaxpr, closed.consts, [TP(c, R)], R, B)
    if not isinstance(out, TP):  # a constant field
        out = _lift(out, R, B)
    return out
