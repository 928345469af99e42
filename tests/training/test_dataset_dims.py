"""The networks take H (and G) from the dataset's manifest, not from constants of the code:
a dataset of 20-waypoint chunks pretrains and post-trains without editing anything."""

from __future__ import annotations

import pytest
import torch

from tests.training.conftest import MINI_MODEL_TOML, write_tiny_dataset
from training.checkpoint import config_of, flow_policy_from, load_checkpoint
from training.cli import main


@pytest.mark.slow
def test_a_dataset_with_another_horizon_trains(tmp_path, capsys):
    ds = tmp_path / "h20"
    man = write_tiny_dataset(ds, n_points=96, sizes={"il": 8, "rl": 8, "seen": 2, "unseen": 2}, horizon=20)
    assert man["dims"]["H"] == 20
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(MINI_MODEL_TOML + "[pretrain]\nbatch_size = 4\nmax_steps = 2\n[posttrain]\nbatch_size = 4\n"
                   "total_updates = 2\nwarmup_updates = 1\nt_cf = 1\neval_every = 2\neval_batches = 1\n")
    assert main(["pretrain", str(ds), "--out", str(tmp_path), "--config", str(cfg), "--no-progress"]) == 0
    blob = load_checkpoint(tmp_path / "flow.pt", kind="flow")
    assert config_of(blob).model.horizon == 20
    policy = flow_policy_from(blob)
    from training.data import ShardDataset

    batch = next(iter(ShardDataset(ds, "seen", batch_size=2)))
    with torch.no_grad():
        assert policy.sample_local(batch, steps=2).shape == (2, 20, 9)
    assert main(["posttrain", str(ds), "--flow", str(tmp_path / "flow.pt"), "--method", "rlmm_flow", "awr",
                 "--out", str(tmp_path), "--config", str(cfg), "--no-progress"]) == 0
    capsys.readouterr()
