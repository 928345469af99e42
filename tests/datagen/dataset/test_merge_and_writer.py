"""merge == one run; the writer is idempotent and rejects bad rows with one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.cli import main
from datagen.dataset.layout import read_json
from datagen.dataset.merge import merge
from datagen.dataset.stats import stats_equal
from datagen.dataset.validate import validate
from datagen.errors import DatagenError
from datagen.rewards_norm import reward_stats
from tests.datagen.dataset.conftest import split_rows, write_dataset


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    base = tmp_path_factory.mktemp("merge")
    a, b = split_rows(1, "a-"), split_rows(2, "b-")
    write_dataset(base / "A", [a])
    write_dataset(base / "B", [b])
    write_dataset(base / "AB", [a, b])
    return base, a, b


def test_merge_equals_one_run(pair, capsys):
    base, a, b = pair
    assert main(["merge", str(base / "A"), str(base / "B"), "--out", str(base / "C")]) == 0
    merged, one = read_json(base / "C/stats.json"), read_json(base / "AB/stats.json")
    assert stats_equal(merged, one, rel=1e-12, abs_=1e-12) == []  # abs: means near 0 (normalized reward)
    raw = np.array([[r[f"reward_{k}_raw"] for k in ("goal", "lim", "colli", "smooth", "joint")] for r in a["rl"] + b["rl"]])
    mu, sigma = reward_stats(raw)
    np.testing.assert_allclose(merged["reward_normalization"]["mu"], mu, rtol=1e-12)
    np.testing.assert_allclose(merged["reward_normalization"]["sigma"], sigma, rtol=1e-12)
    assert merged["reward_normalization"]["mu"] != read_json(base / "A/stats.json")["reward_normalization"]["mu"]
    assert all(c.ok for c in validate(base / "C"))
    m = read_json(base / "C/manifest.json")
    assert m["splits"]["rl"]["rows"] == 32 and len(m["merged_from"]) == 2


def test_merge_rekeys_colliding_ids(pair, tmp_path):
    base, _, _ = pair
    m = merge([base / "A", base / "A2" if (base / "A2").exists() else _same_ids_copy(base)], tmp_path / "C")
    assert m["merged_from"][1]["id_prefix"] == "d1:"
    assert all(c.ok for c in validate(tmp_path / "C")), [c.problems for c in validate(tmp_path / "C")]


def _same_ids_copy(base):
    write_dataset(base / "A2", [split_rows(3, "a-")])  # same ids as A, other rows
    return base / "A2"


def test_merge_refuses_the_same_tasks_twice(pair, tmp_path, capsys):
    """Two runs with the same seed share tasks; re-keying their ids would hide the duplicates."""
    base, _, _ = pair
    assert main(["merge", str(base / "A"), str(base / "A"), "--out", str(tmp_path / "C")]) == 2
    assert "the same scene, start and target" in capsys.readouterr().err
    assert not (tmp_path / "C").exists() and not list(tmp_path.glob(".C*"))


def test_merge_keeps_the_scene_store(pair, tmp_path):
    """Merged datasets carry scenes/ (training evaluate loads it; validate requires it)."""
    base, _, _ = pair
    merge([base / "A", base / "B"], tmp_path / "C")
    for sid in ("room-000", "room-001", "unseen-000"):
        for f in ("scene.json", "pieces.npz", "esdf.npz", "floor.npz"):
            a, c = base / "A/scenes" / sid / f, tmp_path / "C/scenes" / sid / f
            assert c.read_bytes() == a.read_bytes()
    assert all(c.ok for c in validate(tmp_path / "C"))
    from datagen.scenes.store import SceneStore

    assert SceneStore(tmp_path / "C/scenes").load("room-001").collision_world() is not None


def test_merge_refuses_other_geometry_under_one_id(pair, tmp_path):
    import shutil

    base, _, _ = pair
    shutil.copytree(base / "B", tmp_path / "B")
    (tmp_path / "B/scenes/room-000/floor.npz").write_bytes(b"other")
    from datagen.dataset.layout import sha256_file, write_json

    man = read_json(tmp_path / "B/manifest.json")  # a producer bug, not transport damage: checksums agree
    man["files"]["scenes/room-000/floor.npz"] = {"sha256": sha256_file(tmp_path / "B/scenes/room-000/floor.npz"), "bytes": 5}
    write_json(tmp_path / "B/manifest.json", man)
    with pytest.raises(DatagenError, match="room-000.*differ"):
        merge([base / "A", tmp_path / "B"], tmp_path / "C")
    assert not (tmp_path / "C").exists() and not list(tmp_path.glob(".C*"))


def test_merge_rejects_other_robot(pair, tmp_path):
    base, _, _ = pair
    import shutil

    from datagen.dataset.layout import write_json

    shutil.copytree(base / "B", tmp_path / "B")
    man = read_json(tmp_path / "B/manifest.json")
    man["robot"]["sha256"] = "0" * 64
    write_json(tmp_path / "B/manifest.json", man)
    with pytest.raises(DatagenError, match="another robot file"):
        merge([base / "A", tmp_path / "B"], tmp_path / "C")
    assert not (tmp_path / "C").exists()


def test_rewrite_is_idempotent(tmp_path):
    rows = split_rows(5)
    write_dataset(tmp_path / "x", [rows])
    first = read_json(tmp_path / "x/manifest.json")["files"]
    write_dataset(tmp_path / "x", [rows])  # a resumed run re-commits the same work units
    again = read_json(tmp_path / "x/manifest.json")
    assert again["splits"]["il"]["rows"] == 12
    assert {k: v["sha256"] for k, v in again["files"].items() if k.startswith(("data", "mcap"))} == \
        {k: v["sha256"] for k, v in first.items() if k.startswith(("data", "mcap"))}


def test_writer_rejects_bad_rows(tmp_path):
    rows = split_rows(6, sizes={"il": 2})["il"]
    bad = dict(rows[0], action=rows[0]["action"].copy())
    bad["action"][0, 0] += 1.0
    with pytest.raises(DatagenError, match="first waypoint"):
        write_dataset(tmp_path / "a", [{"il": [bad]}])
    nan = dict(rows[0], ee_pos_error_m=float("nan"))
    with pytest.raises(DatagenError, match="non-finite"):
        write_dataset(tmp_path / "b", [{"il": [nan]}])
    short = dict(rows[0], obs_state=np.zeros(5, np.float32))
    with pytest.raises(DatagenError, match="obs_state"):
        write_dataset(tmp_path / "c", [{"il": [short]}])
    with pytest.raises(DatagenError, match="not in"):
        write_dataset(tmp_path / "d", [{"il": [dict(rows[0], quality="great")]}])
    good = split_rows(6, sizes={"il": 2, "rl": 2})
    write_dataset(tmp_path / "e", [good])
    with pytest.raises(DatagenError, match="another configuration"):
        write_dataset(tmp_path / "e", [good], config={"seed": 1})


@pytest.mark.slow
def test_stats_command(pair, capsys, tmp_path):
    base, _, _ = pair
    import json

    assert main(["stats", str(base / "AB"), "--json", "--plot", str(tmp_path / "p")]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["splits"]["rl"]["rows"] == 32 and set(s["splits"]["rl"]["quality"]) <= {"high", "suboptimal"}
    assert "solve_time_s" in s["splits"]["il"]["planner"] and (tmp_path / "p/scenes.png").stat().st_size > 0
    assert main(["stats", str(base / "AB")]) == 0
    assert "[unseen]" in capsys.readouterr().out


@pytest.mark.slow
def test_stats_draws_value_coverage_per_split_and_warns_on_a_constant_component(tmp_path, capsys):
    """Per split, one coverage plot per raw component and the total (by quality and by
    defect); a component with sigma 0 over rl is a warning; per-defect shares are shown."""
    from datagen.dataset.summary import REWARDS, summarize

    rows = split_rows(3)
    for r in rows["rl"]:
        r["reward_joint_raw"] = 0.0  # as every rl row had it before soft joint bounds
    write_dataset(tmp_path / "ds", [rows])
    assert main(["stats", str(tmp_path / "ds"), "--plot", str(tmp_path / "p")]) == 0
    out = capsys.readouterr().out
    assert "warning: reward_joint_raw is constant over the rl split" in out
    assert "suboptimal rows by defect" in out
    for split in ("il", "rl", "seen", "unseen"):
        for c in REWARDS:
            assert (tmp_path / f"p/rewards_{split}_{c}.png").stat().st_size > 0
    s = summarize(tmp_path / "ds")
    sd = s["splits"]["rl"]["suboptimal_defects"]
    assert sd["rows"] == s["splits"]["rl"]["quality"]["suboptimal"] and sd["counts"].get("none", 0) == 0
    card = (tmp_path / "ds/README.md").read_text()
    assert "| `joint` (constant!) |" in card and "share of suboptimal" in card
