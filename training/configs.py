"""Typed run configurations, loaded strictly from TOML (``pipelines/training/*.toml``).

Field names equal TOML keys, so a typo fails at load with the offending key, and values are
checked against the annotations (``rlmm_core.config.from_table``, the loader of every config);
related fields are checked together in ``__post_init__``. The defaults are the paper's GPU settings (Appendix C,
Table "Principal training and reward hyperparameters"); ``pipelines/training/cpu_small.toml``
shrinks widths, point stages, batch and budgets for this 2-core machine.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from datagen.resources import named_toml, resource_dir
from rlmm_core.config import from_table
from training.errors import ConfigError

from planner.robot.model import DOF as ACTION_DIM  # d = d_w: x, y, theta + the arm joints (the robot's)

PREDICTIONS = ("data", "velocity")  # ModelConfig.prediction
FRAMES = ("start", "goal")  # ModelConfig.action_frame (training/models/goal_frame.py)
NORMALIZATIONS = ("waypoint", "channel")  # ModelConfig.normalization


@dataclass
class ModelConfig:
    """Encoder and network widths, shared by the flow policy, critics and steering network."""

    stage_points: tuple[int, ...] = (512, 128)  # tokens after each Point Transformer stage
    stage_dims: tuple[int, ...] = (64, 128)
    sampling: str = "fps"  # "fps" (paper-faithful, GPU) or "grid" (vectorised, CPU)
    stage_voxel_m: tuple[float, ...] = (0.10, 0.25)  # grid sampling voxel per stage
    knn_k: int = 16
    width: int = 256  # token width of every Transformer
    heads: int = 8
    flow_layers: int = 4
    critic_layers: int = 2
    steer_layers: int = 2
    # What the flow network's head predicts; the loss is the paper's velocity loss either way.
    # "data": the clean chunk a_1, turned into the velocity (a_1_hat - a_t) / (1 - t) (x-prediction,
    # as in JiT, Li & He 2025); "velocity": v directly. docs/DECISIONS.md, "Flow parameterization".
    prediction: str = "data"
    # A whole-chunk head: an MLP from the conditioning (+ flow time) to all H x 9 outputs, added to the
    # per-token head. Memorizes goal -> end pose ~3x more precisely at equal steps (docs/DECISIONS.md).
    chunk_head: bool = True
    # The frame the policy sees and emits: "start" (robot-centric, as the paper describes; the
    # dataset's action_local) or "goal" (a planar frame at the target, training/models/goal_frame.py,
    # what the CPU configurations use). docs/DECISIONS.md, "Training that fits".
    action_frame: str = "start"
    # Action statistics per "channel" (9 values over all waypoints) or per "waypoint" (mean / std of
    # each of the H x 9 entries): per waypoint, the end of a goal-frame chunk (spread ~0.2 m) is not
    # drowned in the loss by its start (spread ~3 m).
    normalization: str = "channel"
    # the dataset's dims (manifest ``dims``), set by ``training pretrain`` from the dataset and
    # kept in every checkpoint's config: H waypoints per chunk, G gripper goal points
    horizon: int = 50
    goal_points: int = 4

    @property
    def goal_dim(self) -> int:
        """Width of ``obs_goal``: position, quaternion wxyz, G goal points."""
        return 3 + 4 + 3 * self.goal_points

    def __post_init__(self) -> None:
        if self.prediction not in PREDICTIONS:
            raise ConfigError(f"model.prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        if self.action_frame not in FRAMES:
            raise ConfigError(f"model.action_frame must be one of {FRAMES}, got {self.action_frame!r}")
        if self.normalization not in NORMALIZATIONS:
            raise ConfigError(f"model.normalization must be one of {NORMALIZATIONS}, got {self.normalization!r}")
        if self.horizon < 3 or self.goal_points < 3:
            raise ConfigError(f"model: horizon {self.horizon} and goal_points {self.goal_points} must be >= 3")
        if len(self.stage_points) != len(self.stage_dims):
            raise ConfigError(f"model: stage_points {self.stage_points} and stage_dims {self.stage_dims} differ in length")
        if self.sampling not in ("fps", "grid"):
            raise ConfigError(f"model.sampling must be 'fps' or 'grid', got {self.sampling!r}")
        if self.sampling == "grid" and len(self.stage_voxel_m) != len(self.stage_points):
            raise ConfigError(f"model.stage_voxel_m {self.stage_voxel_m} needs one voxel per stage {self.stage_points}")
        if self.width % self.heads:
            raise ConfigError(f"model.width {self.width} is not a multiple of model.heads {self.heads}")
        if list(self.stage_points) != sorted(self.stage_points, reverse=True):
            raise ConfigError(f"model.stage_points must decrease, got {self.stage_points}")


@dataclass
class PretrainConfig:
    """Rectified-flow pretraining (Appendix C: Adam, lr 1e-4, batch 256, 2,000 epochs, wd 0)."""

    lr: float = 1e-4
    batch_size: int = 256
    epochs: int = 2000
    max_steps: int = 0  # 0: run all epochs; > 0 stops after this many optimizer steps
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    grad_clip: float = 1.0  # paper silent; 0 disables
    time_mu: float = -1.2  # logit-normal flow time: t = sigmoid(z), z ~ N(mu_t, sigma_t^2)
    time_sigma: float = 1.2
    euler_steps: int = 20
    log_every: int = 50
    ckpt_every: int = 1000
    eval_every: int = 0  # > 0: every this many steps, validation flow loss + executed success (curves.png, flow_best.pt)
    eval_batches: int = 2  # seen batches (fixed) for the validation loss and the executed rollouts
    # Paper silent on both (docs/DECISIONS.md, "Training that fits"): "constant" is the paper's lr
    # throughout; "cosine" decays lr to lr * min_lr_ratio over max_steps after warmup_steps.
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    min_lr_ratio: float = 0.01
    ema_decay: float = 0.0  # > 0: the checkpoint's policy is an exponential moving average of the weights
    max_minutes: float = 0.0  # > 0: stop after this much wall time; the cosine decays over whichever ends first
    # > 0 adds the goal-point loss (training.task_losses; paper: L_FM alone, 0): the predicted chunk's
    # end-effector miss at its last waypoint, in success-tolerance units, times the flow time
    goal_loss_weight: float = 0.0
    # > 0 adds the sideways loss (training.task_losses.sideways_loss; paper: 0): base motion across the
    # predicted heading, which a differential-drive base cannot do
    sideways_loss_weight: float = 0.0
    # > 0 adds the collision loss (training.task_losses.CollisionLoss; paper: 0): the robot's collision
    # spheres along the predicted chunk against the scene's ESDF, with the planner's penalty
    collision_loss_weight: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError(f"pretrain.lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if self.lr_schedule == "cosine" and self.max_steps < 1:
            raise ConfigError("pretrain.lr_schedule = 'cosine' needs pretrain.max_steps > 0 (the length it decays over)")
        if self.max_minutes < 0:
            raise ConfigError(f"pretrain.max_minutes must be >= 0, got {self.max_minutes}")
        if not (self.goal_loss_weight >= 0 and self.sideways_loss_weight >= 0 and self.collision_loss_weight >= 0):
            raise ConfigError(f"pretrain: goal_loss_weight {self.goal_loss_weight}, sideways_loss_weight "
                              f"{self.sideways_loss_weight} and collision_loss_weight {self.collision_loss_weight} must be >= 0")
        if self.warmup_steps < 0 or not 0.0 <= self.min_lr_ratio <= 1.0 or not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"pretrain: warmup_steps {self.warmup_steps} must be >= 0, min_lr_ratio {self.min_lr_ratio} "
                              f"in [0, 1], ema_decay {self.ema_decay} in [0, 1)")
        if self.eval_every < 0 or self.eval_batches < 1:
            raise ConfigError(f"pretrain: eval_every {self.eval_every} must be >= 0 and eval_batches {self.eval_batches} >= 1")
        if self.lr <= 0 or self.batch_size < 1 or self.epochs < 1 or self.euler_steps < 1:
            raise ConfigError(f"pretrain: lr {self.lr}, batch_size {self.batch_size}, epochs {self.epochs}, "
                              f"euler_steps {self.euler_steps} must be positive")
        if self.time_sigma <= 0:
            raise ConfigError(f"pretrain.time_sigma must be > 0, got {self.time_sigma}")


@dataclass
class PosttrainConfig:
    """Algorithm 1 and the baselines (Appendix C: lr 3e-4, batch 256, gamma 0.99, tau 0.005,
    T 100,000, N_pre 20,000, t_cf 50,000, lambda_res 0.1, rho 0.5, 1:1:1, eval every 5,000)."""

    lr: float = 3e-4
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    total_updates: int = 100_000  # T
    warmup_updates: int = 20_000  # N_pre (used by the variants with Q^A warm-up)
    t_cf: int = 50_000
    lambda_res: float = 0.1
    rho: float = 0.5
    log_std_min: float = -5.0  # clamp of log sigma_W (paper silent; SAC's usual range)
    log_std_max: float = 2.0
    eval_every: int = 5_000
    eval_batches: int = 4  # held-out seen batches for the evaluation reward curve
    ckpt_every: int = 5_000
    log_every: int = 100
    grad_clip: float = 1.0
    # action-space baselines (paper silent on their constants; AWR / IQL papers' defaults)
    policy_lr: float = 1e-4  # fine-tuning the flow decoder: the pretraining lr
    awr_beta: float = 1.0  # weight = exp(A / beta)
    awr_max_weight: float = 20.0
    iql_expectile: float = 0.7
    iql_beta: float = 3.0  # weight = exp(beta * A)
    iql_max_weight: float = 100.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.warmup_updates <= self.total_updates:
            raise ConfigError(f"posttrain: need 0 <= warmup_updates ({self.warmup_updates}) <= total_updates ({self.total_updates})")
        if not 0.0 <= self.rho <= 1.0:
            raise ConfigError(f"posttrain.rho must be in [0, 1], got {self.rho}")
        if not 0.0 < self.tau <= 1.0 or not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"posttrain: tau {self.tau} must be in (0, 1], gamma {self.gamma} in [0, 1]")
        if self.log_std_min >= self.log_std_max:
            raise ConfigError(f"posttrain: log_std_min {self.log_std_min} >= log_std_max {self.log_std_max}")
        if not 0.0 < self.iql_expectile < 1.0:
            raise ConfigError(f"posttrain.iql_expectile must be in (0, 1), got {self.iql_expectile}")
        if self.eval_every < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ConfigError(f"posttrain: eval_every {self.eval_every}, batch_size {self.batch_size}, lr {self.lr} must be positive")


@dataclass
class EvaluateConfig:
    """Evaluation with the paper's protocol (Appendix B): executed rollouts per split.

    ``max_chunks = 1`` is the paper's protocol (one chunk executed to its end); larger values
    replan from the new observation when a chunk ends without success, ``replan_every = k``
    after every k executed segments. The controller's rate and horizon are those of
    ``planner.control.MPCSettings`` unless set here."""

    splits: tuple[str, ...] = ("seen", "unseen", "real")  # splits a dataset lacks are skipped
    batch_size: int = 32
    max_tasks: int = 0  # 0: every task of the split
    timing_repeats: int = 20  # single-observation chunks timed for "inference time per chunk"
    seed: int = 0
    expert: bool = True  # also execute the dataset's own chunks (the "expert" row)
    max_chunks: int = 1
    replan_every: int = 0
    draw_rollouts: int = 6  # rollouts drawn in rollouts.png (first successes and failures)
    controller_rate_hz: float = 10.0
    controller_horizon: int = 10

    def __post_init__(self) -> None:
        bad = [s for s in self.splits if s not in ("il", "rl", "seen", "unseen", "real")]
        if bad or not self.splits:
            raise ConfigError(f"evaluate.splits must be among il/rl/seen/unseen/real, got {self.splits}")
        if self.max_chunks < 1 or self.replan_every < 0 or self.draw_rollouts < 0:
            raise ConfigError(f"evaluate: max_chunks {self.max_chunks} must be >= 1, replan_every {self.replan_every} "
                              f"and draw_rollouts {self.draw_rollouts} >= 0")
        if self.replan_every and self.max_chunks < 2:
            raise ConfigError(f"evaluate.replan_every = {self.replan_every} needs max_chunks >= 2 (got {self.max_chunks})")
        if not 1.0 <= self.controller_rate_hz <= 200.0 or not 2 <= self.controller_horizon <= 100:
            raise ConfigError(f"evaluate: controller_rate_hz {self.controller_rate_hz} must be in [1, 200] and "
                              f"controller_horizon {self.controller_horizon} in [2, 100]")


@dataclass
class RuntimeConfig:
    """Where the networks run (``training.runtime``); the paper's GPU run and a CPU run differ here."""

    device: str = "auto"  # "auto" (CUDA when present, else CPU), "cpu", "cuda" or "cuda:N"
    amp: str = "auto"  # "auto" (bf16 autocast on CUDA, fp32 on CPU), "bf16" or "off"
    num_workers: int = 0  # DataLoader worker processes reading shards (0: the training process)
    threads: int = 0  # torch CPU threads (0: torch's default, every core)

    def __post_init__(self) -> None:
        if self.amp not in ("auto", "bf16", "off"):
            raise ConfigError(f"runtime.amp must be 'auto', 'bf16' or 'off', got {self.amp!r}")
        if not (self.device in ("auto", "cpu", "cuda") or (self.device.startswith("cuda:") and self.device[5:].isdigit())):
            raise ConfigError(f"runtime.device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {self.device!r}")
        if self.num_workers < 0 or self.threads < 0:
            raise ConfigError(f"runtime: num_workers {self.num_workers} and threads {self.threads} must be >= 0")


@dataclass
class TrainingConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    posttrain: PosttrainConfig = field(default_factory=PosttrainConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples kept) for checkpoints; ``from_dict`` inverts it."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "config") -> "TrainingConfig":
        return from_table(cls, d, where, ConfigError)


TRAINING_CONFIGS_DIR = resource_dir("pipelines") / "training"


def load_config(path: str | Path) -> TrainingConfig:
    """Read a TOML run configuration (a path or a name); unknown sections or keys raise
    ``ConfigError``."""
    path = named_toml(path, TRAINING_CONFIGS_DIR)
    if not path.is_file():
        have = sorted(x.stem for x in TRAINING_CONFIGS_DIR.glob("*.toml"))
        raise ConfigError(f"config file not found: {path} (named configs: {have})")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return from_table(TrainingConfig, data, str(path), ConfigError)
