"""Pretraining lowers the flow loss, checkpoints carry config + normalisation, resume continues."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.training.conftest import SyntheticSource, tiny_config
from training.checkpoint import config_of, flow_policy_from, load_checkpoint
from training.errors import CheckpointError
from training.normalization import streaming_stats
from training.pretrain import pretrain


def _run(tmp_path, steps, source, resume=False):
    cfg = tiny_config(max_steps=steps)
    stats = streaming_stats(source(0), cfg.model.action_frame, cfg.model.normalization)
    return pretrain(cfg, source, tmp_path, action_stats=stats, stats_source="streaming pass", resume=resume,
                    progress=False, log=lambda s: None)


def _eval_loss(policy, batches, seed=123):
    g = torch.Generator().manual_seed(seed)
    total = 0.0
    with torch.no_grad():
        for b in batches:
            a1 = policy.target(b)
            a0 = torch.randn(a1.shape, generator=g)
            t = torch.sigmoid(torch.randn(a1.shape[0], generator=g) * 1.2 - 1.2)
            total += policy.flow_loss(policy.encode(b), a1, a0, t).mean().item()
    return total / len(batches)


@pytest.mark.parametrize("steps", [pytest.param(300, marks=pytest.mark.slow), 80])
def test_a_few_hundred_cpu_steps_lower_the_flow_loss(tmp_path, steps):
    torch.manual_seed(0)
    source = SyntheticSource(n_batches=4, B=8)
    fresh = _run(tmp_path / "fresh", 1, source)
    before = _eval_loss(flow_policy_from(load_checkpoint(fresh["checkpoint"])), source.batches)
    out = _run(tmp_path / "long", steps, source)
    after = _eval_loss(flow_policy_from(load_checkpoint(out["checkpoint"])), source.batches)
    assert out["step"] == steps
    assert after < (0.5 if steps >= 300 else 0.8) * before, (before, after)
    assert np.mean(out["losses"][-20:]) < np.mean(out["losses"][:20])


def test_checkpoint_carries_config_and_stats_and_resume_continues(tmp_path):
    source = SyntheticSource(n_batches=3, B=4)
    first = _run(tmp_path, 5, source)
    blob = load_checkpoint(first["checkpoint"], kind="flow")
    assert config_of(blob).model == tiny_config().model
    mean, std = streaming_stats(source(0))
    policy = flow_policy_from(blob)
    np.testing.assert_allclose(policy.action_mean.numpy(), mean, rtol=1e-6, atol=1e-6)
    assert blob["meta"]["action_stats_source"] == "streaming pass"
    assert (blob["state"]["epoch"], blob["state"]["batch_in_epoch"]) == (1, 2)  # 5 steps of 3-batch epochs
    cfg = tiny_config(max_steps=9)
    out = pretrain(cfg, source, tmp_path, resume=True, progress=False, log=lambda s: None)
    assert out["step"] == 9 and len(out["losses"]) == 4
    with pytest.raises(CheckpointError):
        load_checkpoint(first["checkpoint"], kind="posttrain")
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "missing.pt")
