"""``training evaluate`` end to end on a real generated dataset: the expert's chunks and a
policy's, executed by the tracking controller and scored on the executed trajectory."""

from __future__ import annotations

import csv

import pytest

from tests.training.conftest import MINI_MODEL_TOML
from training.cli import main

MINI = MINI_MODEL_TOML + """
[pretrain]
batch_size = 2
max_steps = 2
lr = 1e-3
[posttrain]
batch_size = 2
total_updates = 2
warmup_updates = 1
t_cf = 1
eval_every = 1
eval_batches = 1
[evaluate]
batch_size = 4
timing_repeats = 1
draw_rollouts = 2
"""


@pytest.fixture(scope="module")
def real_ds(tmp_path_factory):
    from datagen.generate.config import load_pipeline
    from datagen.generate.run import generate

    root = tmp_path_factory.mktemp("real_eval") / "ds"
    generate(load_pipeline("tiny").with_overrides(scenes=1, unseen_scenes=1), root, progress=False)
    return root


@pytest.fixture(scope="module")
def mini_cfg(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "mini.toml"
    p.write_text(MINI)
    return p


@pytest.mark.slow
def test_expert_chunks_execute_and_succeed(real_ds, mini_cfg, tmp_path, capsys):
    out = tmp_path / "eval"
    assert main(["evaluate", str(real_ds), "--config", str(mini_cfg), "--out", str(out)]) == 0
    text = (out / "results.md").read_text()
    assert "## Table 1 layout" in text and "| Expert (dataset) |" in text and "Track pos. max (m)" in text
    rows = list(csv.DictReader((out / "rollouts.csv").open()))
    assert {r["split"] for r in rows} == {"seen", "unseen"} and all(r["method"] == "expert" for r in rows)
    # high-quality expert chunks through the controller: success, or a named criterion that failed
    assert sum(int(r["success"]) for r in rows) >= len(rows) - 1, rows
    assert all(r["failures"] for r in rows if r["success"] == "0")
    assert all(float(r["track_pos_max_m"]) < 0.03 for r in rows), rows
    assert (out / "rates.png").stat().st_size > 10_000 and (out / "rollouts.png").stat().st_size > 10_000


@pytest.mark.slow
def test_policy_rollouts_with_replanning(real_ds, mini_cfg, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["pretrain", str(real_ds), "--config", str(mini_cfg), "--out", str(run), "--no-progress",
                 "--eval-every", "1"]) == 0
    curve = list(csv.DictReader((run / "curves.csv").open()))
    assert [int(r["step"]) for r in curve] == [1, 2]
    assert all(0 <= float(r["eval_reward"]) <= 100 and float(r["val_loss"]) > 0 and float(r["train_loss"]) > 0 for r in curve)
    assert (run / "curves.png").stat().st_size > 10_000 and (run / "flow_best.pt").is_file()
    out = tmp_path / "eval"
    assert main(["evaluate", str(real_ds), str(run / "flow.pt"), "--config", str(mini_cfg), "--out", str(out),
                 "--max-chunks", "2", "--replan-every", "10", "--no-expert", "--splits", "seen"]) == 0
    rows = list(csv.DictReader((out / "rollouts.csv").open()))
    assert rows and all(r["method"] == "base_flow" for r in rows)
    # a 2-step policy fails: it collided after one chunk or replanned once (2 chunks)
    assert all(r["success"] == "1" or r["chunks"] == "2" or "collision" in r["failures"] for r in rows), rows
    text = (out / "results.md").read_text()
    assert "| Base Flow |" in text and "up to 2 chunks, replanning every 10 segments" in text
    # post-training curves: executed success and reward of the current policy, critic beside them
    assert main(["posttrain", str(real_ds), "--flow", str(run / "flow.pt"), "--method", "rlmm_flow", "awr",
                 "--config", str(mini_cfg), "--out", str(run), "--no-progress"]) == 0
    for m in ("rlmm_flow", "awr"):
        rows = list(csv.DictReader((run / f"{m}_eval_curve.csv").open()))
        assert [int(r["step"]) for r in rows] == [0, 1, 2]
        assert all(0 <= float(r["success"]) <= 100 and r["critic_q"] and r["eval_reward"] for r in rows)
    assert (run / "eval_curves.png").stat().st_size > 10_000
    assert "executed rollouts of" in capsys.readouterr().out


def test_evaluate_bad_inputs_are_one_line(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "manifest.json" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_evaluate_unknown_split_is_one_line(real_ds, tmp_path, capsys):
    assert main(["evaluate", str(real_ds), "--splits", "real", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none of the evaluation splits" in err[-1]
