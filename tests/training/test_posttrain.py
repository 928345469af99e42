"""Algorithm 1 pieces: CTF before/after t_cf, warm-up isolation, steering beats the prior, variants."""

from __future__ import annotations

import pytest
import torch

from tests.training.conftest import SyntheticSource, make_batch, tiny_config
from training.checkpoint import load_checkpoint
from training.errors import TrainingError
from training.models.latent_steering import CascadedLatentSteering, coarse, ctf
from training.posttrain import METHODS, method_class
from training.posttrain.loop import posttrain
from training.posttrain.curve import RewardCurve, q_reward_hook
from training.pretrain import pretrain
from training.normalization import streaming_stats


@pytest.fixture(scope="module")
def flow_ckpt(tmp_path_factory):
    torch.manual_seed(0)
    src = SyntheticSource(n_batches=4, B=8)
    out = tmp_path_factory.mktemp("flow")
    cfg = tiny_config(max_steps=60)
    return pretrain(cfg, src, out, action_stats=streaming_stats(src(0)), progress=False, log=lambda s: None)["checkpoint"]


def test_ctf_pooling_and_residual_before_and_after_switch():
    w = torch.randn(3, 50, 9)
    wc = coarse(w)
    torch.testing.assert_close(wc, w.mean(dim=1, keepdim=True).expand(3, 50, 9))  # pooled over H only
    assert torch.allclose(wc[:, 0], wc[:, 49])
    before = ctf(w, step=99, t_cf=100, lambda_res=0.1)
    torch.testing.assert_close(before, wc)  # t < t_cf: coarse only, effective dim d_w
    assert torch.linalg.matrix_rank(before[0]) == 1
    after = ctf(w, step=100, t_cf=100, lambda_res=0.1)
    torch.testing.assert_close(after, wc + 0.1 * (w - wc))  # t >= t_cf: residual switched in
    torch.testing.assert_close(after.mean(dim=1), w.mean(dim=1))  # residual is mean-centred
    torch.testing.assert_close(ctf(w, 100, 100, 1.0), w)
    # gradients reach every horizon entry only after the switch
    w.requires_grad_(True)
    ctf(w, 99, 100, 0.1)[:, 0].sum().backward()
    torch.testing.assert_close(w.grad, torch.full_like(w, 1 / 50))


def test_cascaded_steering_starts_at_prior_and_arm_depends_on_base():
    net = CascadedLatentSteering(32, 2, 1, -5.0, 2.0)
    from training.models.point_transformer import ObsFeatures
    feat = ObsFeatures(torch.randn(2, 8, 32), torch.randn(2, 32))
    mu, ls = net(feat)
    assert mu.shape == ls.shape == (2, 50, 9) and mu.abs().max() == 0 and ls.abs().max() == 0
    torch.nn.init.normal_(net.base_head.weight)
    torch.nn.init.normal_(net.arm_head.weight)
    mu_a = net(feat)[0][..., 3:].clone()
    with torch.no_grad():
        net.base_head.bias[:3] += 1.0  # change only the base mean
    assert not torch.allclose(net(feat)[0][..., 3:], mu_a)  # the arm latent follows the base


def _method(name, flow_ckpt, **pc):
    cfg = tiny_config()
    for k, v in pc.items():
        setattr(cfg.posttrain, k, v)
    from training.posttrain.loop import build_method
    return build_method(name, cfg, load_checkpoint(flow_ckpt))


def _params(m):
    return [p.detach().clone() for p in m.parameters()]


def test_qa_warmup_leaves_latent_critic_and_actor_untouched(flow_ckpt):
    m = _method("rlmm_flow", flow_ckpt, warmup_updates=5)
    qw0, pi0, qa0, flow0 = _params(m.qw), _params(m.actor), _params(m.qa), _params(m.flow)
    batch = make_batch(8, seed=7)
    for t in range(1, 6):
        logs = m.update(batch, t)
        assert logs["stage"] == 1.0 and "loss_qw" not in logs
    assert all(torch.equal(a, b) for a, b in zip(qw0, _params(m.qw)))
    assert all(torch.equal(a, b) for a, b in zip(pi0, _params(m.actor)))
    assert all(torch.equal(a, b) for a, b in zip(flow0, _params(m.flow)))  # flow policy frozen
    assert not all(torch.equal(a, b) for a, b in zip(qa0, _params(m.qa)))
    assert m.opt_qw.state == {} and m.opt_pi.state == {}
    logs = m.update(batch, 6)  # stage 2 begins: all three update 1:1:1
    assert logs["stage"] == 2.0 and {"loss_qw", "loss_pi"} <= set(logs)
    assert not all(torch.equal(a, b) for a, b in zip(pi0, _params(m.actor)))


def test_polyak_target_moves_by_tau(flow_ckpt):
    m = _method("rlmm_flow_qa", flow_ckpt)
    tgt0 = _params(m.qa_target)
    m.update(make_batch(8, seed=3), 1)
    for p0, pt, po in zip(tgt0, m.qa_target.parameters(), m.qa.parameters()):
        torch.testing.assert_close(pt, 0.995 * p0 + 0.005 * po)


