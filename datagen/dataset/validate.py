"""``datagen validate``: can a received dataset be trusted? Each check is independent and
reports PASS or FAIL with the first problems it found; any FAIL fails the whole run."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from datagen.dataset.finalize import dataset_stats, expected_reward, reward_normalization, split_counts
from datagen.dataset.layout import FORMAT_VERSION, MANIFEST_PATH, SCENE_STORE_DIR, SCENES_PATH, STATS_PATH, read_json, sha256_file
from datagen.dataset.manifest import check_manifest, major
from datagen.dataset.mcap_writer import KNOWN_FOXGLOVE_SCHEMAS
from datagen.dataset.reader import open_parquet, read_table, shard_files
from datagen.dataset.schema import column_to_numpy, row_schema, scene_schema, table_problems
from datagen.dataset.stats import stats_equal
from datagen.errors import DatagenError

MAX_MESSAGES = 5  # problems shown per check


@dataclass
class Check:
    name: str
    problems: list[str] = field(default_factory=list)
    detail: str = ""

    @property
    def ok(self) -> bool:
        return not self.problems


def _run(name: str, fn, *args) -> Check:
    c = Check(name)
    try:
        c.detail = fn(c, *args) or ""
    except DatagenError as e:
        c.problems.append(str(e))
    return c


def _manifest(c: Check, root: Path, box: dict) -> str:
    m = read_json(root / MANIFEST_PATH)
    c.problems += check_manifest(m)
    if c.problems:
        return ""
    if major(m["format_version"]) != major(FORMAT_VERSION):
        c.problems.append(f"format version {m['format_version']}, this code reads {major(FORMAT_VERSION)}.x")
        return ""
    box["m"] = m
    return f"format {m['format_version']}"


def _checksums(c: Check, root: Path, m: dict) -> str:
    listed = m["files"]
    for rel, info in listed.items():
        p = root / rel
        if not p.is_file():
            c.problems.append(f"missing file {rel}")
        elif p.stat().st_size != info["bytes"] or sha256_file(p) != info["sha256"]:
            c.problems.append(f"{rel}: sha256 mismatch (file changed or corrupt)")
    on_disk = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file() and not p.name.startswith(".")}
    for rel in sorted(on_disk - set(listed) - {MANIFEST_PATH}):
        c.problems.append(f"file {rel} is not in the manifest")
    for split, e in m["splits"].items():
        for s in e["shards"]:
            for key in ("parquet", "mcap"):
                if s.get(key) and s[key] not in listed:
                    c.problems.append(f"shard {s[key]} of the manifest has no checksum")
    return f"{len(listed)} files"


def _schema(c: Check, root: Path, m: dict, shards: dict) -> str:
    dims = m["dims"]
    n = 0
    for split, paths in shards.items():
        for p in paths:
            pf = open_parquet(p)
            import pyarrow as pa

            empty = pa.Table.from_batches([], schema=pf.schema_arrow)
            c.problems += [f"{p.relative_to(root)}: {x}" for x in table_problems(empty, dims)]
            n += 1
    scenes = open_parquet(root / SCENES_PATH).schema_arrow
    if scenes.names != scene_schema().names:
        c.problems.append(f"{SCENES_PATH}: columns {scenes.names}, schema says {scene_schema().names}")
    return f"{n} shards"


def _rows(c: Check, root: Path, m: dict, shards: dict, box: dict) -> str:
    """Per-row rules: split, enums, finite values, first waypoint, reward, row counts, done and
    the defects of each quality (``label_rule_problems``)."""
    schema, dims = row_schema(), m["dims"]
    floats = [col for col in schema.columns if col.dtype in ("float32", "float64")]
    ids, tasks, scenes = defaultdict(list), defaultdict(set), defaultdict(set)
    total = 0
    for split, paths in shards.items():
        for p, entry in zip(paths, m["splits"][split]["shards"]):
            rel = p.relative_to(root)
            t = read_table(p)
            total += t.num_rows
            if t.num_rows != entry["rows"]:
                c.problems.append(f"{rel}: {t.num_rows} rows, manifest says {entry['rows']}")
            layout = table_problems(t, dims)
            if any("value" not in x for x in layout):
                c.problems.append(f"{rel}: rows not checked (the schema check failed)")
                continue
            c.problems += [f"{rel}: {x}" for x in layout]
            if set(t.column("split").to_pylist()) != {split}:
                c.problems.append(f"{rel}: rows of split {sorted(set(t.column('split').to_pylist()))} in the {split} folder")
            eids = t.column("episode_id").to_pylist()
            for col in floats:
                x = column_to_numpy(t.column(col.name), col, dims).reshape(t.num_rows, -1)
                bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
                if bad.size:
                    c.problems.append(f"{rel}: non-finite {col.name} in episode {eids[bad[0]]}")
            a0 = column_to_numpy(t.column("action"), schema.column("action"), dims)[:, 0]
            q0 = column_to_numpy(t.column("start_q"), schema.column("start_q"), dims).astype(np.float32)
            for i in np.flatnonzero(~np.all(a0 == q0, axis=1))[:MAX_MESSAGES]:
                c.problems.append(f"{rel}: episode {eids[i]}: first waypoint differs from float32(start_q)")
            want = expected_reward(t, m["reward_normalization"])
            got = t.column("reward").to_numpy()
            bad = np.flatnonzero(~np.isclose(got, want, rtol=1e-12, atol=1e-12))
            if bad.size:
                c.problems.append(f"{rel}: episode {eids[bad[0]]}: reward {got[bad[0]]!r} != normalized total {want[bad[0]]!r}")
            if split == "il" and set(t.column("quality").to_pylist()) - {"high"}:
                c.problems.append(f"{rel}: the il split must hold high-quality rows only")
            c.problems += [f"{rel}: {x}" for x in label_rule_problems(t)]
            ids[split] += eids
            tasks[split] |= set(t.column("task_id").to_pylist())
            scenes[split] |= set(t.column("scene_id").to_pylist())
    box.update(ids=ids, tasks=tasks, scenes=scenes)
    return f"{total} rows"


def label_rule_problems(t) -> list[str]:
    """The row rules of the labels and of ``done`` (row schema): every row is a complete
    one-chunk episode (``done`` true); a suboptimal row shows at least one defect and a
    high-quality row none."""
    out = []
    eids = t.column("episode_id").to_pylist()
    done = t.column("done").to_pylist()
    quality, defects = t.column("quality").to_pylist(), t.column("defects").to_pylist()
    bad = [e for e, d in zip(eids, done) if d is not True]
    if bad:
        out.append(f"{len(bad)} rows with done false (every row is a whole one-chunk episode), e.g. episode {bad[0]}")
    for q, rule, what in (("suboptimal", lambda ds: not ds, "no defect"), ("high", lambda ds: bool(ds), "defects")):
        bad = [e for e, qq, ds in zip(eids, quality, defects) if qq == q and rule(ds)]
        if bad:
            out.append(f"{len(bad)} {q} rows with {what}, e.g. episode {bad[0]}")
    return out


def constant_reward_components(norm: dict) -> list[str]:
    """Raw reward components with sigma == 0 over the normalization split: a term the
    critic can learn nothing from (its normalized value is 0 on every row)."""
    return [k for k, sd in zip(norm["keys"], norm["sigma"]) if not sd > 0]


def _reward_variation(c: Check, m: dict) -> str:
    norm = m["reward_normalization"]
    for k in constant_reward_components(norm):
        c.problems.append(f"reward component {k!r} is constant over the {norm['split']} split (sigma 0)")
    return f"sigma > 0 for all {len(norm['keys'])} components over {norm['split']}"


def split_problems(ids: dict, tasks: dict, scenes: dict) -> list[str]:
    """Disjointness: episode ids unique everywhere; evaluation tasks in no other split;
    unseen scenes in no training or seen split; real scenes in no other split; seen scenes
    are training scenes."""
    out = []
    seen_ids: dict[str, str] = {}
    for split, eids in ids.items():
        for e in eids:
            if e in seen_ids:
                out.append(f"episode_id {e!r} appears in {seen_ids[e]} and {split}")
                break
            seen_ids[e] = split
    for ev in ("seen", "unseen", "real"):
        for other in ("il", "rl", "seen", "unseen", "real"):
            if other != ev and tasks.get(ev) and tasks.get(other):
                common = tasks[ev] & tasks[other]
                if common:
                    out.append(f"{len(common)} tasks of {ev} also in {other} (e.g. {sorted(common)[0]!r})")
    train = scenes.get("il", set()) | scenes.get("rl", set())
    if scenes.get("unseen"):
        common = scenes["unseen"] & (train | scenes.get("seen", set()))
        if common:
            out.append(f"unseen scenes also used for training or seen evaluation: {sorted(common)[:3]}")
    if scenes.get("real"):
        common = scenes["real"] & (train | scenes.get("seen", set()) | scenes.get("unseen", set()))
        if common:
            out.append(f"real scenes also used in another split: {sorted(common)[:3]}")
    if scenes.get("seen") and train and scenes["seen"] - train:
        out.append(f"seen scenes not among the training scenes: {sorted(scenes['seen'] - train)[:3]}")
    return out


def _splits(c: Check, box: dict) -> str:
    if "ids" not in box:
        raise DatagenError("rows could not be read")
    c.problems += split_problems(box["ids"], box["tasks"], box["scenes"])
    return ", ".join(f"{s} {len(v)}" for s, v in box["ids"].items())


#: Files of one saved scene (``datagen.scenes.store``) and the scene kinds a real map can be.
SCENE_FILES = ("scene.json", "pieces.npz", "esdf.npz", "floor.npz")
REAL_KINDS = ("mesh", "pointcloud")


def _scene_geometry(c: Check, root: Path, box: dict) -> str:
    """Every scene a row names has its geometry in ``scenes/<id>/`` (what labels, metrics and
    evaluation are recomputed on), and rows of ``real`` lie in imported scenes. Integrity of
    the files is the checksum check's; this one says which scene is missing."""
    if "scenes" not in box:
        raise DatagenError("rows could not be read")
    store = root / SCENE_STORE_DIR
    used = sorted(set().union(*box["scenes"].values())) if box["scenes"] else []
    for sid in used:
        d = store / sid
        missing = [f for f in SCENE_FILES if not (d / f).is_file()]
        if missing:
            c.problems.append(f"scene {sid!r} named by rows has no geometry: {SCENE_STORE_DIR}/{sid}/ lacks {', '.join(missing)}")
            continue
        desc = read_json(d / "scene.json")
        if desc.get("id") != sid:
            c.problems.append(f"{SCENE_STORE_DIR}/{sid}/scene.json describes scene {desc.get('id')!r}")
        elif sid in box["scenes"].get("real", set()) and desc.get("kind") not in REAL_KINDS:
            c.problems.append(f"real-split scene {sid!r} is of kind {desc.get('kind')!r}, not an imported map {list(REAL_KINDS)}")
    return f"{len(used)} scenes"


