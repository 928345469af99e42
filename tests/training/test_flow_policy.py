"""Flow loss formula, logit-normal time, Euler sampler and anchoring, encoder shapes."""

from __future__ import annotations

import torch

from tests.training.conftest import N_ROBOT, N_SCENE, N_TARGET, make_batch, tiny_config
from training.models.flow_policy import FlowPolicy, logit_normal_time
from training.models.point_transformer import farthest_point_sample, grid_sample


def _policy() -> FlowPolicy:
    return FlowPolicy(tiny_config().model, torch.zeros(9), torch.ones(9))


def test_flow_loss_matches_formula_on_hand_built_batch():
    torch.manual_seed(0)
    p = _policy()
    feat = p.encode(make_batch(3))
    a1 = torch.arange(3 * 50 * 9, dtype=torch.float32).reshape(3, 50, 9) / 100.0
    a0 = torch.linspace(-1, 1, 3 * 50 * 9).reshape(3, 50, 9)
    t = torch.tensor([0.0, 0.25, 0.9])
    got = p.flow_loss(feat, a1, a0, t)
    for b in range(3):
        a_t = (1 - t[b]) * a0[b] + t[b] * a1[b]
        v = p.velocity(feat.index(slice(b, b + 1)), a_t[None], t[b:b + 1])[0]
        want = ((v - (a1[b] - a0[b])) ** 2).sum()
        torch.testing.assert_close(got[b], want, rtol=1e-5, atol=1e-4)
    # a field that is exactly a_1 - a_0 gives zero loss: the target is the straight-line velocity
    p.predict = lambda f, a, tt: (a1 - a0, a)  # type: ignore[method-assign]
    assert p.flow_loss(feat, a1, a0, t).abs().max() == 0


def test_logit_normal_time_statistics():
    t = logit_normal_time(200_000, -1.2, 1.2, torch.Generator().manual_seed(0))
    z = torch.logit(t.double())
    assert abs(z.mean().item() + 1.2) < 0.01 and abs(z.std().item() - 1.2) < 0.01
    assert 0 < t.min() and t.max() < 1 and t.median() < 0.5  # mu < 0 leans to the noise end


def test_twenty_euler_steps_of_known_fields_land_where_they_should():
    p = _policy()
    batch = make_batch(2)
    feat = p.encode(batch)
    anchor = p.anchor(batch["obs_state"], batch["obs_goal"])
    w = torch.randn(2, 50, 9)
    c = torch.randn(2, 50, 9)
    p.velocity = lambda f, a, t: c  # type: ignore[method-assign]  # constant field: a_1 = w + c
    out = p.decode(feat, w, anchor, steps=20)
    torch.testing.assert_close(out[:, 1:], (w + c)[:, 1:], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out[:, 0], anchor)
    target = torch.randn(2, 50, 9)
    p.velocity = lambda f, a, t: (target - a) / (1 - t)[:, None, None]  # rectified field toward target
    out = p.decode(feat, w, anchor, steps=20)
    torch.testing.assert_close(out[:, 1:], target[:, 1:], rtol=1e-4, atol=1e-4)
    calls = []
    p.velocity = lambda f, a, t: calls.append(t.clone()) or torch.zeros_like(a)  # type: ignore[method-assign]
    p.decode(feat, w, anchor, steps=20)
    assert len(calls) == 20 and torch.allclose(torch.stack(calls)[:, 0], torch.arange(20) / 20.0)


def test_sampled_chunk_is_anchored_to_current_configuration():
    p = FlowPolicy(tiny_config().model, torch.randn(9), torch.rand(9) + 0.5)
    batch = make_batch(4)
    a = p.sample_local(batch)
    assert a.shape == (4, 50, 9)
    assert torch.equal(a[:, 0, :3], torch.zeros(4, 3))
    assert torch.equal(a[:, 0, 3:], batch["obs_state"])


