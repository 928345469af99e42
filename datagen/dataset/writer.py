"""Writing a dataset: one call per shard, then ``finalize``.

The generator calls ``write_shard`` once per work unit; each call replaces the shard's
Parquet and MCAP atomically, so a killed run leaves whole shards or none, and re-running a
work unit rewrites the same files instead of adding rows. ``finalize`` computes what needs
all rows (reward normalization over the ``rl`` split, statistics, counts), writes the
scene table, ``stats.json`` and the card, and the manifest last.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from datagen.dataset.layout import MANIFEST_PATH, SPLITS, atomic_path, mcap_path, parquet_path, read_json, write_json
from datagen.dataset.mcap_writer import MCAP_SCENE_POINTS, SphereModel, write_mcap
from datagen.dataset.schema import column_to_numpy, row_schema, rows_to_table, table_problems
from datagen.errors import DatagenError

PROGRESS_PATH = ".writer.json"  # identity of an unfinished dataset (hidden: not part of the dataset)


@dataclass(frozen=True)
class WriteOptions:
    """Parquet layout: 64 rows per row group (~5 MB at N = 2816) streams well and keeps a
    loader's memory small; at most 2048 rows (~150 MB) per shard. zstd level 3: higher
    levels gain < 0.3 % on the (noisy float32) point clouds and write far slower
    (benchmarks/results/dataset.md). ``mcap_scene_points``: scene points shown per
    observation in the MCAP (0: all; the Parquet always holds all)."""

    row_group_rows: int = 64
    max_shard_rows: int = 2048
    compression_level: int = 3
    write_mcap: bool = True
    mcap_scene_points: int = MCAP_SCENE_POINTS

    def __post_init__(self):
        if not (1 <= self.row_group_rows <= self.max_shard_rows):
            raise DatagenError(f"need 1 <= row_group_rows ({self.row_group_rows}) <= max_shard_rows ({self.max_shard_rows})")
        if not 1 <= self.compression_level <= 22:
            raise DatagenError(f"zstd compression_level must be 1..22, got {self.compression_level}")
        if self.mcap_scene_points < 0:
            raise DatagenError(f"mcap_scene_points must be >= 0 (0: all), got {self.mcap_scene_points}")


def write_parquet(path: Path, table: pa.Table, options: WriteOptions) -> None:
    """Atomic Parquet write with the dataset's encodings: zstd everywhere, dictionary
    encoding for strings only, BYTE_STREAM_SPLIT for floats (a third smaller for points)."""
    schema = row_schema()
    floats = [c.name for c in schema.columns if c.dtype in ("float32", "float64")]
    strings = [c.name for c in schema.columns if c.dtype in ("string", "list<string>")]
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", compression_level=options.compression_level,
                       row_group_size=options.row_group_rows, use_dictionary=strings,
                       use_byte_stream_split=floats, write_statistics=[c for c in schema.names if c not in floats
                                                                      or not schema.column(c).shape])


def check_rows_table(table: pa.Table, split: str, dims: dict[str, int]) -> None:
    """Rules a shard must meet before it is written (the validator checks them again)."""
    problems = table_problems(table, dims)
    if problems:
        raise DatagenError(f"shard of split {split}: {problems[0]}")
    splits = set(table.column("split").to_pylist())
    if splits - {split}:
        raise DatagenError(f"rows of split {sorted(splits - {split})} given for a shard of split {split!r}")
    schema = row_schema()
    a0 = column_to_numpy(table.column("action"), schema.column("action"), dims)[:, 0]
    q0 = column_to_numpy(table.column("start_q"), schema.column("start_q"), dims).astype(np.float32)
    bad = np.flatnonzero(~np.all(a0 == q0, axis=1))
    if bad.size:
        eid = table.column("episode_id")[int(bad[0])].as_py()
        raise DatagenError(f"episode {eid}: first waypoint differs from float32(start_q)")
    ids = table.column("episode_id").to_pylist()
    if len(set(ids)) != len(ids):
        raise DatagenError(f"shard of split {split}: duplicate episode_id")


class DatasetWriter:
    """Writes one dataset directory.

    ``config`` is the full generator configuration (JSON-serializable), ``robot_info`` what
    ``manifest.robot_info_from_file`` returns, ``scenes`` the scene-table entries (dicts with
    ``scene_id``, ``kind``, ``bounds`` [2, 3], optional ``seed``, ``boxes`` [B, 7] of centre,
    size, yaw, ``triangles`` [T, 3, 3] for the MCAP only, ``info_json``), ``dims`` the
    H/N/G the rows have, ``spheres`` what the MCAP needs to draw the robot.

    Re-opening a directory that holds an unfinished or finished dataset of the same
    configuration resumes it; of another configuration is an error.
    """

    def __init__(self, out_dir: str | Path, config: dict, robot_info: dict, scenes: Sequence[dict], *,
                 dims: dict[str, int] | None = None, seeds: dict | None = None, spheres: SphereModel | None = None,
                 options: WriteOptions | None = None, labels: dict | None = None):
        self.root = Path(out_dir)
        self.labels = labels  # the manifest's ``labels`` (planner.quality.labels_manifest_entry), if known
        self.config, self.robot_info = config, dict(robot_info)
        self.dims = dict(row_schema().default_dims(), **(dims or {}))
        self.seeds = dict(seeds or {})
        self.spheres, self.options = spheres, options or WriteOptions()
        self.scenes = {s["scene_id"]: dict(s) for s in scenes}
        if len(self.scenes) != len(scenes):
            raise DatagenError("scene ids must be unique")
        for k in ("name", "version", "sha256"):
            if k not in self.robot_info:
                raise DatagenError(f"robot_info lacks {k!r} (use datagen.dataset.manifest.robot_info_from_file)")
        try:
            ident = json.loads(json.dumps({"config": config, "robot_sha256": self.robot_info["sha256"], "dims": self.dims},
                                          sort_keys=True, allow_nan=False))
        except (TypeError, ValueError) as e:
            raise DatagenError(f"config must be JSON-serializable: {e}") from None
        self._check_identity(ident)
        self._ident = ident

    def _check_identity(self, ident: dict) -> None:
        for name in (PROGRESS_PATH, MANIFEST_PATH):
            p = self.root / name
            if p.exists():
                old = read_json(p)
                old_ident = old if name == PROGRESS_PATH else {"config": old.get("config"), "dims": old.get("dims"),
                                                               "robot_sha256": old.get("robot", {}).get("sha256")}
                if old_ident != ident:
                    raise DatagenError(f"{self.root} holds a dataset made with another configuration, robot or dims; "
                                       "use a new output directory")
                return
        if self.root.exists() and any(self.root.iterdir()):
            raise DatagenError(f"{self.root} exists and is not a dataset of this writer; use a new output directory")

    def begin(self) -> None:
        """Mark the dataset as being written (before the first shard; again is harmless):
        a finished dataset loses its manifest, and the progress file records whose data
        this is, so other writers of the same run (one per split, in other processes) and a
        resumed run recognize it."""
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / MANIFEST_PATH).unlink(missing_ok=True)  # changing data: no longer a finished dataset
        if not (self.root / PROGRESS_PATH).exists():
            write_json(self.root / PROGRESS_PATH, self._ident)

    def write_shard(self, split: str, shard_index: int, rows: list[dict[str, Any]] | pa.Table,
                    sphere_centers: Sequence[np.ndarray] | None = None) -> int:
        """Write (or rewrite, idempotently) shard ``shard_index`` of ``split``; returns its rows.

        ``sphere_centers`` ([H, S, 3] world, one per row) overrides ``spheres.centers``.
        The row's ``reward`` is a placeholder until ``finalize`` fills the normalized total.
        """
        if split not in SPLITS:
            raise DatagenError(f"unknown split {split!r} (expected one of {list(SPLITS)})")
        if not isinstance(shard_index, int) or not 0 <= shard_index <= 99999:
            raise DatagenError(f"shard_index must be an int in 0..99999, got {shard_index!r}")
        table = rows if isinstance(rows, pa.Table) else rows_to_table(rows, self.dims)
        if table.num_rows == 0:
            raise DatagenError(f"shard {shard_index} of split {split} has no rows")
        if table.num_rows > self.options.max_shard_rows:
            raise DatagenError(f"shard of {table.num_rows} rows exceeds max_shard_rows={self.options.max_shard_rows}")
        if isinstance(rows, pa.Table):
            table = table.select(row_schema().names).cast(row_schema().arrow_schema(self.dims))
        check_rows_table(table, split, self.dims)
        unknown = sorted(set(table.column("scene_id").to_pylist()) - set(self.scenes))
        if unknown:
            raise DatagenError(f"rows refer to scenes not in the scene table: {unknown[:5]}")
        if sphere_centers is not None and (self.spheres is None or len(sphere_centers) != table.num_rows):
            raise DatagenError("sphere_centers needs spheres= (for the radii) and one [H, S, 3] array per row")
        self.begin()
        write_parquet(self.root / parquet_path(split, shard_index), table, self.options)
        if self.options.write_mcap:
            write_mcap(self.root / mcap_path(split, shard_index), table, self.scenes, self.dims,
                       f"{split}/{shard_index:05d}", self.spheres, sphere_centers, scene_points=self.options.mcap_scene_points)
        return table.num_rows

    def finalize(self, reward_stats_split: str = "rl") -> dict:
        """Fill the normalized rewards, write statistics, scene table, card and manifest."""
        from datagen.dataset.finalize import finalize_dataset

        manifest = finalize_dataset(self.root, config=self.config, robot=self.robot_info, seeds=self.seeds,
                                    dims=self.dims, scenes=list(self.scenes.values()), options=self.options,
                                    reward_split=reward_stats_split, labels=self.labels)
        (self.root / PROGRESS_PATH).unlink(missing_ok=True)
        return manifest