def _stats(c: Check, root: Path, m: dict, shards: dict) -> str:
    stored = read_json(root / STATS_PATH)
    norm = reward_normalization(shards, m["reward_normalization"]["split"])
    c.problems += [f"reward normalization {d}" for d in stats_equal(m["reward_normalization"], norm)]
    c.problems += [f"{STATS_PATH}{d}" for d in stats_equal(stored, dataset_stats(shards, m["dims"], norm))]
    for split, paths in shards.items():
        got = split_counts(paths)
        for k, v in got.items():
            if m["splits"][split].get(k) != v:
                c.problems.append(f"manifest splits/{split}/{k}: stored {m['splits'][split].get(k)!r}, rows give {v!r}")
    return "statistics, reward normalization and counts recomputed from the rows"


def _mcap(c: Check, root: Path, m: dict) -> str:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    n = 0
    for split, e in m["splits"].items():
        for s in e["shards"]:
            if not s.get("mcap"):
                continue
            try:
                with open(root / s["mcap"], "rb") as f:
                    r = make_reader(f, validate_crcs=True)
                    summary = r.get_summary()
                    names = {sc.name for sc in summary.schemas.values()} if summary else set()
                    last, count = -1, 0
                    for _, _, msg in r.iter_messages(log_time_order=False):
                        if msg.log_time < last:
                            c.problems.append(f"{s['mcap']}: messages out of time order")
                            break
                        last, count = msg.log_time, count + 1
                    episodes = sum(1 for md in r.iter_metadata() if md.name.startswith("episode:"))
            except (McapError, OSError, ValueError, EOFError) as ex:
                c.problems.append(f"{s['mcap']}: unreadable MCAP ({type(ex).__name__}: {str(ex)[:120]})")
                continue
            if not names <= set(KNOWN_FOXGLOVE_SCHEMAS) or not names:
                c.problems.append(f"{s['mcap']}: schemas {sorted(names)} are not the Foxglove ones")
            if episodes != s["rows"]:
                c.problems.append(f"{s['mcap']}: {episodes} episode metadata records for {s['rows']} rows")
            n += 1
    return f"{n} files"


