"""One exception hierarchy for everything jaxfield refuses.

Every class derives from `JaxfieldError` and from `ValueError` (bad input is a
value problem), so `except ValueError` in user code keeps working.
"""

from __future__ import annotations

__all__ = [
    "JaxfieldError",
    "EnvironmentError",
    "InvalidGeometryError",
    "SelfIntersectionError",
    "NonFiniteCoordinateError",
    "EmptyFreeSpaceError",
    "GoalError",
    "StartError",
    "EnvironmentFormatError",
    "DecompositionError",
    "PlanError",
    "FieldFileError",
    "UnreachableCellsWarning",
    "CoordinatePrecisionWarning",
]


class JaxfieldError(ValueError):
    """Base class of every error jaxfield raises on purpose."""


class EnvironmentError(JaxfieldError):  # noqa: A001 - the public name the API promises
    """The environment (free space, goal, starts or file) is unusable."""


class InvalidGeometryError(EnvironmentError):
    """A ring or polygon is not a valid simple polygon (too few points, zero area...)."""


class SelfIntersectionError(InvalidGeometryError):
    """A ring crosses or touches itself; the message names the location."""


class NonFiniteCoordinateError(EnvironmentError):
    """A coordinate is NaN or infinite."""


class EmptyFreeSpaceError(EnvironmentError):
    """Nothing is left of the free space (after removing obstacles or inflating)."""


class GoalError(EnvironmentError):
    """The goal is missing, outside the free space or on its boundary."""


class StartError(EnvironmentError):
    """A start is outside the free space or in another connected component than the goal."""


class EnvironmentFormatError(EnvironmentError):
    """A map file cannot be read (unknown suffix, bad JSON/WKT, unknown role...)."""


class DecompositionError(JaxfieldError):
    """The free space could not be split into a face-to-face complex of convex cells."""


class PlanError(JaxfieldError):
    """No discrete plan to the goal exists (e.g. the goal is in no cell)."""


class FieldFileError(JaxfieldError):
    """A saved field file is corrupt or of another format version."""


class UnreachableCellsWarning(UserWarning):
    """Some cells are not connected to the goal; the field is NaN there."""


class CoordinatePrecisionWarning(UserWarning):
    """Points reached jaxfield in a float dtype that cannot resolve them at the
    field's coordinates (e.g. float32 points of a map 5e6 from the origin, whose
    resolution there is 0.5): pass them as float64 NumPy arrays, which are shifted
    to the field's origin before casting."""
