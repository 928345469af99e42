"""Statistics of the expert chunks for the flow policy's action normalisation.

Per channel, in the start frame (``model.normalization = "channel"``, ``action_frame = "start"``,
the paper configuration): the dataset's ``stats.json`` if it holds per-channel (9-value) ``mean``
and ``std`` of ``action_local`` (computed by the dataset tools over the split). Any other choice
(the goal frame, per-waypoint [H, 9] statistics) or a dataset without them: one streaming pass
over the training split at pretrain start (float64 sums, population std). Either way the result
is stored in the checkpoint as the flow policy's buffers and the source is recorded in the
checkpoint's ``meta.action_stats_source``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from training.configs import ACTION_DIM
from training.errors import TrainingError

HEADING = 2  # the base heading theta in an action row [x, y, theta, q1..q6]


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


def streaming_stats(batches: Iterable[dict[str, torch.Tensor]], frame: str = "start",
                    per: str = "channel") -> tuple[np.ndarray, np.ndarray]:
    """One pass: mean and population std of ``action_local`` in the policy's ``frame`` ("goal":
    each chunk in the frame at its target, training/models/goal_frame.py), ``per`` "channel"
    ([9], over all rows and waypoints) or "waypoint" ([H, 9], over rows).

    Per waypoint, the heading's std is its spread *as an angle*: the smaller of the linear std
    and the circular std sqrt(-2 ln R), R the length of the mean unit vector. Why: the end of a
    goal-frame chunk has two headings 2 pi apart for one end pose (the base turned left or right
    to reach it), which make the linear std 2.7 rad where the pose spreads 0.85 rad; scaled by
    2.7, heading errors were cheap in the loss and the final end-effector error of sampled chunks
    was 0.41 m, against 0.21 m with the angular spread (BENCHMARKS.md, "Training that fits").
    """
    from training.models.goal_frame import GoalFrame

    n, s1, s2, cos_sum, sin_sum = 0, 0.0, 0.0, 0.0, 0.0  # sums broadcast to the first batch's shape
    for batch in batches:
        a = batch["action_local"].detach().cpu().double()
        if frame == "goal":
            a = GoalFrame(batch["obs_goal"].cpu()).chunk_in(a)
        a = (a.reshape(-1, ACTION_DIM) if per == "channel" else a).numpy()
        n += a.shape[0]
        s1 = s1 + a.sum(0)
        s2 = s2 + np.square(a).sum(0)
        cos_sum = cos_sum + np.cos(a[..., HEADING]).sum(0)
        sin_sum = sin_sum + np.sin(a[..., HEADING]).sum(0)
    if n == 0:
        raise TrainingError("the training split is empty: no action_local rows to compute statistics from")
    mean = s1 / n
    std = np.sqrt(np.maximum(s2 / n - mean**2, 0.0))
    if per == "waypoint":
        R = np.clip(np.hypot(cos_sum, sin_sum) / n, 1e-12, 1.0)
        std[:, HEADING] = np.minimum(std[:, HEADING], np.sqrt(-2.0 * np.log(R)))
    return mean, std