def validate(root: str | Path, strict: bool = False) -> list[Check]:
    """Run every check on the dataset at ``root``; ``strict`` adds the checks a dataset for
    offline RL must also pass (every reward component varies over the rl split)."""
    root = Path(root)
    if not root.is_dir():
        raise DatagenError(f"{root} is not a directory")
    if not (root / MANIFEST_PATH).is_file():
        raise DatagenError(f"{root} is not a dataset: no {MANIFEST_PATH} (an unfinished run? `datagen stats` "
                           "describes its shards)")
    read_json(root / MANIFEST_PATH)  # empty, not JSON or not an object: one line, nothing to check against
    box: dict = {}
    checks = [_run("manifest", _manifest, root, box)]
    if "m" not in box:
        return checks
    m = box["m"]
    shards = shard_files(root, m)
    checks.append(_run("checksums", _checksums, root, m))
    missing = [p for ps in shards.values() for p in ps if not p.is_file()]
    shards = {s: [p for p in ps if p.is_file()] for s, ps in shards.items()}
    checks.append(_run("schema and shapes", _schema, root, m, shards))
    checks.append(_run("rows (finite, first waypoint, reward, enums)", _rows, root, m, shards, box))
    checks.append(_run("split disjointness", _splits, box))
    checks.append(_run("scene geometry", _scene_geometry, root, box))
    if missing:
        checks.append(Check("statistics match the rows", [f"cannot recompute: {len(missing)} shards missing"]))
    else:
        checks.append(_run("statistics match the rows", _stats, root, m, shards))
    checks.append(_run("mcap", _mcap, root, m))
    if strict:
        checks.append(_run("strict: every reward component varies", _reward_variation, m))
    return checks


def report(checks: list[Check]) -> str:
    lines = []
    for c in checks:
        lines.append(f"{'PASS' if c.ok else 'FAIL'}  {c.name}" + (f"  ({c.detail})" if c.detail and c.ok else ""))
        lines += [f"      - {p}" for p in c.problems[:MAX_MESSAGES]]
        if len(c.problems) > MAX_MESSAGES:
            lines.append(f"      ... and {len(c.problems) - MAX_MESSAGES} more")
    bad = sum(not c.ok for c in checks)
    lines.append(f"{len(checks) - bad} passed, {bad} failed")
    return "\n".join(lines)