def test_variants_differ_as_the_table_says(flow_ckpt):
    dsrl = _method("dsrl_na", flow_ckpt)
    assert dsrl.n_pre == 0 and not dsrl.use_ctf and dsrl.latent_tokens == 1 and dsrl.rho == 1.0
    assert _method("rlmm_flow_cf", flow_ckpt).n_pre == 0 and _method("rlmm_flow_cf", flow_ckpt).use_ctf
    qa = _method("rlmm_flow_qa", flow_ckpt)
    assert qa.n_pre == 10 and not qa.use_ctf and qa.latent_tokens == 50
    a = dsrl.policy_action(make_batch(2))
    assert a.shape == (2, 50, 9)
    assert set(METHODS) == {"dsrl_na", "rlmm_flow_qa", "rlmm_flow_cf", "rlmm_flow", "awr", "iql"}
    with pytest.raises(TrainingError, match="unknown post-training method"):
        method_class("ppo")


@pytest.mark.slow  # ~100 s of updates under load
def test_posttrain_raises_steered_latent_value_above_prior(flow_ckpt, tmp_path):
    torch.manual_seed(0)
    src = SyntheticSource(n_batches=4, B=8, seed=100)
    held_out = [make_batch(8, seed=999)]
    cfg = tiny_config()
    cfg.posttrain.total_updates, cfg.posttrain.warmup_updates = 60, 20
    out = posttrain("rlmm_flow", cfg, flow_ckpt, src, tmp_path, eval_hook=q_reward_hook(held_out),
                    progress=False, log=lambda s: None)
    m = out["method"]
    steered, prior = m.latent_values(held_out[0], t=60)
    assert steered > prior, (steered, prior)
    rows = RewardCurve(out["curve"]).rows
    assert [r["step"] for r in rows] == [0, 10, 20, 30, 40, 50, 60]
    assert (tmp_path / "rlmm_flow_eval_curve.png").stat().st_size > 1000
    blob = load_checkpoint(out["checkpoint"], kind="posttrain")
    assert blob["method"] == "rlmm_flow" and blob["state"]["step"] == 60


@pytest.mark.parametrize("name", ["awr", "iql", "dsrl_na", "rlmm_flow_cf"])
def test_every_method_runs_and_resumes(name, flow_ckpt, tmp_path):
    src = SyntheticSource(n_batches=2, B=4, seed=5)
    cfg = tiny_config()
    cfg.posttrain.total_updates, cfg.posttrain.warmup_updates, cfg.posttrain.t_cf = 4, 1, 3
    cfg.posttrain.ckpt_every = 2
    out = posttrain(name, cfg, flow_ckpt, src, tmp_path, progress=False, log=lambda s: None)
    assert len(out["history"]) == 4
    if name in ("awr", "iql"):  # the flow decoder was fine-tuned, its encoder was not
        base = load_checkpoint(flow_ckpt)["modules"]["flow"]
        tuned = load_checkpoint(out["checkpoint"])["modules"]["flow"]
        assert all(torch.equal(base[k], tuned[k]) for k in base if k.startswith("encoder."))
        assert not all(torch.equal(base[k], tuned[k]) for k in base if k.startswith("blocks."))
    cfg.posttrain.total_updates = 6
    more = posttrain(name, cfg, flow_ckpt, src, tmp_path, resume=True, progress=False, log=lambda s: None)
    assert len(more["history"]) == 2
    assert load_checkpoint(more["checkpoint"])["state"]["step"] == 6


def test_posttrain_keeps_the_curves_best_point_and_evaluation_acts_as_at_that_update(flow_ckpt, tmp_path):
    """``<method>_best.pt`` is the evaluation point with the highest executed success (then reward),
    update 0 included; loading it gives the policy of that update, labelled with it."""
    from training.evaluate import load_policy

    successes = iter([10.0, 30.0, 50.0, 20.0, 50.0])  # updates 0, 10, 20, 30, 40: best at 20 (ties keep the first)

    def hook(method, t):
        return {"eval_reward": -1.0, "success": next(successes)}

    src = SyntheticSource(n_batches=2, B=4, seed=5)
    cfg = tiny_config()
    cfg.posttrain.total_updates, cfg.posttrain.warmup_updates, cfg.posttrain.t_cf = 40, 5, 25
    out = posttrain("rlmm_flow", cfg, flow_ckpt, src, tmp_path, eval_hook=hook, progress=False, log=lambda s: None)
    best = load_checkpoint(tmp_path / "rlmm_flow_best.pt", kind="posttrain")
    assert best["state"]["step"] == 20 and load_checkpoint(out["checkpoint"])["state"]["step"] == 40
    pol = load_policy(tmp_path / "rlmm_flow_best.pt")
    assert pol.name == "rlmm_flow@20" and pol.label.endswith("@ 20")
    assert load_policy(out["checkpoint"]).name == "rlmm_flow"
    batch = make_batch(4, seed=11)
    a = pol.act_local(batch)
    assert a.shape == (4, 50, 9) and torch.isfinite(a).all()
    # a fresh run into the same folder never keeps the old run's best point
    successes = iter([5.0, 1.0, 1.0, 1.0, 1.0])
    posttrain("rlmm_flow", cfg, flow_ckpt, src, tmp_path, eval_hook=hook, progress=False, log=lambda s: None)
    assert load_checkpoint(tmp_path / "rlmm_flow_best.pt")["state"]["step"] == 0
