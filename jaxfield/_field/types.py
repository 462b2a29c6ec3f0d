"""The Field pytree: padded geometry, tunable parameters, host-side metadata.

Padding contract (C cells, F face slots per cell, d dimensions):

* a padded face slot `j >= F_c` of cell `c` has `face_mask[c, j] = False`,
  `normals[c, j] = 0`, `offsets[c, j] = 1` (so `normals @ x - offsets = -1`:
  never the binding face), `face_weight[c, j] = 0`, `neighbor[c, j] = -1`
  and `face_slot[c, j] = 0` (a valid index whose value is never selected);
* `grid_cells` rows are padded with -1 after the real candidates;
* outputs for points outside the free space, or in cells not connected to the
  goal, are NaN rows (vectors) and -1 (cell ids).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field as dc_field
from typing import Any

import numpy as np
import jax
import jax.numpy as jnp

__all__ = ["FieldGeometry", "FieldParams", "Field", "FieldInfo", "CELL_INTERMEDIATE", "CELL_GOAL",
           "CELL_UNREACHABLE", "CELL_CONSTANT"]

CELL_INTERMEDIATE = 0
CELL_GOAL = 1
CELL_UNREACHABLE = -1
CELL_CONSTANT = 2  # an intermediate cell whose cell field is a constant vector


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FieldGeometry:
    """Fixed geometry of a packed field (device arrays; see the module docstring).

    Attributes:
        normals: `(C, F, d)` unit outward face normals.
        offsets: `(C, F)` with `normals @ x <= offsets` inside the cell.
        face_mask: `(C, F)` bool, real face (True) or padding.
        face_weight: `(C, F)` scale of the face distance: 1 in intermediate cells,
            `1 / (offset - normal . goal)` in the goal cell (so the regions of
            influence there are the cones from the goal over each face), 0 padded.
        neighbor: `(C, F)` int32 cell across each face, -1 on the boundary.
        face_corner: `(C, F)` bool, the face's first vertex lies on the free
            space's boundary (an end of a face with no cell across; 2-D, False in
            other dimensions): the segment walk refuses to pass a door within
            its margin of such a corner.
        face_slot: `(C, F)` int32 row of `FieldParams.face_vectors` used by each
            face; the two cells of a face the plan crosses share one row.
        exit_face: `(C,)` int32 exit face, -1 for the goal cell and unreachable cells.
        cell_kind: `(C,)` int32: 0 intermediate (cell field `unit(p - x)`), 2
            intermediate with a constant cell field (`FieldParams.attractor`'s row
            is then its direction), 1 goal cell, -1 unreachable.
        goal: `(d,)` goal point.
        goal_radius: `()` radius of the ball around the goal where the field decays to 0.
        locate_tol: `()` slack allowed when testing that a point lies in a cell.
        grid_lo: `(d,)` lower corner of the point-location grid.
        grid_inv_h: `(d,)` inverse bucket size per axis.
        grid_shape: `(d,)` int32 buckets per axis.
        grid_strides: `(d,)` int32 row-major strides of the bucket index.
        grid_cells: `(B, K0)` int32 candidate cells per bucket, largest shared
            area first, -1 padded.
        grid_overflow: `(B, K1)` int32 further candidates of the few crowded
            buckets, searched only for points the first K0 missed; -1 padded.
        grid_edges: `(d, M)` interior bucket boundaries per axis of a grid with
            breakpoints from the data (rectilinear complexes: box worlds), +inf
            padded; `(d, 0)` for a uniform grid (`grid_lo`, `grid_inv_h`).
    """

    normals: jax.Array
    offsets: jax.Array
    face_mask: jax.Array
    face_weight: jax.Array
    neighbor: jax.Array
    face_corner: jax.Array
    face_slot: jax.Array
    exit_face: jax.Array
    cell_kind: jax.Array
    goal: jax.Array
    goal_radius: jax.Array
    locate_tol: jax.Array
    grid_lo: jax.Array
    grid_inv_h: jax.Array
    grid_shape: jax.Array
    grid_strides: jax.Array
    grid_cells: jax.Array
    grid_overflow: jax.Array
    grid_edges: jax.Array

    @property
    def n_cells(self) -> int:
        """Cell rows of the arrays, padding included (`Field.n_cells` is the real count)."""
        return self.normals.shape[0]

    @property
    def max_faces(self) -> int:
        return self.normals.shape[1]

    @property
    def dim(self) -> int:
        return self.normals.shape[2]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FieldParams:
    """What tuning may move: the leaves `jax.grad` and optax see.

    Attributes:
        attractor: `(C, d)` the point p of each intermediate cell's field
            `unit(p - x)`; for a cell of kind 2 (constant cell field) the field's
            direction; the goal cell's row is unused (its field aims at the goal).
        face_vectors: `(S, d)` constant face vector fields, one row per face slot.
    """

    attractor: jax.Array
    face_vectors: jax.Array


@dataclass(frozen=True, eq=False)
class FieldInfo:
    """Host-side metadata: never traced, part of the `Field` pytree's structure.

    Two FieldInfo compare equal when they describe the same complex and plan
    objects (a tuned field, or one with new parameters, keeps its info): a function
    jitted over a whole `Field` may read the info while tracing (a loss reading the
    map's boundary), so a field of another map must not reuse its trace. The
    evaluators and the rollout are jitted over the arrays alone (`Field.arrays`), so
    every field of the same array shapes shares their compiled code."""

    complex: Any = None
    plan: Any = None
    environment: Any = None
    bounds: Any = None
    build_seconds: dict = dc_field(default_factory=dict)
    options: dict = dc_field(default_factory=dict)
    #: `(d,)` float64 origin of the field's own frame (see `Field.origin`), or None
    origin: Any = None

    def _key(self):
        return (id(self.complex), id(self.plan), None if self.origin is None else
                tuple(np.asarray(self.origin).tolist()))

    def __eq__(self, other):
        return isinstance(other, FieldInfo) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Field:
    """A packed smooth feedback field: an immutable pytree.

    `geometry` and `params` are pytrees of arrays; `info` is static host metadata
    (the complex, the plan, the environment, build timings) for plotting and
    reporting. Use `dataclasses.replace(field, params=new_params)` to swap
    parameters (what tuning does).
    """

    geometry: FieldGeometry
    params: FieldParams
    info: FieldInfo = dc_field(default_factory=FieldInfo, metadata=dict(static=True))

    @property
    def dim(self) -> int:
        return self.geometry.dim

    @property
    def n_cells(self) -> int:
        """The cells of the decomposition (the packed arrays may hold padding rows)."""
        cx = self.info.complex
        return self.geometry.n_cells if cx is None else cx.n_cells

    def arrays(self) -> "Field":
        """This field with empty host metadata: what the jitted evaluators and the
        rollout trace, so that fields of different maps with the same (bucketed)
        array shapes share compiled code."""
        return Field(geometry=self.geometry, params=self.params, info=_BARE)

    @property
    def goal(self):
        """The goal in the user's coordinates (float64 NumPy when the field has an origin)."""
        if self.info.origin is None:
            return self.geometry.goal
        plan = self.info.plan
        return (np.asarray(plan.goal, np.float64) if plan is not None
                else np.asarray(self.geometry.goal, np.float64) + self.info.origin)

    @property
    def origin(self) -> np.ndarray:
        """`(d,)` float64: the device arrays are in the frame `x - origin`.

        Zero for maps near the coordinate origin. For a map far from it (e.g. in
        UTM metres, where float32 resolves only 0.5 m) packing picks the centre of
        the map's box, so the field keeps its precision in float32; every public
        function takes and returns the user's coordinates and shifts on the host in
        float64. The parameters (`params.attractor`) and `geometry` are in the
        field's frame."""
        o = self.info.origin
        return np.zeros(self.dim) if o is None else np.asarray(o, np.float64)

    @property
    def dtype(self):
        return self.geometry.normals.dtype

    def replace(self, **changes) -> "Field":
        return dataclasses.replace(self, **changes)

    def with_faces(self, closed=(), opened=()) -> "Field":
        """Close/open faces `(cell, face)` between cells and replan, keeping the
        decomposition (host side). See `jaxfield.with_faces`."""
        return _upper("with_faces")(self, closed=closed, opened=opened)

    def with_goal(self, goal, *, goal_radius=None) -> "Field":
        """The field of the same decomposition for another goal: replanned and
        re-parameterised, a goal cell cut only where the goal lies on or near a
        face (host side). See `jaxfield.with_goal`."""
        return _upper("with_goal")(self, goal, goal_radius=goal_radius)


_BARE = FieldInfo()


# Methods of `Field` implemented by higher layers (changing environments need the
# plan, the parameters and the checks, which all sit above this module). Those
# layers register their functions here when they are imported, so this module
# never imports upwards; `import jaxfield` imports them all.
_UPPER: dict[str, Any] = {}


def register_method(name: str, fn) -> None:
    """Make `fn` the implementation of `Field.<name>` (called by higher layers)."""
    _UPPER[name] = fn


def _upper(name: str):
    try:
        return _UPPER[name]
    except KeyError:
        raise RuntimeError(f"Field.{name} is implemented by jaxfield's higher layers; "
                           "import jaxfield first") from None


def float_dtype():
    """The default JAX float dtype: float64 when `jax_enable_x64` is on, else float32."""
    return jnp.zeros((), dtype=float).dtype
