"""Smooth feedback over cylindrical algebraic decompositions (paper section V).

```python
import sympy
import jaxfield as jf
x, y = sympy.symbols("x y")
cad = jf.cad.decompose([x**2 + y**2 - 1, ((x - 2) / 2)**2 + (y - 2)**2 - 1],
                       ((-3, 5), (-3, 4)))
field = jf.cad.build_field(cad, goal=(4.5, -2.5))
v = jf.evaluate(field, points)          # (N, 2) unit vectors, NaN in obstacles
r = jf.rollout(field, starts, dt=0.02, steps=2000)
```

Free space is the open box minus the closed obstacles `{p(x, y) <= 0}`. With a box
of three intervals and obstacles in x, y, z (degree <= 2 in z with a constant
leading coefficient in z: spheres, ellipsoids, cylinders along x, y or z) the same
`decompose` / `build_field` build the 3-D decomposition (`CAD3`) and field
(`CADField3`).
`decompose` is host-side exact algebra (sympy, the `cad` extra); `build_field`
plans and packs; the field is a pytree evaluated by jitted, vmapped kernels.
See `docs/cad.md`. The submodules load on first use, so `import jaxfield` does
not need sympy.
"""

from __future__ import annotations

import importlib

from ._errors import (
    CADError as CADError,
    CADGoalError as CADGoalError,
    CADInputError as CADInputError,
)

_LAZY = {
    "CAD": "._decompose",
    "CADField": "._field", "rollout": "._field",
    "vector_at": "._field", "locate_point": "._field",
    "SectionTable": "._sections", "section_value": "._sections",
    "plot": "._plot",
    "check_field": "._check",
    "CAD3": "._decompose3", "CADField3": "._field3",
}

__all__ = ["CADError", "CADGoalError", "CADInputError", "decompose", "build_field", *_LAZY]


def _module(name: str, what: str):
    try:
        return importlib.import_module(name, __name__)
    except ImportError as e:  # sympy / mpmath missing
        raise ImportError(f"jaxfield.cad.{what} needs sympy: pip install 'jaxfield[cad]' "
                          f"({e})") from e


def __getattr__(name):
    if name in _LAZY:
        return getattr(_module(_LAZY[name], name), name)
    raise AttributeError(f"module 'jaxfield.cad' has no attribute {name!r}")


# The package's door: the 2-D and 3-D modules never import each other's
# constructors; these two functions pick one by the box's / the CAD's dimension.


def decompose(obstacles, box):
    """Cylindrical algebraic decomposition of `box` minus the obstacles `{p <= 0}`.

    Args:
        obstacles: sympy expressions in `x`, `y` (each meaning `expr <= 0`), or
            coefficient arrays `c[i, j]` of `x**i y**j` (rationals or floats, which are
            taken as the exact decimals they print as).
        box: `((xmin, xmax), (ymin, ymax))`.

    With a 3-interval box `((xmin, xmax), (ymin, ymax), (zmin, zmax))` and
    expressions in x, y, z this is the 3-D constructor (`_decompose3.decompose3`,
    returns a `CAD3`; obstacles of degree <= 2 in z, see `docs/cad.md`).

    Returns a `CAD` (host data). Not jitted; exact algebra in sympy (see
    `docs/cad.md`). Raises `CADInputError` naming the obstacle for non-polynomial,
    constant, non-squarefree (even-multiplicity factor), empty, zero-area or
    overflowing inputs.
    """
    if isinstance(box, (tuple, list)) and len(box) == 3:
        return _module("._decompose3", "decompose").decompose3(obstacles, box)
    return _module("._decompose", "decompose").decompose2(obstacles, box)


def build_field(cad, goal, *, goal_radius=None, alpha: float = 0.5, kappa: float = 1.0,
                n_cheb: int = 24, dtype=None):
    """The smooth feedback field on `cad` converging to `goal` (host: plan + pack).

    Args:
        cad: from `jaxfield.cad.decompose` (a 3-D `CAD3` gives a `CADField3`).
        goal: `(2,)` point in a free 2-cell (not on a critical line); `(3,)` in 3-D.
        goal_radius: radius of the ball where the field decays to 0 (default: a
            quarter of the goal's distance to its cell's boundary).
        alpha: window margin of the satisfaction functions (0 < alpha < 1).
        kappa: weight of the window/rest separation in the exit face's distances.
        n_cheb: Chebyshev coefficients per section.
        dtype: float dtype (default: float64 under `jax_enable_x64`, else float32).
    """
    kw = dict(goal_radius=goal_radius, alpha=alpha, kappa=kappa, n_cheb=n_cheb, dtype=dtype)
    if getattr(cad, "dim", 2) == 3:
        return _module("._field3", "build_field").build_field3(cad, goal, **kw)
    return _module("._field", "build_field").build_field2(cad, goal, **kw)


def __dir__():
    return sorted(__all__)
