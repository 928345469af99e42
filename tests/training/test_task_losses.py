"""The torch FK (training/models/kinematics.py) against the numpy chain and pinocchio, and the
goal-point loss (training/task_losses.py): zero where the chunk ends on the target, differentiable,
the same in both policy frames, and wired into pretraining."""

import numpy as np
import pytest
import torch

from planner.robot import kinematics as K
from planner.robot.model import load_robot
from training.configs import ModelConfig
from training.task_losses import GoalPointLoss
from training.models.flow_policy import FlowPolicy
from training.models.kinematics import TorchChain
from training.normalization import streaming_stats
from training.pretrain import pretrain

from tests.training.conftest import SyntheticSource, make_batch, tiny_config


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _configs(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    base = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-np.pi, np.pi, n)])
    arm = rng.uniform(robot.arm_lower, robot.arm_upper, (n, 6))
    return np.concatenate([base, arm], axis=1)


def test_goal_points_match_pinocchio_and_the_numpy_chain(robot):
    from planner.robot.check import pinocchio_reference

    q = _configs(robot, 200)
    got = TorchChain(robot).goal_points(torch.tensor(q)).numpy()
    np.testing.assert_allclose(got, pinocchio_reference(robot, q)["goal_points"], atol=1e-9)
    np.testing.assert_allclose(got, K.goal_points(robot, q), atol=1e-10)
    # not vacuous: one joint moved by 1 mrad moves the points measurably
    q[:, 5] += 1e-3
    assert np.abs(TorchChain(robot).goal_points(torch.tensor(q)).numpy() - got).max() > 1e-5


def test_fk_is_differentiable(robot):
    chain = TorchChain(robot)
    q = torch.tensor(_configs(robot, 3, seed=2), requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: chain.goal_points(x), (q,), eps=1e-6, atol=1e-5)


def _policy_and_chunk(robot, frame, normalization, B=6):
    """A policy with per-sample statistics and a batch whose goal sits exactly where its chunk's
    last waypoint puts the gripper."""
    cfg = ModelConfig(stage_points=(32, 8), stage_dims=(16, 32), sampling="grid", stage_voxel_m=(0.3, 0.8), knn_k=8,
                      width=32, heads=2, flow_layers=1, critic_layers=1, steer_layers=1, action_frame=frame,
                      normalization=normalization)  # fmt: skip
    batch = make_batch(B, seed=4)
    local = batch["action_local"].clone()
    local[:, 1:, 3:] = torch.tensor(_configs(robot, B, seed=5)[:, 3:], dtype=torch.float32)[:, None]
    batch["action_local"] = local
    pts = TorchChain(robot, torch.float32).goal_points(local[:, -1])
    batch["obs_goal"] = torch.cat([batch["obs_goal"][:, :7], pts.reshape(B, -1)], dim=-1)
    H = local.shape[1]
    shape = (H, 9) if normalization == "waypoint" else (9,)
    policy = FlowPolicy(cfg, torch.full(shape, 0.1), torch.full(shape, 0.7))
    return policy, batch


@pytest.mark.parametrize("frame,normalization", [("start", "channel"), ("goal", "waypoint")])
def test_loss_is_zero_on_target_and_grows_with_the_miss(robot, frame, normalization):
    policy, batch = _policy_and_chunk(robot, frame, normalization)
    loss = GoalPointLoss(robot)
    a1 = policy.target(batch)
    t = torch.ones(a1.shape[0])
    on_target = loss(policy, a1, batch["obs_goal"], t)
    assert float(on_target.max()) < 1e-6
    # 4 cm along x at the last waypoint: exactly one tolerance unit, squared
    moved = batch["action_local"].clone()
    moved[:, -1, 0] += 0.04
    a1_moved = policy.normalize(policy.to_frame(moved, batch["obs_goal"]))
    np.testing.assert_allclose(loss(policy, a1_moved, batch["obs_goal"], t).numpy(), 1.0, rtol=1e-3)
    # the flow time weights it
    np.testing.assert_allclose(loss(policy, a1_moved, batch["obs_goal"], 0.5 * t).numpy(), 0.5, rtol=1e-3)
    # gradients reach the predicted chunk's last waypoint only
    a1_moved.requires_grad_(True)
    loss(policy, a1_moved, batch["obs_goal"], t).sum().backward()
    g = a1_moved.grad
    assert float(g[:, -1].abs().sum()) > 0 and float(g[:, :-1].abs().sum()) == 0.0


