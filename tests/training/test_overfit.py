"""The training path can fit: Base Flow trained on a handful of real ``il`` rows of one scene
reproduces them when executed (issue 20's overfit check, in the small form CI runs).

It runs in the CPU configurations' goal frame with per-waypoint statistics. The paper's start
frame with per-channel statistics was the CI form until the thirteenth session and sat at the
4 cm goal tolerance: 6, 7, 8 and 8 of 8 across training seeds and thread counts, 6 of 8 on a
second generation seed, its executed end up to 9 cm off, and 6 cm even at a training loss of
0.00, because the last Euler step (t = 0.95) asks the network at a flow time the logit-normal
schedule (mu -1.2) almost never trains (BENCHMARKS.md, thirteenth session). The goal frame
ended within 1.1 cm on every row of the same runs and datasets.

The full form (30 rows, cpu_hour's networks) is in BENCHMARKS.md, "Training that fits": the same
commands with `datagen generate --config paper --scenes 1 --unseen-scenes 1 --scale 0.1`.
"""

from __future__ import annotations

import csv

import pytest

from training.cli import main

#: cpu_hour's networks with a lighter first encoder stage (128 tokens), in the CPU configurations'
#: frame and statistics (cpu_small.toml, cpu_hour.toml), as one TOML table
MODEL = dict(stage_points=[128, 32], stage_dims=[32, 64], sampling='"grid"', stage_voxel_m=[0.15, 0.4], knn_k=16,
             width=64, heads=4, flow_layers=2, critic_layers=1, steer_layers=1, action_frame='"goal"', normalization='"waypoint"')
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
threads = 1
"""
#: 8 rows, goal frame, one thread: 8 / 8 on training seeds 0, 1 and 2 and on a second generation seed,
#: every final end-effector error <= 1.6 cm (median <= 1.0 cm), 2.5 min of training beside another
#: run; 1,500 steps: <= 1.1 cm, 3.6 min (thirteenth session)
STEPS = 1000


@pytest.fixture(scope="module")
def one_scene(tmp_path_factory):
    from datagen.generate.config import load_pipeline
    from datagen.generate.run import generate

    root = tmp_path_factory.mktemp("overfit") / "ds"
    pipe = load_pipeline("tiny").with_overrides(scenes=1, unseen_scenes=1,
                                                per_scene={"il": 8, "rl": 1, "seen": 1, "unseen": 1})
    generate(pipe, root, progress=False)
    return root


@pytest.fixture
def torch_threads():
    """The check trains on one thread (its own [runtime] threads), whatever the worker ran before;
    the worker's thread count is put back afterwards."""
    import torch

    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


@pytest.mark.slow
def test_base_flow_reproduces_its_training_rows_when_executed(one_scene, tmp_path, torch_threads):
    cfg = tmp_path / "overfit.toml"
    cfg.write_text(CONFIG.format(steps=STEPS))
    run, ev = tmp_path / "run", tmp_path / "eval"
    assert main(["pretrain", str(one_scene), "--config", str(cfg), "--out", str(run), "--no-progress"]) == 0
    assert main(["evaluate", str(one_scene), str(run / "flow.pt"), "--config", str(cfg), "--out", str(ev)]) == 0
    rows = {r["method"]: r for r in csv.DictReader((ev / "results.csv").open())}
    flow, expert = rows["base_flow"], rows["expert"]
    n = int(flow["tasks"])
    assert n >= 6, f"the one-scene dataset has only {n} il rows"
    assert float(flow["success"]) >= 80.0, flow
    # the median final end-effector error (m): a fit lands well inside the 4 cm tolerance, not at it
    assert float(flow["ee_pos_error_m"]) <= 0.02, flow["ee_pos_error_m"]
    assert abs(float(flow["base_m"]) / float(expert["base_m"]) - 1.0) <= 0.10, (flow["base_m"], expert["base_m"])
