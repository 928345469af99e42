"""``datagen merge``: one dataset from several compatible ones.

Nothing is averaged from the inputs' statistics: the shards are copied (renumbered, and
re-keyed if ids collide; inputs that share a task, the same scene, start and target, are
refused, since re-keying would hide the duplicate), then the merged dataset is finished
by the same code as a generated one (the inputs' ``scenes/`` geometry copied along), so statistics, counts and the reward normalization over the merged ``rl``
split are recomputed exactly from the rows. The output appears atomically (built beside
it, then renamed).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa

from datagen.dataset.finalize import finalize_dataset
from datagen.dataset.layout import (FORMAT_VERSION, MANIFEST_PATH, SCENE_STORE_DIR, SCENES_PATH, SPLITS, mcap_path, parquet_path,
                                    sha256_file)
from datagen.dataset.manifest import major
from datagen.dataset.reader import load_manifest, read_table
from datagen.dataset.schema import row_schema
from datagen.dataset.validate import split_problems
from datagen.dataset.writer import WriteOptions, write_parquet
from datagen.errors import DatagenError

ID_COLUMNS = ("episode_id", "task_id")
#: What makes two rows the same task, whatever their ids: the scene, the start, the target.
TASK_COLUMNS = ("start_q", "target_pos", "target_quat_wxyz")


def _check_compatible(manifests: list[dict], paths: list[Path]) -> None:
    ref = manifests[0]
    for m, p in zip(manifests, paths):
        if major(m["format_version"]) != major(FORMAT_VERSION):
            raise DatagenError(f"{p}: format version {m['format_version']}, this code merges {major(FORMAT_VERSION)}.x")
        if m["robot"]["sha256"] != ref["robot"]["sha256"]:
            raise DatagenError(f"{p}: made with robot {m['robot']['name']} v{m['robot']['version']} "
                               f"(sha256 {m['robot']['sha256'][:12]}), {paths[0]} with another robot file")
        if m["dims"] != ref["dims"]:
            raise DatagenError(f"{p}: dims {m['dims']} differ from {paths[0]}'s {ref['dims']}")
        if m["reward_normalization"]["split"] != ref["reward_normalization"]["split"]:
            raise DatagenError(f"{p}: rewards normalized over another split")


def _scenes(paths: list[Path]) -> list[dict]:
    merged: dict[str, dict] = {}
    for p in paths:
        for s in read_table(p / SCENES_PATH).to_pylist():
            s.pop("splits")
            if s["scene_id"] in merged and merged[s["scene_id"]] != s:
                raise DatagenError(f"scene {s['scene_id']!r} differs between inputs (same id, other geometry)")
            merged[s["scene_id"]] = s
    return list(merged.values())


def _scene_dir_digest(d: Path) -> dict[str, str]:
    return {f.relative_to(d).as_posix(): sha256_file(f) for f in sorted(d.rglob("*")) if f.is_file()}


def _copy_scene_store(paths: list[Path], scene_ids: list[str], dst: Path) -> None:
    """``scenes/<id>/`` of every scene into ``dst``: the geometry the rows were labelled on
    (``training evaluate`` and ``validate`` read it). A scene in several inputs must be the
    same bytes; a scene no input has geometry for stops the merge (the result could not be
    evaluated or re-checked)."""
    for sid in scene_ids:
        have = [p / SCENE_STORE_DIR / sid for p in paths if (p / SCENE_STORE_DIR / sid / "scene.json").is_file()]
        if not have:
            raise DatagenError(f"scene {sid!r}: no input has its geometry ({SCENE_STORE_DIR}/{sid}/); "
                               "datasets made before scenes were stored cannot be merged")
        ref = _scene_dir_digest(have[0])
        for other in have[1:]:
            if _scene_dir_digest(other) != ref:
                raise DatagenError(f"scene {sid!r}: {have[0]} and {other} differ (same id, other geometry)")
        shutil.copytree(have[0], dst / SCENE_STORE_DIR / sid)


def _needs_rekey(paths: list[Path], manifests: list[dict]) -> bool:
    seen: dict[str, set] = {c: set() for c in ID_COLUMNS}
    for p, m in zip(paths, manifests):
        mine: dict[str, set] = {c: set() for c in ID_COLUMNS}
        for split, e in m["splits"].items():
            for s in e["shards"]:
                t = read_table(p / s["parquet"], list(ID_COLUMNS))
                for c in ID_COLUMNS:
                    mine[c] |= set(t.column(c).to_pylist())
        if any(seen[c] & mine[c] for c in ID_COLUMNS):
            return True
        for c in ID_COLUMNS:
            seen[c] |= mine[c]
    return False


def _task_keys(t: pa.Table) -> list[bytes]:
    """One key per row from its scene id and its start and target values (bit-exact)."""
    import numpy as np

    cols = [np.asarray(t.column(c).combine_chunks().flatten(), dtype=np.float64).reshape(t.num_rows, -1)
            for c in TASK_COLUMNS]
    vals = np.concatenate(cols, axis=1)
    return [sid.encode() + b"|" + row.tobytes() for sid, row in zip(t.column("scene_id").to_pylist(), vals)]


def _copy_mcap(src: Path, dst: Path, shard: str, prefix: str) -> None:
    """Record-by-record copy with the shard name and (re-keyed) episode ids updated."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(src, "rb") as f, open(dst, "wb") as out:
        r = make_reader(f, validate_crcs=True)
        w = Writer(out, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        header = r.get_header()
        w.start(profile=header.profile, library=header.library)
        summary = r.get_summary()
        sids = {i: w.register_schema(s.name, s.encoding, s.data) for i, s in summary.schemas.items()}
        cids = {i: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], c.metadata)
                for i, c in summary.channels.items()}
        for md in r.iter_metadata():
            data = dict(md.metadata)
            name = md.name
            if name == "dataset":
                data["shard"] = shard
            elif name.startswith("episode:"):
                for k in ID_COLUMNS:
                    data[k] = prefix + data[k]
                name = f"episode:{data['episode_id']}"
            w.add_metadata(name, data)
        for _, ch, msg in r.iter_messages(log_time_order=True):
            w.add_message(cids[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()


def merge(inputs: list[str | Path], out: str | Path) -> dict:
    """Merge ``inputs`` into a new dataset at ``out``; returns its manifest."""
    paths, out = [Path(p) for p in inputs], Path(out)
    if len(paths) < 2:
        raise DatagenError("merge needs at least two datasets")
    if out.exists():
        raise DatagenError(f"{out} exists; merge writes a new directory")
    manifests = [load_manifest(p) for p in paths]
    for p, m in zip(paths, manifests):  # never merge damaged input
        for rel, info in m["files"].items():
            if not (p / rel).is_file() or sha256_file(p / rel) != info["sha256"]:
                raise DatagenError(f"{p / rel}: missing or checksum mismatch (run datagen validate {p})")
    _check_compatible(manifests, paths)
    scenes = _scenes(paths)
    rekey = _needs_rekey(paths, manifests)
    has_mcap = all(s.get("mcap") for m in manifests for e in m["splits"].values() for s in e["shards"])
    options = WriteOptions(write_mcap=has_mcap)
    tmp = out.with_name(f".{out.name}.merging")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        next_index = {s: 0 for s in SPLITS}
        ids: dict[str, list] = {s: [] for s in SPLITS}
        tasks: dict[str, set] = {s: set() for s in SPLITS}
        scene_use: dict[str, set] = {s: set() for s in SPLITS}
        owner: dict[bytes, tuple[int, str, str]] = {}  # task key -> (input, split, task id)
        for j, (p, m) in enumerate(zip(paths, manifests)):
            prefix = f"d{j}:" if rekey else ""
            for split in SPLITS:
                for s in m["splits"].get(split, {}).get("shards", []):
                    t = read_table(p / s["parquet"])
                    for key, tid in zip(_task_keys(t), t.column("task_id").to_pylist()):
                        first = owner.setdefault(key, (j, split, tid))
                        if first[0] != j:  # re-keying would hide it: the same task twice
                            raise DatagenError(
                                f"{p}: task {tid} ({split}) is {paths[first[0]]}'s task {first[2]} ({first[1]}): "
                                "the same scene, start and target. The inputs were probably generated with the "
                                "same seed; regenerate one with another --seed")
                    if prefix:
                        for c in ID_COLUMNS:
                            i = t.schema.get_field_index(c)
                            t = t.set_column(i, t.schema.field(i), pa.array([prefix + v for v in t.column(c).to_pylist()]))
                    t = t.cast(row_schema().arrow_schema(m["dims"]))
                    k = next_index[split]
                    next_index[split] += 1
                    write_parquet(tmp / parquet_path(split, k), t, options)
                    if has_mcap:
                        _copy_mcap(p / s["mcap"], tmp / mcap_path(split, k), f"{split}/{k:05d}", prefix)
                    ids[split] += t.column("episode_id").to_pylist()
                    tasks[split] |= set(t.column("task_id").to_pylist())
                    scene_use[split] |= set(t.column("scene_id").to_pylist())
        problems = split_problems(ids, tasks, scene_use)
        if problems:
            raise DatagenError(f"merged splits would overlap: {problems[0]}")
        _copy_scene_store(paths, sorted({s["scene_id"] for s in scenes}), tmp)
        merged_from = [{"path": str(p), "format_version": m["format_version"], "code_version": m["code_version"],
                        "rows": {s: e["rows"] for s, e in m["splits"].items()},
                        "manifest_sha256": sha256_file(p / MANIFEST_PATH), "id_prefix": f"d{j}:" if rekey else ""}
                       for j, (p, m) in enumerate(zip(paths, manifests))]
        manifest = finalize_dataset(
            tmp, config={"merged": [m["config"] for m in manifests]}, robot=manifests[0]["robot"],
            seeds={"merged": [m["seeds"] for m in manifests]}, dims=manifests[0]["dims"], scenes=scenes,
            options=options, reward_split=manifests[0]["reward_normalization"]["split"], merged_from=merged_from,
            labels=manifests[0].get("labels") if all(m.get("labels") == manifests[0].get("labels") for m in manifests) else None)
        tmp.rename(out)
        return manifest
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