def test_pretrain_with_the_goal_loss_trains_and_logs_the_flow_loss(tmp_path):
    cfg = tiny_config(max_steps=6, goal_loss_weight=1.0)
    torch.manual_seed(0)  # the same initial network for both runs
    out = pretrain(cfg, SyntheticSource(n_batches=2), tmp_path, action_stats=(np.zeros(9), np.ones(9)), progress=False,
                   log=lambda s: None)  # fmt: skip
    assert out["step"] == 6 and all(np.isfinite(out["losses"]))
    # the same seed without the goal term logs a different flow loss history only through the
    # parameters (its first step's flow loss is identical: the goal term enters after the forward pass)
    torch.manual_seed(0)
    ref = pretrain(tiny_config(max_steps=6), SyntheticSource(n_batches=2), tmp_path / "ref",
                   action_stats=(np.zeros(9), np.ones(9)), progress=False, log=lambda s: None)  # fmt: skip
    assert out["losses"][0] == pytest.approx(ref["losses"][0], rel=1e-6)
    assert out["losses"][1:] != ref["losses"][1:]


@pytest.mark.parametrize("frame,normalization", [("start", "channel"), ("goal", "waypoint")])
def test_sideways_loss_is_zero_along_the_heading_and_counts_slides_in_tolerance_units(robot, frame, normalization):
    from planner.quality import sideways_m
    from training.task_losses import sideways_loss

    policy, batch = _policy_and_chunk(robot, frame, normalization)
    B = batch["action_local"].shape[0]
    phi = torch.linspace(0, 1.2, 50)
    arc = torch.zeros(B, 50, 9)
    arc[..., 0], arc[..., 1], arc[..., 2] = 2 * torch.sin(phi), 2 * (1 - torch.cos(phi)), phi  # a unicycle arc
    arc[..., 3:] = batch["action_local"][:, :1, 3:]
    t = torch.ones(B)
    a1 = policy.normalize(policy.to_frame(arc, batch["obs_goal"]))
    assert float(sideways_loss(policy, a1, batch["obs_goal"], t).max()) < 1e-6
    slid = arc.clone()
    slid[:, 30:, 1] -= 0.04 * torch.cos(phi[29])  # one segment slides 4 cm across its heading
    slid[:, 30:, 0] += 0.04 * torch.sin(phi[29])
    a1 = policy.normalize(policy.to_frame(slid, batch["obs_goal"]))
    got = sideways_loss(policy, a1, batch["obs_goal"], t)
    np.testing.assert_allclose(got.numpy(), 1.0, rtol=2e-2)  # (4 cm / tol)^2
    # the same quantity as the evaluation's "Planned sideways (m)", summed there as |lat|
    assert sideways_m(slid[0].double().numpy()) == pytest.approx(0.04, rel=2e-2)


# --- the collision loss -------------------------------------------------------------------------


def _box_esdf(centre, half, res=0.05, lo=(-3, -3, -0.5), hi=(3, 3, 2.0)):
    """The exact signed distance to one axis-aligned box, sampled on a grid."""
    from planner.world.esdf import ESDF

    axes = [np.arange(a, b + 1e-9, res) for a, b in zip(lo, hi)]
    P = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    q = np.abs(P - np.asarray(centre)) - np.asarray(half)
    out = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    return ESDF(np.asarray(lo, float), res, out)


def test_torch_esdf_is_the_numpy_field_and_its_gradient():
    from training.task_losses import TorchESDF

    e = _box_esdf((0.5, 0.0, 0.4), (0.2, 0.3, 0.4))
    te = TorchESDF(e, torch.float64)
    p = np.random.default_rng(0).uniform(-3.5, 3.5, (500, 3))  # some outside the grid (clamped)
    np.testing.assert_allclose(te.query(torch.tensor(p)).numpy(), e.query(p), atol=1e-12)
    pt = torch.tensor(p[:200] * 0.5, requires_grad=True)  # inside the grid
    te.query(pt).sum().backward()
    np.testing.assert_allclose(pt.grad.numpy(), e.query_grad(p[:200] * 0.5)[1], atol=1e-9)


class _Store:
    def __init__(self, esdf):
        self.esdf = esdf

    def load(self, sid):
        from types import SimpleNamespace

        return SimpleNamespace(esdf=self.esdf)


