"""Synthetic batches of exactly the ARCHITECTURE.md "Training batch" shape, and tiny configs.

The synthetic task is learnable: the expert chunk moves the base linearly toward the goal
position (in the robot frame) and the arm linearly toward a goal-dependent posture, plus noise;
the reward is higher the closer the chunk's end is to that, so critics have signal to learn.
"""

from __future__ import annotations

import pytest
import torch

from training.configs import EvaluateConfig, ModelConfig, PosttrainConfig, PretrainConfig, TrainingConfig

torch.set_num_threads(2)

N_ROBOT, N_TARGET, N_SCENE = 512, 256, 2048  # default point counts (N = 2816)
G = 4


def make_batch(B: int, n_points: tuple[int, int, int] = (32, 16, 80), seed: int = 0, noise: float = 0.05) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    N = sum(n_points)
    types = torch.cat([torch.full((n,), k, dtype=torch.int64) for k, n in enumerate(n_points)]).expand(B, N).clone()

    def obs(prefix: str) -> dict[str, torch.Tensor]:
        pts = torch.rand(B, N, 3, generator=g) * torch.tensor([3.0, 3.0, 1.5]) - torch.tensor([1.5, 1.5, 0.0])
        state = (torch.rand(B, 6, generator=g) - 0.5)
        goal_pos = torch.rand(B, 3, generator=g) * torch.tensor([2.0, 2.0, 1.0]) - torch.tensor([1.0, 1.0, 0.0])
        quat = torch.nn.functional.normalize(torch.randn(B, 4, generator=g), dim=-1)
        goal_pts = goal_pos[:, None] + 0.05 * torch.randn(B, G, 3, generator=g)
        pts[:, n_points[0]:n_points[0] + n_points[1]] = goal_pos[:, None] + 0.05 * torch.randn(B, n_points[1], 3, generator=g)
        return {prefix + "obs_points": pts, prefix + "obs_types": types.clone(), prefix + "obs_state": state,
                prefix + "obs_goal": torch.cat([goal_pos, quat, goal_pts.reshape(B, -1)], dim=-1)}

    s, s_next = obs(""), obs("next_")
    goal = s["obs_goal"][:, :3]
    frac = torch.linspace(0, 1, 50)[None, :, None]
    base_end = torch.cat([goal[:, :2], torch.atan2(goal[:, 1], goal[:, 0])[:, None]], dim=-1)  # [B, 3]
    arm_end = torch.tanh(goal.repeat(1, 2))  # [B, 6]
    arm0 = s["obs_state"]
    local = torch.cat([frac * base_end[:, None], arm0[:, None] + frac * (arm_end - arm0)[:, None]], dim=-1)
    local = local + noise * torch.randn(B, 50, 9, generator=g) * frac  # row 0 stays exact
    local[:, 0, :3] = 0.0
    local[:, 0, 3:] = arm0
    err = (local[:, -1, :3] - base_end).norm(dim=-1) + (local[:, -1, 3:] - arm_end).norm(dim=-1)
    start_q = torch.cat([torch.rand(B, 3, generator=g), arm0], dim=-1)
    return {**s, **s_next, "action": local.clone(), "action_local": local, "reward": 2.0 - 10.0 * err,
            "done": torch.ones(B), "start_q": start_q, "target_goal_points": torch.randn(B, G, 3, generator=g)}


class SyntheticSource:
    """A fixed tiny dataset of ``n_batches`` batches, reshuffled (batch order) per epoch."""

    def __init__(self, n_batches: int = 4, B: int = 8, seed: int = 0, **kw):
        self.batches = [make_batch(B, seed=seed + i, **kw) for i in range(n_batches)]

    def __call__(self, epoch: int):
        order = torch.randperm(len(self.batches), generator=torch.Generator().manual_seed(epoch))
        return [self.batches[i] for i in order]


def tiny_config(**pretrain_kw) -> TrainingConfig:
    return TrainingConfig(
        model=ModelConfig(stage_points=(32, 8), stage_dims=(16, 32), sampling="grid", stage_voxel_m=(0.3, 0.8),
                          knn_k=8, width=32, heads=2, flow_layers=1, critic_layers=1, steer_layers=1),
        pretrain=PretrainConfig(lr=2e-3, batch_size=8, epochs=1000, max_steps=pretrain_kw.pop("max_steps", 20),
                                log_every=0, ckpt_every=0, **pretrain_kw),
        posttrain=PosttrainConfig(lr=1e-3, batch_size=8, total_updates=40, warmup_updates=10, t_cf=20,
                                  eval_every=10, eval_batches=1, ckpt_every=0, log_every=0),
        evaluate=EvaluateConfig(batch_size=8, timing_repeats=2),
    )


@pytest.fixture
def tiny_cfg() -> TrainingConfig:
    return tiny_config()


@pytest.fixture
def source() -> SyntheticSource:
    return SyntheticSource()


def write_tiny_dataset(root, n_points: int = 128, sizes: dict | None = None, seed: int = 0, horizon: int | None = None):
    """A real on-disk dataset (DatasetWriter, synthetic rows) of ``n_points`` points per observation
    (and ``horizon`` waypoints per chunk; default the schema's H)."""
    from pathlib import Path

    import numpy as np

    from datagen.dataset.manifest import robot_info_from_file
    from datagen.dataset.mcap_writer import SphereModel
    from datagen.dataset.synthetic import fake_sphere_centers, make_synthetic_rows, synthetic_scenes
    from datagen.dataset.writer import DatasetWriter, WriteOptions

    sizes = sizes or {"il": 32, "rl": 32, "seen": 8, "unseen": 8}
    robot_file = Path(__file__).resolve().parents[2] / "planner" / "robots" / "z1_tracer.toml"
    dims = {"N": n_points, **({"H": horizon} if horizon else {})}
    scenes = synthetic_scenes(2) + synthetic_scenes(1, "unseen")
    rng = np.random.default_rng(seed)
    w = DatasetWriter(Path(root), {"seed": seed}, robot_info_from_file(robot_file), scenes, dims=dims,
                      seeds={"base": seed}, spheres=SphereModel(np.full(8, 0.06), fake_sphere_centers),
                      options=WriteOptions(row_group_rows=8))
    for split, n in sizes.items():
        ids = ["unseen-000"] if split == "unseen" else ["room-000", "room-001"]
        w.write_shard(split, 0, make_synthetic_rows(n, split, rng, dims=dims, scene_ids=ids))
    return w.finalize()


#: The smallest encoder and networks the commands accept (TOML [model] table), for command tests.
MINI_MODEL_TOML = """
[model]
stage_points = [32, 8]
stage_dims = [16, 32]
sampling = "grid"
stage_voxel_m = [0.3, 0.8]
knn_k = 8
width = 32
heads = 2
flow_layers = 1
critic_layers = 1
steer_layers = 1
"""
