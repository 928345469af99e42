"""Training-side user errors: one clear line from the CLI (see ``rlmm_core.cli``)."""

from __future__ import annotations

from rlmm_core.errors import UserError


class TrainingError(UserError):
    """A mistake the user can fix: bad config key, wrong dataset, missing checkpoint."""


class ConfigError(TrainingError):
    """A TOML run configuration that does not match the typed config."""


class CheckpointError(TrainingError):
    """A checkpoint that is missing, of the wrong kind, or not written by this code."""
