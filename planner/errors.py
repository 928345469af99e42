"""Errors the planner commands turn into one-line messages."""

from rlmm_core.errors import UserError


class PlannerUserError(UserError):
    """Bad input to the planner (a task, a scene id, a configuration)."""