def test_encoder_on_default_point_count_and_samplers():
    cfg = tiny_config().model
    p = FlowPolicy(cfg, torch.zeros(9), torch.ones(9))
    batch = make_batch(2, n_points=(N_ROBOT, N_TARGET, N_SCENE))
    assert batch["obs_points"].shape == (2, 2816, 3)
    feat = p.encode(batch)
    assert feat.tokens.shape == (2, cfg.stage_points[-1], cfg.width) and feat.cond.shape == (2, cfg.width)
    xyz = batch["obs_points"]
    for idx in (farthest_point_sample(xyz, 64), grid_sample(xyz, 64, 0.2)):
        assert idx.shape == (2, 64)
        assert all(len(set(row.tolist())) == 64 for row in idx)  # no duplicates
    # FPS keeps points spread: min pairwise distance of FPS picks beats a contiguous block's
    fps = xyz[0, farthest_point_sample(xyz, 64)[0]]
    block = xyz[0, :64]
    def min_gap(p):
        return (torch.cdist(p, p) + 1e9 * torch.eye(len(p))).min()
    assert min_gap(fps) > min_gap(block)


class _ConstantHead(torch.nn.Module):
    """A head that ignores its input and predicts one fixed chunk."""

    def __init__(self, chunk: torch.Tensor):
        super().__init__()
        self.chunk = chunk

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.chunk.expand(x.shape[0], -1, -1)


def test_data_prediction_head_gives_the_rectified_velocity_and_lands_on_its_prediction():
    p = _policy()
    assert p.prediction == "data"  # the default (docs/DECISIONS.md, "Flow parameterization")
    batch = make_batch(2)
    feat = p.encode(batch)
    target = torch.randn(1, 50, 9)
    p.head = _ConstantHead(target)
    a_t, t = torch.randn(2, 50, 9), torch.tensor([0.3, 0.9])
    torch.testing.assert_close(p.velocity(feat, a_t, t), (target - a_t) / (1 - t)[:, None, None])
    # near t = 1 the divisor is clamped: the velocity stays finite however close t gets
    assert torch.isfinite(p.velocity(feat, a_t, torch.tensor([1.0, 0.999999]))).all()
    out = p.decode(feat, torch.randn(2, 50, 9), p.anchor(batch["obs_state"], batch["obs_goal"]), steps=20)
    torch.testing.assert_close(out[:, 1:], target.expand(2, -1, -1)[:, 1:], rtol=1e-5, atol=1e-5)
    # the loss is still Appendix C's velocity loss; a head predicting a_1 exactly makes it zero
    a1, a0 = target.expand(2, -1, -1), torch.randn(2, 50, 9)
    assert p.flow_loss(feat, a1, a0, t).abs().max() < 1e-6


def test_velocity_prediction_head_is_the_raw_output():
    cfg = tiny_config().model
    cfg.prediction = "velocity"
    p = FlowPolicy(cfg, torch.zeros(9), torch.ones(9))
    c = torch.randn(1, 50, 9)
    p.head = _ConstantHead(c)
    batch = make_batch(2)
    out = p.velocity(p.encode(batch), torch.randn(2, 50, 9), torch.tensor([0.1, 0.7]))
    torch.testing.assert_close(out, c.expand(2, -1, -1))


def test_neighbour_cache_gives_identical_features_and_never_serves_stale_indices():
    from training.models.point_transformer import NeighbourCache

    torch.manual_seed(0)
    p = _policy()
    batch = make_batch(3)
    batch["episode_id"] = ["a", "b", "c"]
    plain = p.encode(batch)
    p.neighbour_cache = NeighbourCache()
    first, again = p.encode(batch), p.encode(batch)
    assert len(p.neighbour_cache.store) == 3
    for f in (first, again):
        assert torch.equal(f.cond, plain.cond) and torch.equal(f.tokens, plain.tokens)
    # the same episode id with other points (a replanned observation): recomputed, not reused
    moved = dict(batch, obs_points=batch["obs_points"] + 0.3 * torch.randn_like(batch["obs_points"]))
    cached = p.encode(moved)
    p.neighbour_cache = None
    fresh = p.encode(moved)
    assert torch.equal(cached.cond, fresh.cond) and len(p.encoder.neighbourhoods(moved["obs_points"])) == 6
    full = NeighbourCache(max_rows=2)  # too small for the batch: computed, nothing kept
    p.neighbour_cache = full
    assert torch.equal(p.encode(batch).cond, plain.cond) and not full.store
