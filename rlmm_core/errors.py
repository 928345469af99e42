"""The one user-error type: a mistake the user can fix, shown by every CLI as one line.

Each package names its own subclass (``PlannerUserError``, ``RobotError``, ``DatagenError``,
``TrainingError``) so that callers can tell where a mistake was found; the CLIs catch this
base, so no CLI needs to know the packages above it.
"""


class UserError(Exception):
    """A mistake the user can fix (bad flag, missing file, wrong format): shown as one line."""
