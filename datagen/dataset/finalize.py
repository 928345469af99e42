"""What needs all rows at once: reward normalization, statistics, counts, scene table,
card and manifest. Shared by ``DatasetWriter.finalize`` and ``datagen merge`` so that a
merged dataset is finished by exactly the code that finishes a generated one.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from datagen.dataset.layout import (CARD_PATH, DATA_DIR, MCAP_DIR, FORMAT_VERSION, MANIFEST_PATH, SCENES_PATH, SPLITS, STATS_PATH,
                                    atomic_path, cleanup_temp_files, list_shards, mcap_path, parquet_path, write_json)
from datagen.dataset.frames import action_to_local
from datagen.dataset.manifest import check_manifest, code_version, features, file_table
from datagen.dataset.reader import batch_source, read_table
from datagen.dataset.schema import Column, row_schema, scene_schema
from datagen.dataset.stats import QUANTILE_KEYS, QUANTILES, feature_stats
from datagen.errors import DatagenError
from datagen.rewards_norm import NORM_CLIP, NORM_EPS, REWARD_KEYS, REWARD_WEIGHTS, normalized_total, reward_stats

RAW_REWARD_COLUMNS = [f"reward_{k}_raw" for k in REWARD_KEYS]


def raw_rewards(paths: list[Path]) -> np.ndarray:
    """[R, 5] raw reward components of the given shards, in shard order."""
    parts = [np.stack([read_table(p, RAW_REWARD_COLUMNS).column(c).to_numpy() for c in RAW_REWARD_COLUMNS], axis=1)
             for p in paths]
    return np.concatenate(parts) if parts else np.zeros((0, len(REWARD_KEYS)))


def reward_normalization(shards: dict[str, list[Path]], split: str) -> dict:
    """mu_k, sigma_k over ``split`` (``datagen.rewards_norm.reward_stats``), as stored."""
    raw = raw_rewards(shards.get(split, []))
    if raw.shape[0] == 0:
        raise DatagenError(f"cannot normalize rewards: the {split!r} split has no rows")
    mu, sigma = reward_stats(raw)
    return {"split": split, "count": int(raw.shape[0]), "keys": list(REWARD_KEYS), "weights": REWARD_WEIGHTS.tolist(),
            "eps": NORM_EPS, "clip": NORM_CLIP, "mu": mu.tolist(), "sigma": sigma.tolist()}


def expected_reward(table: pa.Table, norm: dict) -> np.ndarray:
    """The ``reward`` column the normalization implies for these rows."""
    raw = np.stack([table.column(c).to_numpy() for c in RAW_REWARD_COLUMNS], axis=1)
    return normalized_total(raw, np.asarray(norm["mu"]), np.asarray(norm["sigma"]))


def _fill_rewards(path: Path, norm: dict, options) -> None:
    from datagen.dataset.writer import write_parquet

    table = read_table(path)
    want = expected_reward(table, norm)
    if np.array_equal(table.column("reward").to_numpy(), want):
        return  # finalize run twice: nothing to rewrite
    i = table.schema.get_field_index("reward")
    table = table.set_column(i, table.schema.field(i), pa.array(want, pa.float64()))
    write_parquet(path, table, options)


ACTION_LOCAL_DEFINITION = (
    "action_local = action_to_local(float64(action)) rounded to float32, as training.data.ShardDataset yields it: "
    "base x, y in the start robot frame relative to waypoint 0, theta relative to waypoint 0 (unwrapped), arm joints "
    "unchanged; per channel over all rows and all H waypoints (count = rows x H)")


def action_local_stats(paths: list[Path], dims: dict[str, int]) -> dict:
    """Per-channel (9) statistics of ``action_local`` over all rows and waypoints of the
    shards, exactly as for the stored columns (``stats.feature_stats``): what pretraining
    normalizes actions with (``training.normalization.stats_from_json`` reads ``mean`` and
    ``std`` from ``stats.json`` ``splits/<split>/action_local``)."""
    col = row_schema().column("action")
    derived = Column("action_local", "float32", col.shape, col.unit, ACTION_LOCAL_DEFINITION, col.group, channel_stats=True)

    def source(columns):
        for b in batch_source(paths, dims)(["action"]):
            yield {"action_local": action_to_local(b["action"].astype(np.float64)).astype(np.float32)}

    st = feature_stats(source, [derived])["action_local"]
    ch = st["channels"]
    out = {"definition": ACTION_LOCAL_DEFINITION, "channels": ["x", "y", "theta", "q1", "q2", "q3", "q4", "q5", "q6"],
           "count": ch[0]["count"]}
    for k in ("mean", "std", "min", "max", *QUANTILE_KEYS):
        out[k] = [c[k] for c in ch]
    return out


def dataset_stats(shards: dict[str, list[Path]], dims: dict[str, int], norm: dict) -> dict:
    """stats.json: per split, per numeric feature and per-channel ``action_local``; plus
    the reward normalization."""
    out = {"format_version": FORMAT_VERSION, "quantiles": list(QUANTILES),
           "method": "exact over all rows: population std (1/n); quantiles with numpy 'linear' interpolation; "
                     "tensor columns over all elements, and per last-dim channel where 'channels' is given; "
                     "splits/<split>/action_local: per action channel over all rows and waypoints",
           "reward_normalization": norm, "splits": {}}
    for split in SPLITS:
        if split in shards:
            st = feature_stats(batch_source(shards[split], dims), row_schema().columns)
            out["splits"][split] = {"rows": st["seed"]["count"], "features": st,
                                    "action_local": action_local_stats(shards[split], dims)}
    return out


def split_counts(paths: list[Path]) -> dict:
    """Rows, episodes, quality and defect counts, scenes and tasks of one split."""
    t = pa.concat_tables([read_table(p, ["episode_id", "scene_id", "task_id", "quality", "defects", "seed"]) for p in paths])
    defects = Counter(d for ds in t.column("defects").to_pylist() for d in ds)
    seeds = t.column("seed")
    return {"rows": t.num_rows, "episodes": len(set(t.column("episode_id").to_pylist())),
            "quality": dict(sorted(Counter(t.column("quality").to_pylist()).items())),
            "defects": dict(sorted(defects.items())), "scenes": len(set(t.column("scene_id").to_pylist())),
            "tasks": len(set(t.column("task_id").to_pylist())),
            "seeds": {"min": pc.min(seeds).as_py(), "max": pc.max(seeds).as_py(), "unique": len(pc.unique(seeds))}}


def write_scene_table(root: Path, scenes: list[dict], shards: dict[str, list[Path]]) -> None:
    """scenes.parquet with, per scene, the splits that have rows in it."""
    used: dict[str, set] = {}
    for split, paths in shards.items():
        for p in paths:
            for sid in set(read_table(p, ["scene_id"]).column("scene_id").to_pylist()):
                used.setdefault(sid, set()).add(split)
    rows = []
    for s in sorted(scenes, key=lambda s: s["scene_id"]):
        rows.append({"scene_id": s["scene_id"], "kind": str(s.get("kind", "")), "seed": int(s.get("seed", -1)),
                     "bounds": np.asarray(s["bounds"], np.float64),
                     "splits": [x for x in SPLITS if x in used.get(s["scene_id"], ())],
                     "boxes": np.asarray(s.get("boxes", []), np.float64).reshape(-1, 7),
                     "info_json": str(s.get("info_json", "{}"))})
    from datagen.dataset.schema import rows_to_table

    table = rows_to_table(rows, {}, scene_schema()) if rows else scene_schema().arrow_schema({}).empty_table()
    with atomic_path(root / SCENES_PATH) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def finalize_dataset(root: Path, *, config: dict, robot: dict, seeds: dict, dims: dict[str, int], scenes: list[dict],
                     options, reward_split: str = "rl", merged_from: list[dict] | None = None, labels: dict | None = None) -> dict:
    """Finish the dataset at ``root`` from the shards on disk; returns the manifest."""
    from datagen.dataset.card import render_card

    root = Path(root)
    (root / MANIFEST_PATH).unlink(missing_ok=True)
    cleanup_temp_files(root)
    shards: dict[str, list[Path]] = {}
    entries: dict[str, list[dict]] = {}
    for split in SPLITS:
        idx = list_shards(root, split)
        if options.write_mcap:
            orphans = sorted(set(list_shards(root, split, "mcap")) ^ set(idx))
            if orphans:
                raise DatagenError(f"split {split}: shards {orphans} lack their Parquet or MCAP twin (re-run their work units)")
        if idx:
            shards[split] = [root / parquet_path(split, i) for i in idx]
            entries[split] = [{"index": i, "parquet": parquet_path(split, i),
                               "mcap": mcap_path(split, i) if options.write_mcap else None,
                               "rows": pq.ParquetFile(root / parquet_path(split, i)).metadata.num_rows} for i in idx]
    if not shards:
        raise DatagenError(f"{root} has no shards to finalize")
    ids = [e for paths in shards.values() for p in paths for e in read_table(p, ["episode_id"]).column("episode_id").to_pylist()]
    if len(set(ids)) != len(ids):
        dup = next(e for e, n in Counter(ids).items() if n > 1)
        raise DatagenError(f"episode_id {dup!r} appears more than once across shards")
    norm = reward_normalization(shards, reward_split)
    for paths in shards.values():
        for p in paths:
            _fill_rewards(p, norm, options)
    stats = dataset_stats(shards, dims, norm)
    write_json(root / STATS_PATH, stats)
    write_scene_table(root, scenes, shards)
    splits = {s: dict(split_counts(shards[s]), shards=entries[s]) for s in shards}
    manifest = {
        "format_version": FORMAT_VERSION, "robot": robot, "config": config, "code_version": code_version(),
        "seeds": seeds, "dims": dims, "conventions": dict(row_schema().header["conventions"], storage=row_schema().header["storage"]),
        "splits": splits, "features": features(dims), "reward_normalization": norm,
        "scene_table": {"path": SCENES_PATH, "count": len(scenes)}, "stats_path": STATS_PATH, "card_path": CARD_PATH,
    }
    if labels is not None:  # the label rule, its parameters and the robot geometry (planner.quality)
        manifest["labels"] = labels
    if merged_from is not None:
        manifest["merged_from"] = merged_from
    with atomic_path(root / CARD_PATH) as tmp:
        shard_bytes = sum(p.stat().st_size for d in (DATA_DIR, MCAP_DIR) for p in (root / d).rglob("shard-*"))
        tmp.write_text(render_card(manifest, stats, shard_bytes))
    manifest["files"] = file_table(root)
    problems = check_manifest(manifest)
    if problems:  # a bug in this module, not a user mistake
        raise RuntimeError(f"manifest does not match its schema: {problems[0]}")
    write_json(root / MANIFEST_PATH, manifest)
    return manifest
