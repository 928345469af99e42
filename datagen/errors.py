"""Errors the datagen commands turn into one-line messages."""

from rlmm_core.errors import UserError


class DatagenError(UserError):
    """Bad input to a datagen command (a scene file, a dataset, a config)."""
