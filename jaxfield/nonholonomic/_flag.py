"""The flag L^1(q) ⊂ L^2(q) ⊂ ... of the control Lie algebra and what it tells (§1.6, §2.7).

Rank decisions. The values at q of the Hall-basis brackets of length <= s are stacked
into a matrix V_s and its singular values are computed in float64. A singular value
counts when it exceeds `tol_s = rtol * sigma_max(V_s)` (default `rtol = 1e-8`): the
tolerance of each length follows the scale of the brackets of that length and below.
(One tolerance from the longest brackets computed dropped V_1(q) for polynomial fields
of degree 2, whose long brackets grow like factorials; and with it the dimension at
length s depended on how far the flag was computed.) Every result records how close each decision was: the smallest singular
value kept and the largest dropped, for each s (see [`Flag`][]). For the models of the
text the gap is 1e-1 .. 1 kept against <= 1e-11 dropped (car with 4 trailers at
length 13).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._brackets import TaylorBrackets, hall_basis, right_normed, tree_length, tree_str
from ._system import ControlSystem

__all__ = [
    "Flag",
    "flag",
    "growth_vector",
    "degree_of_nonholonomy",
    "satisfies_chow",
    "is_regular",
    "beta_sequence",
    "weights",
    "adapted_basis",
    "growth_vectors",
    "DEFAULT_RTOL",
]

DEFAULT_RTOL = 1e-8
_MAX_DEFAULT_LENGTH = 24
_MAX_BRACKETS = 20000


def _hall_size(m: int, L: int) -> int:
    """Number of Lyndon words of length <= L over m letters (Witt's formula)."""
    def mobius(k):
        out, p, kk = 1, 2, k
        while p * p <= kk:
            if kk % p == 0:
                kk //= p
                if kk % p == 0:
                    return 0
                out = -out
            p += 1
        return -out if kk > 1 else out
    return sum(sum(mobius(d) * m ** (k // d) for d in range(1, k + 1) if k % d == 0) // k
               for k in range(1, L + 1))


@dataclass(frozen=True)
class Flag:
    """The flag at one point.

    Attributes:
        growth: `(dim L^1(q), dim L^2(q), ...)`, up to the first s with L^s(q) = R^n
            (or, when that is not reached within `max_length`, up to the last s where
            the dimension grew).
        full: whether L^s(q) = R^n for some s <= max_length (Chow's condition at q).
        max_length: the longest bracket computed.
        tol: the singular-value threshold of the longest length in `growth` (each
            length s uses `rtol * sigma_max(V_s)`; the largest of them).
        kept_min: for each s, the smallest singular value of V_s counted (the margin
            of the decision "rank >= dim L^s").
        dropped_max: for each s, the largest singular value of V_s not counted
            (0.0 when none).
        basis: an adapted basis, as bracket trees (int i = X_{i+1}; pairs = brackets):
            `basis[j]` has length `weights[j]` and the values at q of `basis[:n_s]` span
            L^s(q).
        weights: the weights w_j (= the beta sequence beta_j of §2.7).
    """

    growth: tuple
    full: bool
    max_length: int
    tol: float
    kept_min: tuple
    dropped_max: tuple
    basis: tuple
    weights: tuple

    def describe(self, names=None) -> str:
        lines = [f"growth vector {self.growth}  (full: {self.full})"]
        for s, (g, k, d) in enumerate(zip(self.growth, self.kept_min, self.dropped_max), 1):
            lines.append(f"  s={s}: dim {g}, smallest kept {k:.3g}, largest dropped {d:.3g}")
        lines.append("adapted basis: " + ", ".join(tree_str(t, names) for t in self.basis))
        return "\n".join(lines)


def _dims_from_values(V, lens, L, rtol):
    """V (B, N, n) bracket values, lens (N,). Returns dims (B, L), kept_min, dropped_max
    (B, L), tol (B, L)."""
    Bn = V.shape[0]
    dims = np.zeros((Bn, L), dtype=int)
    kmin = np.full((Bn, L), np.inf)
    dmax = np.zeros((Bn, L))
    tol = np.zeros((Bn, L))
    for s in range(1, L + 1):
        sel = lens <= s
        sv = np.linalg.svd(V[:, sel], compute_uv=False)  # (B, min(Ns, n))
        smax = sv.max(axis=1, initial=0.0)  # sigma_max(V_s): the scale of this length
        tol[:, s - 1] = rtol * np.maximum(smax, np.finfo(float).tiny)
        keep = sv > tol[:, s - 1, None]
        dims[:, s - 1] = keep.sum(axis=1)
        kmin[:, s - 1] = np.where(keep, sv, np.inf).min(axis=1)
        dmax[:, s - 1] = np.where(keep, 0.0, sv).max(axis=1, initial=0.0)
    return dims, kmin, dmax, tol


def growth_vectors(sys: ControlSystem, Q, max_length: int, rtol: float = DEFAULT_RTOL):
    """Vectorised flags: `dims (B, max_length)` with `dims[b, s-1] = dim L^s(Q[b])`, for
    configurations `Q` `(B, n)`; one Taylor expansion of the fields for the whole batch.
    Also returns the decision margins `(kept_min, dropped_max)`, each `(B, max_length)`.
    Host side (numpy); the batch is processed in one go, so keep B * (size of the
    Taylor tables) within memory (B = 10^4 at length 5 in 3 variables is ~100 MB)."""
    Q = np.atleast_2d(np.asarray(Q, dtype=np.float64))
    L = int(max_length)
    H = hall_basis(sys.m, L)
    tb = TaylorBrackets(sys, Q, L)
    V = np.stack([tb.value(t) for t in H], axis=1)
    lens = np.array([tree_length(t) for t in H])
    dims, kmin, dmax, _ = _dims_from_values(V, lens, L, rtol)
    return dims, (kmin, dmax)


def _candidates(m: int, s: int):
    """Right-normed brackets [X_{i1}, [X_{i2}, ..., X_{is}]] of length s (the form (15)),
    or the Hall basis elements of length s when there are too many words."""
    if s == 1:
        return [i for i in range(m)]
    if m ** s <= 4096:
        out = []
        for code in range(m ** s):
            w = []
            c = code
            for _ in range(s):
                w.append(c % m)
                c //= m
            w = w[::-1]
            if w[-1] != w[-2]:
                out.append(right_normed(w))
        return out
    return [t for t in hall_basis(m, s) if tree_length(t) == s]


def _select_basis(tb, m, n, growth, tol):
    """Pivoted Gram-Schmidt over the candidates of each length (largest residual first)."""
    chosen, Q = [], np.zeros((n, 0))
    for s in range(1, len(growth) + 1):
        target = growth[s - 1]
        cands = _candidates(m, s)
        vals = np.stack([tb.value(t)[0] for t in cands])  # (C, n)
        while len(chosen) < target:
            res = vals - (vals @ Q) @ Q.T
            norms = np.linalg.norm(res, axis=1)
            k = int(np.argmax(norms))
            if norms[k] <= tol[s - 1]:
                break
            chosen.append(cands[k])
            Q = np.concatenate([Q, (res[k] / norms[k])[:, None]], axis=1)
    return tuple(chosen)


def flag(sys: ControlSystem, q, max_length: int | None = None,
         rtol: float = DEFAULT_RTOL) -> Flag:
    """The flag of the control Lie algebra at `q` (see [`Flag`][]).

    `max_length=None` tries L = n, 2n, 3n, ... (capped at 24, and at 20,000 Hall
    brackets) until L^L(q) = R^n; an integer computes exactly to that length.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.shape != (sys.dim,):
        raise ValueError(f"q must have shape ({sys.dim},), got {q.shape}")
    n = sys.dim
    if max_length is None:
        Ls = list(range(n, _MAX_DEFAULT_LENGTH, n)) + [_MAX_DEFAULT_LENGTH]
    else:
        Ls = [int(max_length)]
    for L in Ls:
        if _hall_size(sys.m, L) > _MAX_BRACKETS:
            if max_length is not None or L == Ls[0]:
                raise ValueError(f"{_hall_size(sys.m, L)} Hall brackets up to length {L} "
                                 f"with {sys.m} fields: more than {_MAX_BRACKETS}")
            break
        H = hall_basis(sys.m, L)
        tb = TaylorBrackets(sys, q[None], L)
        V = np.stack([tb.value(t) for t in H], axis=1)
        lens = np.array([tree_length(t) for t in H])
        dims, kmin, dmax, tol = _dims_from_values(V, lens, L, rtol)
        dims, kmin, dmax = dims[0], kmin[0], dmax[0]
        if dims[-1] == n:
            break
    full = bool(dims[-1] == n)
    if full:
        r = int(np.argmax(dims == n)) + 1
    else:
        inc = np.flatnonzero(np.diff(np.concatenate([[0], dims])) > 0)
        r = int(inc[-1]) + 1 if len(inc) else 1
    growth = tuple(int(d) for d in dims[:r])
    basis = _select_basis(tb, sys.m, n, growth, tol[0])
    w = tuple(int(np.argmax(np.asarray(growth) >= i)) + 1 for i in range(1, growth[-1] + 1))
    return Flag(growth=growth, full=full, max_length=L, tol=float(tol[0, r - 1]),
                kept_min=tuple(float(x) for x in kmin[:r]),
                dropped_max=tuple(float(x) for x in dmax[:r]), basis=basis, weights=w)


def growth_vector(sys: ControlSystem, q, max_length: int | None = None,
                  rtol: float = DEFAULT_RTOL) -> tuple:
    """`(dim L^1(q), dim L^2(q), ...)` until it reaches n (see [`flag`][])."""
    return flag(sys, q, max_length, rtol).growth


def degree_of_nonholonomy(sys: ControlSystem, q, max_length: int | None = None,
                          rtol: float = DEFAULT_RTOL) -> int:
    """The smallest r with L^r(q) = T_q M (§1.6). Raises `ValueError` when Chow's
    condition does not hold at q up to the length tried."""
    f = flag(sys, q, max_length, rtol)
    if not f.full:
        raise ValueError(f"Chow's condition fails at q up to length {f.max_length}: "
                         f"growth vector {f.growth}, dimension {sys.dim}")
    return len(f.growth)


def satisfies_chow(sys: ControlSystem, q, max_length: int | None = None,
                   rtol: float = DEFAULT_RTOL) -> bool:
    """Whether the brackets of length <= max_length span R^n at q (Chow / LARC at q)."""
    return flag(sys, q, max_length, rtol).full


def beta_sequence(sys: ControlSystem, q, max_length: int | None = None,
                  rtol: float = DEFAULT_RTOL) -> tuple:
    """`beta_i(q) = min{k : dim L^k(q) >= i}`, i = 1 .. dim L(q) (§2.7; beta_n is the
    degree of nonholonomy)."""
    return flag(sys, q, max_length, rtol).weights


def weights(sys: ControlSystem, q, max_length: int | None = None,
            rtol: float = DEFAULT_RTOL) -> tuple:
    """The weights w_1 <= ... <= w_n of §1.7: w_j = s for n_{s-1} < j <= n_s."""
    f = flag(sys, q, max_length, rtol)
    if not f.full:
        raise ValueError(f"weights need Chow's condition at q; growth {f.growth}")
    return f.weights


def adapted_basis(sys: ControlSystem, q, max_length: int | None = None,
                  rtol: float = DEFAULT_RTOL) -> tuple:
    """Brackets (trees) whose values at q form a basis adapted to the flag, chosen
    among the right-normed brackets (15) of each length by pivoted Gram-Schmidt."""
    return flag(sys, q, max_length, rtol).basis


def is_regular(sys: ControlSystem, q, radius: float = 1e-3, samples: int = 8,
               seed: int = 0, max_length: int | None = None,
               rtol: float = DEFAULT_RTOL) -> bool:
    """Whether q is a regular point (§1.6): dim L^s stays constant near q.

    Since dim L^s(q') >= dim L^s(q) for q' near q (lower semicontinuity), q is regular
    iff its growth vector equals that of generic nearby points; `samples` random points
    at distance `radius` (relative to max(1, |q|)) stand for them. Exact on the
    analytic systems of the text with probability one; a regular point closer than
    `radius` to the singular set is still classified correctly (its random neighbours
    are regular too)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    f = flag(sys, q, max_length, rtol)
    L = max(len(f.growth), 1) if f.full else f.max_length
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(samples, sys.dim))
    d *= radius * max(1.0, float(np.abs(q).max())) / np.linalg.norm(d, axis=1, keepdims=True)
    dims, _ = growth_vectors(sys, np.concatenate([q[None], q + d]), L, rtol)
    return bool(np.all(dims[1:] == dims[0]))
