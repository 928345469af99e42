"""The goal frame (training/models/goal_frame.py) against scipy's rotations, and its round trips."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from training.data.transforms import action_to_local
from training.models.goal_frame import GoalFrame, goal_yaw


def _goals(n, seed=0, G=4):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed)
    q = R.as_quat()[:, [3, 0, 1, 2]]  # wxyz
    pos = rng.uniform(-4, 4, (n, 3))
    pts = pos[:, None] + rng.normal(0, 0.05, (n, G, 3))
    return torch.tensor(np.concatenate([pos, q, pts.reshape(n, -1)], axis=1)), R


def test_yaw_is_the_horizontal_direction_of_the_approach_axis():
    goal, R = _goals(500)
    m = R.as_matrix()
    yaw = goal_yaw(goal[:, 3:7]).numpy()
    x_h = np.hypot(m[:, 0, 0], m[:, 1, 0])
    use_x = x_h >= 0.3
    np.testing.assert_allclose(np.cos(yaw[use_x]), m[use_x, 0, 0] / x_h[use_x], atol=1e-9)
    np.testing.assert_allclose(np.sin(yaw[use_x]), m[use_x, 1, 0] / x_h[use_x], atol=1e-9)
    # near-vertical approach axis: the y axis (turned by -90 deg) defines it
    y_dir = np.arctan2(m[~use_x, 1, 1], m[~use_x, 0, 1]) - math.pi / 2
    np.testing.assert_allclose(np.cos(yaw[~use_x]), np.cos(y_dir), atol=1e-9)


def test_the_goal_sits_at_the_origin_with_its_yaw_removed():
    goal, R = _goals(200)
    gf = GoalFrame(goal)
    g = gf.goal_in(goal)
    np.testing.assert_allclose(g[:, :2].numpy(), 0.0, atol=1e-9)
    np.testing.assert_allclose(g[:, 2].numpy(), goal[:, 2].numpy())
    np.testing.assert_allclose(goal_yaw(g[:, 3:7]).numpy(), 0.0, atol=1e-9)
    # the quaternion is R_z(-psi) R, checked with scipy
    expect = (Rotation.from_euler("z", -gf.yaw.numpy()[:, None]) * R).as_quat()[:, [3, 0, 1, 2]]
    sign = np.sign((expect * g[:, 3:7].numpy()).sum(1, keepdims=True))
    np.testing.assert_allclose(g[:, 3:7].numpy() * sign, expect, atol=1e-9)
    # goal points move with the frame: their offsets from the goal keep their lengths
    off0 = goal[:, 7:].reshape(-1, 4, 3) - goal[:, None, :3]
    off1 = g[:, 7:].reshape(-1, 4, 3) - g[:, None, :3]
    np.testing.assert_allclose(off0.norm(dim=-1).numpy(), off1.norm(dim=-1).numpy(), atol=1e-9)


def test_chunks_round_trip_and_agree_with_the_point_transform():
    goal, _ = _goals(16, seed=3)
    rng = np.random.default_rng(1)
    world = torch.tensor(np.cumsum(rng.normal(0, 0.1, (16, 50, 9)), axis=1))
    local = action_to_local(world)
    gf = GoalFrame(goal)
    a = gf.chunk_in(local)
    torch.testing.assert_close(gf.chunk_out(a), local, atol=1e-12, rtol=0)
    torch.testing.assert_close(a[..., 3:], local[..., 3:])  # arm joints unchanged
    pts = torch.cat([local[..., :2], torch.zeros(16, 50, 1, dtype=torch.float64)], dim=-1)
    torch.testing.assert_close(gf.points_in(pts)[..., :2], a[..., :2], atol=1e-12, rtol=0)
    # row 0 of every chunk is the robot frame's origin: the start features say where that is
    f = gf.start_features()
    torch.testing.assert_close(f[:, :2], a[:, 0, :2], atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.atan2(f[:, 3], f[:, 2]), torch.atan2(torch.sin(a[:, 0, 2]), torch.cos(a[:, 0, 2])), atol=1e-12, rtol=0)


@pytest.mark.parametrize("frame", ["start", "goal"])
def test_policy_target_and_to_local_invert_each_other(frame):
    from tests.training.conftest import make_batch, tiny_config
    from training.models.flow_policy import FlowPolicy

    cfg = tiny_config().model
    cfg.action_frame = frame
    p = FlowPolicy(cfg, torch.zeros(9), torch.ones(9) * 2.0)
    b = make_batch(4)
    torch.testing.assert_close(p.to_local(p.target(b), b["obs_goal"]), b["action_local"].float(), atol=1e-5, rtol=0)
    row0 = p.to_local(p.anchor(b["obs_state"], b["obs_goal"])[:, None], b["obs_goal"])[:, 0]
    torch.testing.assert_close(row0, b["action_local"][:, 0].float(), atol=1e-5, rtol=0)
    out = p.sample_local(b, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(out[:, 0], b["action_local"][:, 0].float(), atol=1e-6, rtol=0)


def test_a_goal_frame_policy_pretrains_and_every_method_posttrains_on_it(tmp_path):
    """The goal frame and per-waypoint statistics end to end: pretraining stores [H, 9] statistics,
    every post-training method updates through both stages (s' anchored in its own goal frame), and
    its executed action is a start-frame chunk whose row 0 is the current configuration."""
    from tests.training.conftest import SyntheticSource, make_batch, tiny_config
    from training.checkpoint import config_of, flow_policy_from, load_checkpoint
    from training.evaluate import method_policy
    from training.normalization import streaming_stats
    from training.posttrain import METHODS
    from training.posttrain.loop import build_method
    from training.pretrain import pretrain

    torch.manual_seed(0)
    cfg = tiny_config(max_steps=20)
    cfg.model.action_frame, cfg.model.normalization = "goal", "waypoint"
    src = SyntheticSource(n_batches=2, B=8)
    stats = streaming_stats(src(0), "goal", "waypoint")
    assert stats[0].shape == (50, 9)
    ckpt = pretrain(cfg, src, tmp_path, action_stats=stats, progress=False, log=lambda s: None)["checkpoint"]
    blob = load_checkpoint(ckpt)
    assert (config_of(blob).model.action_frame, config_of(blob).model.normalization) == ("goal", "waypoint")
    assert tuple(flow_policy_from(blob).action_mean.shape) == (50, 9)
    batch = make_batch(4, seed=5)
    for name in METHODS:
        cfg.posttrain.warmup_updates = 1
        m = build_method(name, cfg, blob)
        for t in (1, 2, 3):
            logs = m.update(batch, t)
            assert all(math.isfinite(v) for v in logs.values()), (name, logs)
        a = method_policy(m, name).act_local(batch)
        torch.testing.assert_close(a[:, 0], batch["action_local"][:, 0].float(), atol=1e-6, rtol=0)
        assert torch.isfinite(a).all()


def test_per_waypoint_heading_spread_is_angular():
    """Two end headings 2 pi apart are one end pose: the per-waypoint std of the heading counts
    their spread as an angle (circular std), while x, y and the arm keep the linear std."""
    from training.normalization import streaming_stats

    rng = np.random.default_rng(0)
    B = 400
    a = torch.tensor(rng.normal(0, 0.3, (B, 50, 9)))
    th_end = rng.normal(0, 0.2, B) + 2 * math.pi * rng.choice([-1, 0, 1], B, p=[0.1, 0.8, 0.1])
    a[:, -1, 2] = torch.tensor(th_end)
    batches = [{"action_local": a[i:i + 100], "obs_goal": torch.zeros(100, 19)} for i in range(0, B, 100)]
    mean, std = streaming_stats(batches, "start", "waypoint")
    assert mean.shape == std.shape == (50, 9)
    np.testing.assert_allclose(std[-1, 2], 0.2, rtol=0.15)  # the angular spread, not ~2.8 rad
    assert np.std(th_end) > 2.0
    np.testing.assert_allclose(std[:, :2], a[..., :2].numpy().std(0), rtol=1e-9)  # linear elsewhere
    np.testing.assert_allclose(std[:-1, 2], a[:, :-1, 2].numpy().std(0), rtol=0.05)  # concentrated: the two agree
    _, std_c = streaming_stats(batches, "start", "channel")
    np.testing.assert_allclose(std_c, a.reshape(-1, 9).numpy().std(0), rtol=1e-9)  # per channel: linear
