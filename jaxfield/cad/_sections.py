"""Section functions y = r(x) of a CAD cylinder: host-side Chebyshev fits and their
evaluation inside JAX (one point; vmapped by the callers).

A section is the `branch`-th real root in y of an obstacle polynomial over an open
interval (a, b). At an end where the curve has a vertical tangent the section
behaves like sqrt(x - a), which ordinary Chebyshev series fit badly; in the
variable u with x = a + (b - a) (1 + sin(pi u / 2)) / 2 such an end becomes
analytic, so the series in u converges geometrically. Inside JAX the fit is
followed by two Newton steps on p(x, y) = 0, each clipped to the section's
`guard` (a few times the fit error) so a step can never jump to another branch,
and the derivative is the implicit-function one, dy/dx = -p_x / p_y
(`jax.custom_jvp`), falling back to the derivative of the fit where p_y is tiny
(the ends with vertical tangents, where the true derivative is unbounded).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import mpmath
import numpy as np

from ._algebra import section_near

__all__ = ["SectionTable", "fit_sections", "poly_eval", "section_value"]

N_CHEB = 24
N_NEWTON = 2


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class SectionTable:
    """All sections of a CAD (S rows) and the obstacle polynomials (P rows).

    Attributes:
        poly: `(S,)` int32 obstacle polynomial of the section; -1 for a constant
            (box bottom or top), whose value is `const`.
        const: `(S,)` value of constant sections (0 otherwise).
        ab: `(S, 2)` the interval (a, b) of the section's cylinder.
        cheb: `(S, N)` Chebyshev coefficients in u (see module docstring).
        guard: `(S,)` largest Newton correction accepted.
        coeffs: `(P, Dx, Dy)` coefficients of x**i y**j (zero padded).
        packed: `(S, N + Dx Dy + 5)` one row per section: cheb, its polynomial's
            coefficients (flattened), guard, poly, const, a, b. The kernel reads
            this row with one gather (gathers dominate on CPU).
    """

    poly: jax.Array
    const: jax.Array
    ab: jax.Array
    cheb: jax.Array
    guard: jax.Array
    coeffs: jax.Array
    packed: jax.Array = None


def _u_of_x(x, a, b):
    z = np.clip(2 * (x - a) / (b - a) - 1, -1, 1)
    return 2 / np.pi * np.arcsin(z)


def _x_of_u(u, a, b):
    return a + (b - a) * (1 + np.sin(np.pi * u / 2)) / 2


def _roots_at(C, cf, x, branch, count, y0, y1):
    """`branch`-th in-box real root of p(x, .) (numpy, polished), mpmath if ambiguous."""
    dy = cf.shape[1]
    ycoef = np.array([np.polynomial.polynomial.polyval(x, cf[:, j]) for j in range(dy)])
    while len(ycoef) > 1 and ycoef[-1] == 0:
        ycoef = ycoef[:-1]
    r = np.roots(ycoef[::-1])
    scale = max(1.0, abs(y0), abs(y1))
    real = np.sort(r.real[(np.abs(r.imag) < 1e-7 * scale) & (r.real > y0) & (r.real < y1)])
    if len(real) == count:
        y = real[branch]
        for _ in range(3):  # polish: Newton on p(x, y), kept if it improves
            f = np.polynomial.polynomial.polyval(y, ycoef)
            fp = np.polynomial.polynomial.polyval(y, np.polynomial.polynomial.polyder(ycoef))
            if fp == 0:
                break
            yn = y - f / fp
            if abs(np.polynomial.polynomial.polyval(yn, ycoef)) < abs(f):
                y = yn
        return float(y)
    v = section_near(C, mpmath.mpf(x), branch, mpmath.mpf(y0), mpmath.mpf(y1))
    return float(v)


def _cheb_coeffs(vals):
    n = len(vals)
    k = np.arange(n)
    theta = np.pi * (k + 0.5) / n
    c = 2.0 / n * np.cos(np.outer(k, theta)) @ vals
    c[0] /= 2
    return c


def _cheb_eval(c, u):
    return np.polynomial.chebyshev.chebval(u, c)


def fit_sections(cad, n_cheb: int = N_CHEB):
    """Fit every section of every cylinder of `cad`. Returns the `SectionTable`
    pieces as numpy arrays and `sid[k][j]` (the row of section j of cylinder k),
    plus the largest fit error found."""
    (_, _), (y0, y1) = cad.box
    cfs = cad.coeff_arrays()
    rows = {"poly": [], "const": [], "ab": [], "cheb": [], "guard": []}
    sid = []
    worst = 0.0
    scale = max(1.0, abs(y1 - y0))
    for cyl in cad.cylinders:
        a, b = cyl.a, cyl.b
        count = {}
        for s in cyl.sections:
            count[s.poly] = count.get(s.poly, 0) + 1
        ids = []
        for s in cyl.sections:
            ids.append(len(rows["poly"]))
            rows["ab"].append((a, b))
            if s.poly < 0:
                rows["poly"].append(-1)
                rows["const"].append(y0 if s.poly == -1 else y1)
                rows["cheb"].append(np.zeros(n_cheb))
                rows["guard"].append(0.0)
                continue
            C, cf = cad._C[s.poly], cfs[s.poly]
            nodes = np.cos(np.pi * (np.arange(n_cheb) + 0.5) / n_cheb)
            vals = np.array([_roots_at(C, cf, _x_of_u(u, a, b), s.branch, count[s.poly], y0, y1)
                             for u in nodes])
            c = _cheb_coeffs(vals)
            # fit error at the midpoints between nodes
            mids = np.cos(np.pi * (np.arange(1, n_cheb)) / n_cheb)
            ref = np.array([_roots_at(C, cf, _x_of_u(u, a, b), s.branch, count[s.poly], y0, y1)
                            for u in mids[::3]])
            err = float(np.max(np.abs(_cheb_eval(c, mids[::3]) - ref)))
            worst = max(worst, err)
            rows["poly"].append(s.poly)
            rows["const"].append(0.0)
            rows["cheb"].append(c)
            rows["guard"].append(max(20 * err, 1e-5 * scale))
        sid.append(ids)
    arrays = {k: np.asarray(v) for k, v in rows.items()}
    arrays["coeffs"] = cfs
    return arrays, sid, worst


def _powers(t, n):
    """[1, t, ..., t**(n-1)] and their derivatives, by products (no pow)."""
    p = [jnp.ones_like(t)]
    for _ in range(n - 1):
        p.append(p[-1] * t)
    d = [jnp.zeros_like(t)] + [k * p[k - 1] for k in range(1, n)]
    return jnp.stack(p), jnp.stack(d)


def poly_eval(c, x, y):
    """p, p_x, p_y at one point for coefficients `c (Dx, Dy)` of x**i y**j (Horner
    with scalar operations: tiny batched matmuls are slow on CPU)."""
    dx, dy = c.shape

    def horner_y(i):
        v = c[i, dy - 1]
        dv = jnp.zeros_like(v)
        for j in range(dy - 2, -1, -1):
            dv = dv * y + v
            v = v * y + c[i, j]
        return v, dv

    rows = [horner_y(i) for i in range(dx)]
    p, px, py = rows[dx - 1][0], jnp.zeros_like(x), rows[dx - 1][1]
    for i in range(dx - 2, -1, -1):
        px = px * x + p
        p = p * x + rows[i][0]
        py = py * x + rows[i][1]
    return p, px, py


def cheb_basis(u, n):
    """T_k(u) and dT_k/du, k < n (unrolled recurrences: T_k' = k U_{k-1})."""
    T = [jnp.ones_like(u), u]
    U = [jnp.ones_like(u), 2 * u]
    for _ in range(2, n):
        T.append(2 * u * T[-1] - T[-2])
        U.append(2 * u * U[-1] - U[-2])
    dT = [jnp.zeros_like(u)] + [k * U[k - 1] for k in range(1, n)]
    return jnp.stack(T[:n]), jnp.stack(dT[:n])


def u_of_x(x, a, b):
    """The fit variable u of x in (a, b), and du/dx (0 at the ends, where it is unbounded)."""
    w = b - a
    z = jnp.clip(2 * (x - a) / w - 1, -1.0, 1.0)
    one_m = 1 - z * z
    inside = one_m > 1e-12
    dudx = jnp.where(inside, (2 / jnp.pi) * (2 / w) * jax.lax.rsqrt(jnp.where(inside, one_m, 1.0)),
                     0.0)
    # the double where keeps gradients finite at the ends, where arcsin' is infinite
    u = jnp.where(inside, (2 / jnp.pi) * jnp.arcsin(jnp.where(inside, z, 0.0)), jnp.sign(z))
    return u, dudx


def _section_impl(x, s, tab: SectionTable, basis=None):
    """(y, dy/dx) of section row `s` at base coordinate x (traced `s`); `basis`:
    a precomputed `(T, dT, du/dx)` of x's interval (shared by a cylinder's sections)."""
    n = tab.cheb.shape[1]
    dx, dy = tab.coeffs.shape[1:]
    return _section_row(x, tab.packed[s], n, dx, dy, basis)


def _section_row(x, row, n, dx, dy, basis=None):
    """(y, dy/dx) of the section whose packed row (see `SectionTable`) is `row`."""
    cs = row[:n]
    c = row[n:n + dx * dy].reshape(dx, dy)
    g, poly, cval, a, b = (row[n + dx * dy + i] for i in range(5))
    if basis is None:
        u, dudx = u_of_x(x, a, b)
        T, dT = cheb_basis(u, n)
    else:
        T, dT, dudx = basis
    y, dydu = jnp.sum(cs * T), jnp.sum(cs * dT)
    for _ in range(N_NEWTON):  # safeguarded Newton polish
        f, fx, fy = poly_eval(c, x, y)
        ok = jnp.abs(fy) > 1e-12
        step = jnp.where(ok, f / jnp.where(ok, fy, 1.0), 0.0)
        y = y - jnp.clip(step, -g, g)
    # the implicit derivative uses p_x, p_y of the last Newton step (one evaluation
    # fewer; the step moved y by at most the fit error)
    d_fit = dydu * dudx
    big = jnp.abs(fy) > 1e-6 * (jnp.abs(fx) + 1e-30)
    d_ift = -fx / jnp.where(big, fy, 1.0)
    dy = jnp.where(big, d_ift, d_fit)
    const = poly < 0
    return jnp.where(const, cval, y), jnp.where(const, 0.0, dy)


@jax.custom_jvp
def section_value(x, s, tab: SectionTable):
    """The section row `s` at base coordinate `x`; differentiable in `x` by the
    implicit function theorem (the table is data: no derivative w.r.t. it)."""
    return _section_impl(x, s, tab)[0]


@section_value.defjvp
def _section_jvp(primals, tangents):
    x, s, tab = primals
    y, dy = _section_impl(x, s, tab)
    return y, dy * tangents[0]


@jax.custom_jvp
def section_value_basis(x, s, tab: SectionTable, basis):
    """`section_value` with the cylinder's Chebyshev basis `(T, dT, du/dx)` at x
    precomputed (shared by the two bounds of a cell); same implicit derivative."""
    return _section_impl(x, s, tab, basis)[0]


@section_value_basis.defjvp
def _section_basis_jvp(primals, tangents):
    x, s, tab, basis = primals
    y, dy = _section_impl(x, s, tab, basis)
    return y, dy * tangents[0]


def pack_table(tab: SectionTable) -> SectionTable:
    """The table with its `packed` rows filled in (see `SectionTable`); host numpy
    (no eager JAX operations, which would each compile)."""
    cheb, poly = np.asarray(tab.cheb), np.asarray(tab.poly)
    S = cheb.shape[0]
    coef = np.asarray(tab.coeffs)[np.maximum(poly, 0)].reshape(S, -1)
    ab = np.asarray(tab.ab)
    extra = np.stack([np.asarray(tab.guard), poly.astype(cheb.dtype), np.asarray(tab.const),
                      ab[:, 0], ab[:, 1]], axis=1)
    packed = jnp.asarray(np.concatenate([cheb, coef, extra], axis=1), tab.cheb.dtype)
    return SectionTable(tab.poly, tab.const, tab.ab, tab.cheb, tab.guard, tab.coeffs, packed)


def cylinder_basis(x, a, b, n):
    """`(T, dT, du/dx)` of base coordinate x in the interval (a, b)."""
    u, dudx = u_of_x(x, a, b)
    T, dT = cheb_basis(u, n)
    return T, dT, dudx


@partial(jax.custom_jvp, nondiff_argnums=(2, 3, 4))
def section_value_row(x, row, n, dx, dy, basis):
    """`section_value` from the section's packed row (gathered by the caller, e.g. as
    part of a cell's row) and the cylinder's basis at x; same implicit derivative."""
    return _section_row(x, row, n, dx, dy, basis)[0]


@section_value_row.defjvp
def _section_row_jvp(n, dx, dy, primals, tangents):
    x, row, basis = primals
    y, dyx = _section_row(x, row, n, dx, dy, basis)
    return y, dyx * tangents[0]
