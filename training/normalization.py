"""Per-channel statistics of ``action_local`` for the flow policy's action normalisation.

Source, in order: the dataset's ``stats.json`` if it holds per-channel (9-value) ``mean`` and
``std`` of ``action_local`` (computed by the dataset tools over the split); otherwise one
streaming pass over the training split at pretrain start (float64 sums, population std over all
B x 50 rows). Either way the result is stored in the checkpoint as the flow policy's buffers and
the source is recorded in the checkpoint's ``meta.action_stats_source``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from training.configs import ACTION_DIM
from training.errors import TrainingError


def stats_from_json(dataset_dir: str | Path, split: str = "il") -> tuple[np.ndarray, np.ndarray] | None:
    """Per-channel (mean, std) of action_local from ``<dataset>/stats.json`` or None if absent.

    Accepts ``{"splits": {split: {"action_local": {...}}}}``, ``{"features": {"action_local": ...}}``
    or ``{"action_local": ...}``; only 9-value mean/std are used (a [50, 9] per-element table is
    ignored: row 0's base channels have std 0 there).
    """
    path = Path(dataset_dir) / "stats.json"
    if not path.is_file():
        return None
    try:
        stats = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise TrainingError(f"{path}: not valid JSON ({e})") from None
    for cand in (stats.get("splits", {}).get(split, {}), stats.get("features", {}), stats):
        entry = cand.get("action_local") if isinstance(cand, dict) else None
        if isinstance(entry, dict) and "mean" in entry and "std" in entry:
            mean = np.asarray(entry["mean"], dtype=np.float64)
            std = np.asarray(entry["std"], dtype=np.float64)
            if mean.shape == (ACTION_DIM,) and std.shape == (ACTION_DIM,):
                return mean, std
    return None


def streaming_stats(batches: Iterable[dict[str, torch.Tensor]]) -> tuple[np.ndarray, np.ndarray]:
    """One pass: per-channel mean and population std of ``action_local`` over all rows."""
    n = 0
    s1 = np.zeros(ACTION_DIM)
    s2 = np.zeros(ACTION_DIM)
    for batch in batches:
        a = batch["action_local"].detach().cpu().double().reshape(-1, ACTION_DIM).numpy()
        n += a.shape[0]
        s1 += a.sum(0)
        s2 += np.square(a).sum(0)
    if n == 0:
        raise TrainingError("the training split is empty: no action_local rows to compute statistics from")
    mean = s1 / n
    return mean, np.sqrt(np.maximum(s2 / n - mean**2, 0.0))
