"""The training path can fit: Base Flow trained on a handful of real ``il`` rows of one scene
reproduces them when executed (issue 20's overfit check, in the small form CI runs).

The full form (30 rows, cpu_hour's networks) is in BENCHMARKS.md, "Training that fits": the same
commands with `datagen generate --config paper --scenes 1 --unseen-scenes 1 --scale 0.1`.
"""

from __future__ import annotations

import csv
import os

import pytest

from training.cli import main

#: cpu_hour's networks with a lighter first encoder stage (128 tokens), as one TOML table
MODEL = dict(stage_points=[128, 32], stage_dims=[32, 64], sampling='"grid"', stage_voxel_m=[0.15, 0.4], knn_k=16,
             width=64, heads=4, flow_layers=2, critic_layers=1, steer_layers=1)
CONFIG = "[model]\n" + "\n".join(f"{k} = {v}" for k, v in MODEL.items()) + """
[pretrain]
lr = 2e-3
batch_size = 8
epochs = 100000
max_steps = {steps}
lr_schedule = "cosine"
warmup_steps = 50
ema_decay = 0.98
log_every = 0
ckpt_every = 0
[evaluate]
splits = ["il"]
batch_size = 8
timing_repeats = 1
draw_rollouts = 0
[runtime]
device = "cpu"
"""
STEPS = 1500  # 8 rows: 400 steps gave 5 / 8, 800 gave 6 / 8, 1,500 gave 8 / 8 (2.2 min, one thread, load ~3); also 8 / 8 on generation seed 1 (start frame); the goal frame passes too (2.2 min, idle)


@pytest.fixture(scope="module")
def one_scene(tmp_path_factory):
    from datagen.generate.config import load_pipeline
    from datagen.generate.run import generate

    root = tmp_path_factory.mktemp("overfit") / "ds"
    pipe = load_pipeline("tiny").with_overrides(scenes=1, unseen_scenes=1,
                                                per_scene={"il": 8, "rl": 1, "seen": 1, "unseen": 1})
    generate(pipe, root, progress=False)
    return root


#: the second frame repeats the same 2.5-minute check under the CPU configurations' choice; the
#: suite runs it with RLMM_EXTENDED_TESTS=1 (it was a third of the suite's 16 minutes on a slow day)
EXTENDED = pytest.mark.skipif(not os.environ.get("RLMM_EXTENDED_TESTS"), reason="set RLMM_EXTENDED_TESTS=1 for the goal-frame overfit check")


@pytest.mark.slow
@pytest.mark.parametrize("frame", [
    "",  # the defaults: robot-centric (start) frame, per-channel statistics (paper)
    pytest.param('action_frame = "goal"\nnormalization = "waypoint"\n', marks=EXTENDED),  # the CPU configurations' choice
], ids=["start_frame", "goal_frame"])
def test_base_flow_reproduces_its_training_rows_when_executed(one_scene, tmp_path, frame):
    cfg = tmp_path / "overfit.toml"
    cfg.write_text(CONFIG.format(steps=STEPS).replace("[pretrain]", frame + "[pretrain]", 1))
    run, ev = tmp_path / "run", tmp_path / "eval"
    assert main(["pretrain", str(one_scene), "--config", str(cfg), "--out", str(run), "--no-progress"]) == 0
    assert main(["evaluate", str(one_scene), str(run / "flow.pt"), "--config", str(cfg), "--out", str(ev)]) == 0
    rows = {r["method"]: r for r in csv.DictReader((ev / "results.csv").open())}
    flow, expert = rows["base_flow"], rows["expert"]
    n = int(flow["tasks"])
    assert n >= 6, f"the one-scene dataset has only {n} il rows"
    assert float(flow["success"]) >= 80.0, flow
    assert abs(float(flow["base_m"]) / float(expert["base_m"]) - 1.0) <= 0.10, (flow["base_m"], expert["base_m"])
