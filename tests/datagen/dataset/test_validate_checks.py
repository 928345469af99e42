"""`datagen validate`: passes a good dataset, fails each kind of damage with its message."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datagen.cli import main
from datagen.dataset.layout import read_json, sha256_file, write_json
from datagen.dataset.validate import validate


def _failed(root) -> dict[str, list[str]]:
    return {c.name: c.problems for c in validate(root) if not c.ok}


def _rehash(root):
    """Simulate a producer bug rather than transport damage: checksums made to match."""
    m = read_json(root / "manifest.json")
    for rel in m["files"]:
        m["files"][rel] = {"sha256": sha256_file(root / rel), "bytes": (root / rel).stat().st_size}
    write_json(root / "manifest.json", m)


def _rewrite(root, rel, fn):
    t = pq.read_table(root / rel)
    pq.write_table(fn(t), root / rel, compression="zstd")
    _rehash(root)


def _set(t, name, values):
    i = t.schema.get_field_index(name)
    return t.set_column(i, t.schema.field(i), pa.array(values, t.schema.field(i).type))


def test_good_dataset_passes(good_dataset, capsys):
    assert _failed(good_dataset) == {}
    assert main(["validate", str(good_dataset)]) == 0
    out = capsys.readouterr().out
    assert "FAIL" not in out and out.count("PASS") == 8


def test_flipped_byte(dataset_copy, capsys):
    p = dataset_copy / "data/il/shard-00000.parquet"
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))
    assert any("data/il/shard-00000.parquet: sha256 mismatch" in x for x in _failed(dataset_copy)["checksums"])
    assert main(["validate", str(dataset_copy)]) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_missing_shard(dataset_copy):
    (dataset_copy / "data/rl/shard-00001.parquet").unlink()
    f = _failed(dataset_copy)
    assert "missing file data/rl/shard-00001.parquet" in f["checksums"]
    assert "statistics match the rows" in f


def test_nan(dataset_copy):
    rel = "data/rl/shard-00000.parquet"

    def put_nan(t):
        v = t.column("planner_cost").to_numpy().copy()
        v[1] = np.nan
        return _set(t, "planner_cost", v)

    _rewrite(dataset_copy, rel, put_nan)
    assert any("non-finite planner_cost" in x for x in _failed(dataset_copy)["rows (finite, first waypoint, reward, enums)"])


def test_wrong_shape(dataset_copy):
    rel = "data/seen/shard-00000.parquet"

    def shrink(t):
        st = t.column("obs_state").combine_chunks().flatten().to_numpy().reshape(-1, 6)[:, :5].reshape(-1)
        arr = pa.FixedSizeListArray.from_arrays(pa.array(st, pa.float32()), 5)
        i = t.schema.get_field_index("obs_state")
        return t.set_column(i, pa.field("obs_state", arr.type, metadata={"shape": "[5]"}), arr)

    _rewrite(dataset_copy, rel, shrink)
    assert any("obs_state: shape [5], schema says [6]" in x for x in _failed(dataset_copy)["schema and shapes"])


def test_first_waypoint_differs(dataset_copy):
    rel = "data/il/shard-00001.parquet"

    def move_start(t):
        q = t.column("start_q").to_pylist()
        q[0][0] += 0.01
        return _set(t, "start_q", q)

    _rewrite(dataset_copy, rel, move_start)
    msgs = _failed(dataset_copy)["rows (finite, first waypoint, reward, enums)"]
    assert any("first waypoint differs from float32(start_q)" in x for x in msgs)


def test_stale_statistics(dataset_copy):
    s = read_json(dataset_copy / "stats.json")
    s["splits"]["il"]["features"]["planner_solve_time_s"]["mean"] *= 1.001
    write_json(dataset_copy / "stats.json", s)
    _rehash(dataset_copy)
    f = _failed(dataset_copy)
    assert list(f) == ["statistics match the rows"]
    assert any("il/features/planner_solve_time_s/mean" in x for x in f["statistics match the rows"])


def test_stale_action_local_statistics(dataset_copy):
    s = read_json(dataset_copy / "stats.json")
    s["splits"]["rl"]["action_local"]["std"][4] *= 1.0001
    write_json(dataset_copy / "stats.json", s)
    _rehash(dataset_copy)
    f = _failed(dataset_copy)
    assert list(f) == ["statistics match the rows"]
    assert any("rl/action_local/std[4]" in x for x in f["statistics match the rows"])


def test_stale_reward_column(dataset_copy):
    rel = "data/rl/shard-00000.parquet"
    _rewrite(dataset_copy, rel, lambda t: _set(t, "reward", t.column("reward").to_numpy() + 0.5))
    assert any("normalized total" in x for x in _failed(dataset_copy)["rows (finite, first waypoint, reward, enums)"])


def test_split_overlap(dataset_copy):
    rel = "data/unseen/shard-00000.parquet"
    _rewrite(dataset_copy, rel, lambda t: _set(t, "scene_id", ["room-000"] * t.num_rows))
    assert any("unseen scenes also used" in x for x in _failed(dataset_copy)["split disjointness"])


@pytest.mark.parametrize("damage", ["truncate_manifest", "truncate_shard", "truncate_mcap", "not_a_dir"])
def test_corrupt_input_never_crashes(dataset_copy, capsys, damage):
    if damage == "truncate_manifest":
        p = dataset_copy / "manifest.json"
        p.write_bytes(p.read_bytes()[:100])
    elif damage == "truncate_shard":
        p = dataset_copy / "data/il/shard-00000.parquet"
        p.write_bytes(p.read_bytes()[:500])
    elif damage == "truncate_mcap":
        p = dataset_copy / "mcap/il/shard-00000.mcap"
        p.write_bytes(p.read_bytes()[:300])
    target = str(dataset_copy if damage != "not_a_dir" else dataset_copy / "nope")
    for cmd in (["validate", target], ["stats", target], ["merge", target, target, "--out", str(dataset_copy.parent / "merged")]):
        rc = main(cmd)
        err = capsys.readouterr().err
        assert "Traceback" not in err
        if cmd[0] == "validate":
            assert rc in (1, 2)
        assert cmd[0] == "stats" and damage == "truncate_mcap" or rc != 0
    assert not (dataset_copy.parent / "merged").exists()


def _not_a_dataset(root):
    for p in sorted(root.iterdir()):
        if p.is_dir():
            import shutil

            shutil.rmtree(p)
        else:
            p.unlink()
    (root / "notes.txt").write_text("hello\n")


@pytest.mark.parametrize("damage, validate_says, stats_says", [
    ("not_a_dataset", "is not a dataset: no manifest.json", "is not a dataset: no shards"),
    ("empty_manifest", "manifest.json is not valid JSON", "manifest.json is not valid JSON"),
    ("manifest_bad_syntax", "manifest.json is not valid JSON", "manifest.json is not valid JSON"),
    ("manifest_not_object", "must hold a JSON object", "must hold a JSON object"),
    ("truncated_parquet", None, "cannot read"),
])
def test_bad_input_is_one_line(dataset_copy, capsys, damage, validate_says, stats_says):
    """validate and stats: one stderr line and exit 2 when there is nothing to check; a
    truncated shard is a validate FAIL naming the file (exit 1) and a stats error."""
    m = dataset_copy / "manifest.json"
    if damage == "not_a_dataset":
        _not_a_dataset(dataset_copy)
    elif damage == "empty_manifest":
        m.write_bytes(b"")
    elif damage == "manifest_bad_syntax":
        m.write_text(m.read_text().replace('"splits": {', '"splits": {,', 1))
    elif damage == "manifest_not_object":
        m.write_text("[1, 2, 3]\n")
    elif damage == "truncated_parquet":
        p = dataset_copy / "data/rl/shard-00001.parquet"
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 3])
    for cmd, says in (("validate", validate_says), ("stats", stats_says)):
        rc = main([cmd, str(dataset_copy)])
        out, err = capsys.readouterr()
        assert "Traceback" not in err + out
        if says is None:  # validate reports the damaged shard in its checks
            assert rc == 1 and "FAIL  checksums" in out and "data/rl/shard-00001.parquet" in out
            continue
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and lines[0].startswith(f"datagen {cmd}: error: "), err
        assert says in lines[0], lines[0]
        assert out == ""


def test_manifest_off_schema_is_reported(dataset_copy, capsys):
    m = read_json(dataset_copy / "manifest.json")
    del m["splits"]
    write_json(dataset_copy / "manifest.json", m)
    assert main(["validate", str(dataset_copy)]) == 1
    out = capsys.readouterr().out
    assert "FAIL  manifest" in out and "splits" in out
    assert main(["stats", str(dataset_copy)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not match the manifest schema" in err[0]


def test_validate_json_output(good_dataset, capsys):
    assert main(["validate", str(good_dataset), "--json"]) == 0
    assert all(c["ok"] for c in json.loads(capsys.readouterr().out))


ROWS_CHECK = "rows (finite, first waypoint, reward, enums)"


def test_a_row_that_is_not_terminal_fails(dataset_copy):
    rel = "data/rl/shard-00000.parquet"
    _rewrite(dataset_copy, rel, lambda t: _set(t, "done", [i != 2 for i in range(t.num_rows)]))
    assert any("1 rows with done false" in x for x in _failed(dataset_copy)[ROWS_CHECK])


def test_a_suboptimal_row_without_defect_and_a_high_row_with_one_fail(dataset_copy):
    rel = "data/rl/shard-00000.parquet"

    def swap(t):
        q = t.column("quality").to_pylist()
        ds = t.column("defects").to_pylist()
        i = q.index("suboptimal")
        j = q.index("high")
        ds[i], ds[j] = [], ["goal"]
        return _set(t, "defects", ds)

    _rewrite(dataset_copy, rel, swap)
    problems = _failed(dataset_copy)[ROWS_CHECK]
    assert any("suboptimal rows with no defect" in x for x in problems)
    assert any("high rows with defects" in x for x in problems)


def test_strict_fails_a_constant_reward_component_and_plain_validate_does_not(dataset_copy, capsys):
    m = read_json(dataset_copy / "manifest.json")
    assert main(["validate", "--strict", str(dataset_copy)]) == 0
    capsys.readouterr()
    m["reward_normalization"]["sigma"][4] = 0.0  # as a dataset whose joint term never varies has it
    write_json(dataset_copy / "manifest.json", m)
    strict = {c.name: c.problems for c in validate(dataset_copy, strict=True) if not c.ok}
    assert any("'joint' is constant" in x for x in strict["strict: every reward component varies"])
    assert "strict: every reward component varies" not in _failed(dataset_copy)
    assert main(["validate", "--strict", str(dataset_copy)]) == 1


def test_missing_scene_geometry(dataset_copy):
    """A row names a scene whose scenes/<id>/ is gone: evaluation could not score it."""
    import shutil

    shutil.rmtree(dataset_copy / "scenes" / "room-001")
    m = read_json(dataset_copy / "manifest.json")  # the manifest agrees: only the geometry check can see it
    m["files"] = {k: v for k, v in m["files"].items() if not k.startswith("scenes/room-001/")}
    write_json(dataset_copy / "manifest.json", m)
    probs = _failed(dataset_copy)
    assert list(probs) == ["scene geometry"]
    assert "'room-001' named by rows has no geometry" in probs["scene geometry"][0]


def test_real_split_rules():
    from datagen.dataset.validate import split_problems

    ids = {"il": ["a"], "real": ["b"]}
    tasks = {"il": {"t1"}, "real": {"t2"}}
    assert split_problems(ids, tasks, {"il": {"s1"}, "real": {"r1"}}) == []
    assert "real scenes also used" in split_problems(ids, tasks, {"il": {"s1"}, "real": {"s1"}})[0]
    assert "tasks of real also in il" in split_problems(ids, {"il": {"t1"}, "real": {"t1"}}, {"il": {"s1"}, "real": {"r1"}})[0]