def test_collision_loss_is_the_planner_penalty_on_the_spheres(robot):
    from planner.costs import collision_penalty
    from planner.costs.terms import EPS_C
    from training.task_losses import CollisionLoss

    policy, batch = _policy_and_chunk(robot, "goal", "waypoint", B=2)
    B = 2
    batch["start_q"] = torch.zeros(B, 9)
    batch["scene_id"] = ["far", "near"]
    local = batch["action_local"]
    # scene "far": a box 2.5 m away from everything the chunk reaches; "near": a box on the first waypoint
    far, near = _box_esdf((-2.7, -2.7, 0.3), (0.1, 0.1, 0.1)), _box_esdf((0.0, 0.0, 0.3), (0.3, 0.3, 0.3))
    loss = CollisionLoss.__new__(CollisionLoss)
    loss.chain, loss.stride = TorchChain(robot, torch.float32), 1
    loss._esdf = {}
    stores = {"far": _Store(far), "near": _Store(near)}
    loss.store = type("S", (), {"load": lambda self, sid: stores[sid].load(sid)})()
    a1 = policy.target(batch)
    got = loss(policy, a1, batch, torch.tensor([1.0, 0.5]))
    # by hand: the spheres of every waypoint against the exact box distance
    c = K.sphere_centers(robot, local.double().numpy())  # start pose at the origin: local = world
    want = []
    for b, e in enumerate((far, near)):
        delta = e.query(c[b]) - robot.spheres.radius
        want.append(collision_penalty(delta).sum() / EPS_C)
    np.testing.assert_allclose(got.detach().numpy(), [want[0], 0.5 * want[1]], rtol=1e-4, atol=1e-6)
    assert want[0] < 1e-6 < want[1]
    # differentiable into the chunk
    a1 = a1.clone().requires_grad_(True)
    loss(policy, a1, batch, torch.ones(2)).sum().backward()
    assert float(a1.grad[1].abs().sum()) > 0 and float(a1.grad[0].abs().sum()) == 0.0


def test_the_collision_loss_without_a_scene_store_is_one_clear_error(tmp_path):
    from training.errors import TrainingError

    with pytest.raises(TrainingError, match="scene store"):
        pretrain(tiny_config(max_steps=2, collision_loss_weight=1.0), SyntheticSource(n_batches=1), tmp_path,
                 action_stats=(np.zeros(9), np.ones(9)), progress=False, log=lambda s: None)  # fmt: skip


def test_the_objective_is_the_flow_loss_plus_the_weighted_terms(robot):
    from training.configs import PretrainConfig
    from training.task_losses import ChunkObjective, sideways_loss

    policy, batch = _policy_and_chunk(robot, "goal", "waypoint")
    a1 = policy.target(batch)
    a1_hat = a1 + 0.3 * torch.randn_like(a1)
    flow, t = torch.rand(a1.shape[0]) * 100, torch.rand(a1.shape[0])
    total, terms = ChunkObjective(PretrainConfig(goal_loss_weight=3.0, sideways_loss_weight=2.0), robot=robot)(
        policy, flow, a1_hat, batch, t)
    goal = GoalPointLoss(robot)(policy, a1_hat, batch["obs_goal"], t)
    side = sideways_loss(policy, a1_hat, batch["obs_goal"], t)
    assert set(terms) == {"goal", "sideways"} and bool((goal > 0).all()) and bool((side > 0).all())
    torch.testing.assert_close(total, flow + 3.0 * goal + 2.0 * side)
    alone, none = ChunkObjective(PretrainConfig())(policy, flow, a1_hat, batch, t)  # the paper's L_FM alone
    assert none == {} and torch.equal(alone, flow)


@pytest.mark.parametrize("method", ["awr", "iql"])
def test_action_space_baselines_fine_tune_with_the_pretraining_objective(tmp_path, method):
    """AWR / IQL weigh the same per-sample objective the policy was pretrained with: with a goal
    weight their policy loss is w_b * (L_FM + w_goal L_goal), not the flow loss alone."""
    from training.checkpoint import load_checkpoint
    from training.posttrain.loop import build_method
    from training.task_losses import ChunkObjective

    torch.manual_seed(0)
    src = SyntheticSource(n_batches=2, B=8)
    ckpt = pretrain(tiny_config(max_steps=4), src, tmp_path, action_stats=streaming_stats(src(0)), progress=False,
                    log=lambda s: None)["checkpoint"]  # fmt: skip
    losses = {}
    for w in (0.0, 20.0):
        cfg = tiny_config(goal_loss_weight=w)
        m = build_method(method, cfg, load_checkpoint(ckpt))
        batch, weights = make_batch(8, seed=3), torch.rand(8) + 0.5
        feat = m.encode(batch)
        state = m.gen.get_state()
        losses[w] = m.weighted_policy_loss(feat, batch, weights)
        m.gen.set_state(state)  # the same a_0 and t, drawn again, for the reference
        a1 = m.flow.target(batch)
        a0 = torch.randn(a1.shape, generator=m.gen)
        pc = cfg.pretrain
        t = torch.sigmoid(torch.randn(a1.shape[0], generator=m.gen) * pc.time_sigma + pc.time_mu)
        flow, a1_hat = m.flow.flow_terms(feat, a1, a0, t)
        ref = ChunkObjective(pc)(m.flow, flow, a1_hat, batch, t)[0]
        torch.testing.assert_close(losses[w], (weights * ref).mean())
    assert losses[20.0] > losses[0.0]
