"""Closed-form results of §2 for the car with n trailers (distances r_i = 1):
Fibonacci bound (Theorem 2.4), singular locus (Theorem 2.2), Jean's recursion for the
beta sequence (Theorem 2.5) and the well-controllable basis of the proof of Theorem 2.1.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ._brackets import bracket
from ._system import ControlSystem

__all__ = [
    "fibonacci",
    "jean_angles",
    "jean_beta",
    "trailer_singular",
    "well_controllable_basis",
    "all_perpendicular",
]


def fibonacci(k: int) -> int:
    """F_0 = 0, F_1 = 1, F_{k+2} = F_{k+1} + F_k."""
    a, b = 0, 1
    for _ in range(int(k)):
        a, b = b, a + b
    return a


def jean_angles(p_max: int) -> tuple:
    """a_1 = pi/2, a_p = arctan(sin(a_{p-1})) (Theorem 2.5): pi/2, pi/4, 0.6155, ..."""
    a = [math.pi / 2]
    for _ in range(1, int(p_max)):
        a.append(math.atan(math.sin(a[-1])))
    return tuple(a)


def _wrap(x):
    return (x + math.pi) % (2 * math.pi) - math.pi


def _rel(q, k):
    """theta_k - theta_{k-1} (q = (x, y, theta_0, ..., theta_n))."""
    return float(q[2 + k] - q[1 + k])


def _close(a, b, atol):
    return abs(_wrap(a - b)) <= atol


def trailer_singular(q, atol: float = 1e-9) -> bool:
    """Theorem 2.2: q is singular iff theta_k - theta_{k-1} = +-pi/2 for some k in [2, n]."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    n = len(q) - 3
    return any(_close(abs(_wrap(_rel(q, k))), math.pi / 2, atol) for k in range(2, n + 1))


def all_perpendicular(n: int, theta0: float = 0.0, signs=None, x=0.0, y=0.0) -> np.ndarray:
    """A configuration with theta_k - theta_{k-1} = +-pi/2 for k = 2..n (theta_1 - theta_0 = 0
    unless `signs` is given for k = 1..n)."""
    q = np.zeros(n + 3)
    q[0], q[1], q[2] = x, y, theta0
    signs = [0] + [1] * (n - 1) if signs is None else list(signs)
    for k in range(1, n + 1):
        q[2 + k] = q[1 + k] + signs[k - 1] * math.pi / 2
    return q


def jean_beta(q, atol: float = 1e-9) -> tuple:
    """Jean's recursion (Theorem 2.5) for `(beta_1(q), ..., beta_{n+3}(q))` of the car with
    n = len(q) - 3 trailers (all r_i = 1), with d_k = theta_k - theta_{k-1}.

    beta_1 = beta_2 = 1, beta_3 = 2 (eq. (23)), and for 4 <= i <= n + 3, with q^p the
    configuration of the car with n - p trailers obtained by dropping the last p angles:

    1. if n >= 2 and d_n = +-pi/2:
       beta^n_i(q) = beta^{n-1}_{i-1}(q^1) + beta^{n-2}_{i-2}(q^2)
    2. if there are p in [1, n-2] and e = +-1 with d_k = e a_{k-p} for all k in [p+1, n]:
       beta^n_i(q) = 2 beta^{n-1}_{i-1}(q^1) - beta^{n-2}_{i-2}(q^2)
    3. otherwise: beta^n_i(q) = beta^{n-1}_{i-1}(q^1) + 1.

    Reading of the OCR (garbled at exactly these places), settled against the numeric
    flag (the rank gaps are 1e-1 against 1e-13, so the numeric side is unambiguous):

    * rule 1's second term is beta^{n-2}(q^2), as in rule 2 (with beta^{n-1}(q^1) twice
      the car with 4 trailers at d = (0.3, pi/2, 0.3, pi/2) would get 10; the flag gives
      11 = 6 + 5);
    * the induction starts at i = 4 (rule 2 at i = 3 would contradict (23));
    * angles compare modulo 2 pi, except d_n (the car's own angle), modulo pi:
      theta_n -> theta_n + pi maps X2 to -X2 and so leaves every L^s(q) unchanged.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    n = len(q) - 3
    if n < 0:
        raise ValueError("q must have at least 3 coordinates")
    return _jean(q, n, atol)


def _close_pi(a, b, atol):
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2) <= atol


def _jean(q, n, atol):
    if n == 0:
        return (1, 1, 2)
    b1 = _jean(q[:-1], n - 1, atol)
    rule = 3
    if n >= 2 and _close_pi(_rel(q, n), math.pi / 2, atol):
        rule = 1
    else:
        a = jean_angles(n)
        for p in range(1, n - 1):
            for e in (1.0, -1.0):
                if all(_close(_rel(q, k), e * a[k - p - 1], atol) for k in range(p + 1, n))\
                        and _close_pi(_rel(q, n), e * a[n - p - 1], atol):
                    rule = 2
    if rule in (1, 2):
        b2 = _jean(q[:-2], n - 2, atol)
    beta = [1, 1, 2]
    for i in range(4, n + 4):
        if rule == 1:
            v = b1[i - 2] + b2[i - 3]
        elif rule == 2:
            v = 2 * b1[i - 2] - b2[i - 3]
        else:
            v = b1[i - 2] + 1
        beta.append(v)
    return tuple(beta)


def well_controllable_basis(sys: ControlSystem):
    """The n + 3 vector fields of the proof of Theorem 2.1 (Laumond / Sørdalen), built
    from X1, X2 with smooth-function coefficients and brackets (so they lie in L'):

        W_0 = X1, V_0 = X2, Z_0 = [X1, X2], and for i = 0..n-1, with
        phi_i = theta_{n-i} - theta_{n-i-1}:
        W_{i+1} = r_{n-i} (sin phi_i V_i + cos phi_i Z_i),
        V_{i+1} = cos phi_i V_i - sin phi_i Z_i,
        Z_{i+1} = [W_{i+1}, V_{i+1}].

    Returns `[W_0, ..., W_n, V_n, Z_n]` (JAX functions). W_i = d/dtheta_{n-i},
    V_n = (cos th0, sin th0, 0...), Z_n = (-sin th0, cos th0, 0...): the determinant is
    constant (+-1), which is the well-controllability of the remark after Theorem 2.1.
    Nested `jax.jvp` brackets: fine for n <= 3.
    """
    n = sys.info.get("n")
    r = sys.info.get("r")
    if sys.info.get("model") != "car_with_trailers":
        raise ValueError("well_controllable_basis needs a car_with_trailers system")
    X1, X2 = sys.fields
    W, V, Z = [X1], X2, bracket(X1, X2)
    for i in range(n):
        k = n - i

        def phi(q, k=k):
            return q[2 + k] - q[1 + k]

        def Wn(q, V=V, Z=Z, phi=phi, rk=r[k - 1]):
            return rk * (jnp.sin(phi(q)) * V(q) + jnp.cos(phi(q)) * Z(q))

        def Vn(q, V=V, Z=Z, phi=phi):
            return jnp.cos(phi(q)) * V(q) - jnp.sin(phi(q)) * Z(q)

        W.append(Wn)
        V = Vn
        Z = bracket(Wn, Vn)
    return W + [V, Z]
