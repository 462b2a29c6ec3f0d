"""Errors of the CAD pipeline (all `jaxfield.JaxfieldError`, hence `ValueError`)."""

from __future__ import annotations

from .._errors import GoalError, JaxfieldError

__all__ = ["CADError", "CADInputError", "CADGoalError"]


class CADError(JaxfieldError):
    """The cylindrical algebraic decomposition or its field could not be built."""


class CADInputError(CADError):
    """Obstacles or box are unusable: not polynomials, degenerate, not squarefree,
    unbounded or overflowing the box; the message names the obstacle."""


class CADGoalError(CADError, GoalError):
    """The goal is outside the box, inside an obstacle or on a critical line."""
