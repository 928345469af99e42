"""Batch sources over a dataset split, through the loader of ``training.data`` (not re-implemented).

A batch source is ``epoch -> iterable of batch dicts``; the training loops take one, so tests
feed synthetic batches and the commands feed ``ShardDataset`` (which raises a clear error for a
wrong format version, a missing split or missing columns).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import torch

from training.errors import TrainingError

BatchSource = Callable[[int], Iterable[dict[str, torch.Tensor]]]


def open_split(dataset: str | Path, split: str, batch_size: int, *, shuffle: bool, seed: int = 0):
    """(ShardDataset, BatchSource) for ``split``; a shuffle buffer of 4 batches when ``shuffle``."""
    from training.data import ShardDataset

    if not Path(dataset).is_dir():
        raise TrainingError(f"dataset directory not found: {dataset}")
    ds = ShardDataset(dataset, split, batch_size=batch_size, shuffle_buffer=4 * batch_size if shuffle else 0, seed=seed)

    def batches(epoch: int) -> Iterable[dict[str, torch.Tensor]]:
        ds.set_epoch(epoch)
        return iter(ds)

    return ds, batches
