"""The smooth output basis and the path-tangent heading (training/models/smooth_basis.py), alone
and inside a policy."""

import math

import numpy as np
import pytest
import torch

from rlmm_core.geometry import arc_controls, arc_poses
from training.models.smooth_basis import heading_from_path


def test_polynomial_projector_is_an_orthogonal_projector_that_keeps_low_degrees():
    from training.models.smooth_basis import polynomial_projector, project

    P = polynomial_projector(50, 12, torch.float64)
    torch.testing.assert_close(P @ P, P, atol=1e-12, rtol=0)
    torch.testing.assert_close(P, P.T, atol=0, rtol=0)
    assert abs(float(torch.trace(P)) - 12) < 1e-9
    x = torch.linspace(-1, 1, 50, dtype=torch.float64)
    smooth = torch.stack([x**k for k in range(12)], dim=-1)[None]  # every degree < 12 survives
    torch.testing.assert_close(project(P, smooth), smooth, atol=1e-9, rtol=0)
    # white jitter is cut to sqrt(K / H) of its energy
    jitter = torch.randn(200, 50, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    ratio = float(project(P, jitter).square().mean() / jitter.square().mean())
    assert abs(ratio - 12 / 50) < 0.03


@pytest.mark.parametrize("normalization", ["channel", "waypoint"])
def test_a_policy_with_a_smooth_basis_samples_chunks_in_its_span(normalization):
    from tests.training.conftest import make_batch
    from training.configs import ModelConfig
    from training.models.flow_policy import FlowPolicy

    cfg = ModelConfig(stage_points=(32, 8), stage_dims=(16, 32), sampling="grid", stage_voxel_m=(0.3, 0.8), knn_k=8,
                      width=32, heads=2, flow_layers=1, critic_layers=1, steer_layers=1, action_frame="goal",
                      normalization=normalization, action_basis=8)  # fmt: skip
    shape = (50, 9) if normalization == "waypoint" else (9,)
    g = torch.Generator().manual_seed(1)
    torch.manual_seed(0)
    policy = FlowPolicy(cfg, torch.randn(shape, generator=g) * 0.3, 0.5 + torch.rand(shape, generator=g)).eval()
    torch.nn.init.normal_(policy.head.weight, std=0.5)  # a far-from-smooth per-token head
    batch = make_batch(4)
    a = policy.sample_local(batch, generator=torch.Generator().manual_seed(2))
    # rows 1..H-1 are a polynomial of degree < 8 (row 0 is the anchored start configuration)
    x = np.linspace(-1, 1, 50)
    V = np.vander(x, 8, increasing=True)[1:]

    def off_span(chunk):  # the least-squares residual of rows 1.. against the span, per unit of the chunk's spread
        c = policy.to_frame(chunk.double(), batch["obs_goal"]).numpy()[:, 1:]
        resid = [np.abs(V @ np.linalg.lstsq(V, ci, rcond=None)[0] - ci).max() for ci in c]
        return max(resid) / np.abs(c - c.mean(1, keepdims=True)).max()

    assert off_span(a) < 1e-4
    unsmooth = FlowPolicy(cfg.__class__(**{**cfg.__dict__, "action_basis": 0}), policy.action_mean, policy.action_std).eval()
    unsmooth.load_state_dict(policy.state_dict())  # the basis is derived, not part of the state
    assert off_span(unsmooth.sample_local(batch, generator=torch.Generator().manual_seed(2))) > 1e-2



def _arc_chunk(B=3, H=50, reverse=False):
    """Chunks whose base drives along circular arcs (radius 1.5 m, 0.1 m steps), arm fixed."""
    k = torch.arange(H, dtype=torch.float64)
    phi = 0.1 * k / 1.5
    x, y = 1.5 * torch.sin(phi), 1.5 * (1 - torch.cos(phi))
    th = phi + (math.pi if reverse else 0.0)
    one = torch.stack([x, y, th] + [torch.full_like(x, 0.2)] * 6, dim=-1)
    return one.expand(B, H, 9).clone()


@pytest.mark.parametrize("reverse", [False, True])
def test_heading_from_path_is_exact_on_arcs_forward_and_reversed(reverse):
    a = _arc_chunk(reverse=reverse)
    noisy = a.clone()
    noisy[:, 1:, 2] += torch.empty(3, 49).uniform_(-1.2, 1.2, generator=torch.Generator().manual_seed(0))  # within pi/2
    out = heading_from_path(noisy)
    torch.testing.assert_close(out[:, :, 2], a[:, :, 2], atol=1e-9, rtol=0)  # the tangent, not the noise
    torch.testing.assert_close(out[:, :, 3:], a[:, :, 3:], atol=0, rtol=0)
    assert float(out[:, 0, 2].sub(noisy[:, 0, 2]).abs().max()) == 0.0  # row 0 (the anchor) is kept


def test_heading_from_path_removes_sideways_motion():
    g = torch.Generator().manual_seed(1)
    t = torch.linspace(0, 1, 50, dtype=torch.float64)
    xy = torch.stack([3 * t + 0.3 * torch.sin(4 * t), 1.2 * t**2], -1)[None].repeat(4, 1, 1)
    tangent = torch.atan2(*torch.gradient(xy, dim=1)[0].unbind(-1)[::-1])
    noise = torch.empty(4, 50, dtype=torch.float64).uniform_(-1.2, 1.2, generator=g)  # free headings within 70 deg: slide
    chunk = torch.cat([xy, (tangent + noise)[..., None], torch.randn(4, 50, 6, generator=g, dtype=torch.float64)], -1)

    def sideways(c):  # unicycle arc fit: how far each arc's end misses the next waypoint (m)
        return max(np.linalg.norm(arc_poses(ci[:-1, :3], *arc_controls(ci[:, :3]).T)[:, :2] - ci[1:, :2], axis=1)[1:].sum()
                   for ci in c.numpy())  # fmt: skip

    assert sideways(chunk) > 0.5
    assert sideways(heading_from_path(chunk)) < 1e-3


def test_heading_is_kept_where_the_base_stands_still():
    a = _arc_chunk(B=1)
    a[:, 10:20, :2] = a[:, 10:11, :2]  # the base stops for 10 waypoints
    a[:, 11:19, 2] = 0.7
    out = heading_from_path(a)
    torch.testing.assert_close(out[:, 12:18, 2], a[:, 12:18, 2], atol=1e-12, rtol=0)
