"""A PyTorch ``IterableDataset`` over a dataset's Parquet shards.

Streams row groups (64 rows by default) so memory is bounded by the shuffle buffer plus
one row group, whatever the dataset's size; row groups are dealt to DataLoader workers
round-robin so each row is read by exactly one worker; a seeded shuffle of row-group order
and a row shuffle buffer give a different, reproducible order per epoch (``set_epoch``).
Yields the "Training batch" dicts of docs/ARCHITECTURE.md: tensors, plus ``episode_id`` and
``scene_id`` as Python lists of str aligned row for row with them (shuffled together).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from datagen.dataset.layout import FORMAT_VERSION
from datagen.dataset.manifest import major
from datagen.dataset.reader import load_manifest, open_parquet
from datagen.dataset.schema import column_to_numpy, row_schema
from datagen.errors import DatagenError
from training.data.transforms import action_to_local


class LoaderError(DatagenError):
    """A dataset the loader cannot serve (wrong format version, missing columns or split)."""


#: Row columns the full training batch is built from.
BATCH_COLUMNS = (
    "obs_points", "obs_types", "obs_state", "obs_goal_pos", "obs_goal_quat_wxyz", "obs_goal_points",
    "next_obs_points", "next_obs_types", "next_obs_state", "next_obs_goal_pos", "next_obs_goal_quat_wxyz",
    "next_obs_goal_points", "action", "reward", "done", "start_q", "target_goal_points", "target_pos", "target_quat_wxyz",
)
#: Id columns every batch carries (lists of str, not tensors), whatever ``columns`` is.
ID_COLUMNS = ("episode_id", "scene_id")


def make_batch(cols: dict[str, np.ndarray]) -> dict[str, torch.Tensor | list[str]]:
    """Row columns (numpy, [B, ...]) -> training-batch tensors; keys whose inputs were not
    read are left out. ``obs_goal`` is pos (3) + quat wxyz (4) + goal points (3G);
    ``episode_id`` and ``scene_id`` stay Python lists of str."""
    out: dict[str, torch.Tensor | list[str]] = {}
    for k in ID_COLUMNS:
        if k in cols:
            out[k] = [str(x) for x in cols[k]]

    def t(x, dt):  # writable, contiguous (a read-only Arrow-backed view is copied, else shared)
        return torch.from_numpy(np.require(x, dt, ["C", "W"]))

    for p in ("", "next_"):
        if f"{p}obs_points" in cols:
            out[f"{p}obs_points"] = t(cols[f"{p}obs_points"], np.float32)
        if f"{p}obs_types" in cols:
            out[f"{p}obs_types"] = torch.from_numpy(cols[f"{p}obs_types"].astype(np.int64))
        if f"{p}obs_state" in cols:
            out[f"{p}obs_state"] = t(cols[f"{p}obs_state"], np.float32)
        parts = [f"{p}obs_goal_pos", f"{p}obs_goal_quat_wxyz", f"{p}obs_goal_points"]
        if all(k in cols for k in parts):
            b = len(cols[parts[0]])
            goal = np.concatenate([cols[k].reshape(b, -1) for k in parts], axis=1).astype(np.float32)
            out[f"{p}obs_goal"] = torch.from_numpy(goal)
    if "action" in cols:
        a = t(cols["action"], np.float32)
        out["action"] = a
        out["action_local"] = action_to_local(a.double()).float()  # float64 math: exact row 0
    # the world target as stored (float64: the evaluation scores the same pose the labels did)
    for k, dt in (("reward", np.float32), ("done", np.float32), ("start_q", np.float32), ("target_goal_points", np.float32),
                  ("target_pos", np.float64), ("target_quat_wxyz", np.float64)):
        if k in cols:
            out[k] = t(cols[k], dt)
    return out


class ShardDataset(IterableDataset):
    """Batches of one split: ``ShardDataset(dir, "il", batch_size=256, shuffle_buffer=1024)``.

    Use with ``DataLoader(ds, batch_size=None, num_workers=k)``: batching happens here, so
    each worker builds whole batches from its own row groups.
    """

    def __init__(self, dataset_dir: str | Path, split: str, columns: Sequence[str] | None = None,
                 batch_size: int = 256, shuffle_buffer: int = 0, seed: int = 0, drop_last: bool = False):
        self.root = Path(dataset_dir)
        self.manifest = load_manifest(self.root)
        got = self.manifest["format_version"]
        if major(got) != major(FORMAT_VERSION):
            raise LoaderError(f"{self.root}: format version {got}; this loader reads {major(FORMAT_VERSION)}.x")
        if split not in self.manifest["splits"]:
            raise LoaderError(f"{self.root} has no split {split!r} (has {sorted(self.manifest['splits'])})")
        if batch_size < 1 or shuffle_buffer < 0:
            raise LoaderError(f"need batch_size >= 1 and shuffle_buffer >= 0, got {batch_size}, {shuffle_buffer}")
        self.columns = list(columns or BATCH_COLUMNS)
        self.columns += [c for c in ID_COLUMNS if c not in self.columns]
        self.dims = self.manifest["dims"]
        self.paths = [self.root / s["parquet"] for s in self.manifest["splits"][split]["shards"]]
        names = set(open_parquet(self.paths[0]).schema_arrow.names)
        missing = [c for c in self.columns if c not in names]
        if missing:
            raise LoaderError(f"{self.paths[0]} lacks columns {missing}")
        self.split, self.batch_size, self.shuffle_buffer, self.seed, self.drop_last = split, batch_size, shuffle_buffer, seed, drop_last
        self.epoch = 0
        self._units = [(i, g) for i, p in enumerate(self.paths) for g in range(open_parquet(p).num_row_groups)]
        self.num_rows = sum(s["rows"] for s in self.manifest["splits"][split]["shards"])

    def set_epoch(self, epoch: int) -> None:
        """Change the shuffle for the next iteration (same seed + epoch, same order)."""
        self.epoch = int(epoch)

    def _my_units(self) -> list[tuple[int, int]]:
        units = list(self._units)
        if self.shuffle_buffer:
            np.random.default_rng([self.seed, self.epoch]).shuffle(units)
        info = get_worker_info()
        return units if info is None else units[info.id::info.num_workers]

    def _row_groups(self) -> Iterator[dict[str, np.ndarray]]:
        schema = row_schema()
        files: dict[int, object] = {}
        for i, g in self._my_units():
            pf = files.setdefault(i, open_parquet(self.paths[i]))
            t = pf.read_row_group(g, columns=self.columns)
            yield {c: column_to_numpy(t.column(c), schema.column(c), self.dims) for c in self.columns}

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        info = get_worker_info()
        rng = np.random.default_rng([self.seed, self.epoch, 0 if info is None else info.id + 1])
        buf: dict[str, np.ndarray] | None = None
        for rg in self._row_groups():
            buf = rg if buf is None else {k: np.concatenate([buf[k], rg[k]]) for k in buf}
            n = len(buf[self.columns[0]])
            if self.shuffle_buffer:
                perm = rng.permutation(n)
                buf = {k: v[perm] for k, v in buf.items()}
            while n - self.batch_size >= self.shuffle_buffer and n >= self.batch_size:
                yield make_batch({k: v[:self.batch_size] for k, v in buf.items()})
                buf = {k: v[self.batch_size:] for k, v in buf.items()}
                n -= self.batch_size
        if buf is None:
            return
        n = len(buf[self.columns[0]])
        while n >= self.batch_size or (n > 0 and not self.drop_last):
            yield make_batch({k: v[:self.batch_size] for k, v in buf.items()})
            buf = {k: v[self.batch_size:] for k, v in buf.items()}
            n = len(buf[self.columns[0]])
