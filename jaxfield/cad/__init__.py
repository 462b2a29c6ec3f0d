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
    "CAD": "._decompose", "decompose": "._decompose",
    "CADField": "._field", "build_field": "._field", "rollout": "._field",
    "vector_at": "._field", "locate_point": "._field",
    "SectionTable": "._sections", "section_value": "._sections",
    "plot": "._plot",
    "check_field": "._check",
    "CAD3": "._decompose3", "CADField3": "._field3",
}

__all__ = ["CADError", "CADGoalError", "CADInputError", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        try:
            mod = importlib.import_module(_LAZY[name], __name__)
        except ImportError as e:  # sympy / mpmath missing
            raise ImportError(f"jaxfield.cad.{name} needs sympy: pip install 'jaxfield[cad]' "
                              f"({e})") from e
        return getattr(mod, name)
    raise AttributeError(f"module 'jaxfield.cad' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
