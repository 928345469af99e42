"""Transformer conditional flow policy over 50 x 9 action chunks (rectified flow, Appendix C).

Callers hand in and get back chunks in the start-relative frame (``action_local``: base x, y, theta
relative to the start pose, arm joints unchanged, row 0 = [0, 0, 0, q_arm]); inside, the policy works
in its ``model.action_frame`` (below) and normalises with the training split's statistics, per
channel or per waypoint (``model.normalization``), so noise a_0 ~ N(0, I) and data a_1 are on one scale. The network sees
50 action tokens (each a waypoint) plus a conditioning token (observation features + flow-time
embedding) and cross-attends to the encoder's point tokens; it outputs one velocity per token.

By default (``model.prediction = "data"``) the head predicts the clean chunk a_1 and the velocity is
(a_1_hat - a_t) / (1 - t); the loss is still Appendix C's ||v - (a_1 - a_0)||^2. Why: with a direct
velocity head the network must reproduce the white noise a_0 inside v (that is the waypoint jitter
that tripled path lengths), and the logit-normal schedule (mu -1.2) almost never shows it t > 0.8,
where the last Euler steps run (flow loss 272 at t = 0.95 against 3 at t = 0.2 on an overfit set).
A data head gets the noise part exactly from a_t, and its last Euler step lands on its own a_1_hat.
With ``model.chunk_head`` an MLP from the conditioning vector to the whole 50 x 9 chunk is added to
the per-token head: the end pose is a function of the goal that the per-token path (the goal only
reaches the tokens as one added vector) learned ~3x less precisely at equal steps (probe: 30 rows,
3,000 steps, final-waypoint error 5.7 -> 1.7 cm; BENCHMARKS.md "Training that fits").

With ``model.action_frame = "goal"`` (the CPU configurations; "start" is the default) every
coordinate the network sees and emits is in a planar frame at the target
(``training.models.goal_frame``): the end of a chunk is then nearly the same pose for every task
instead of a rotation of the whole task. ``target``, ``anchor`` and
``to_local`` convert at the boundary, so callers hand in and get back start-frame chunks.

Sampling (``decode``) is explicit Euler with uniform steps (20 by default) from a_0 = w. The
observation is encoded once and reused by every step. Row 0 is anchored to the current
configuration: after each step it is set to the rectified-flow path of a known row,
(1 - t) w_0 + t a_anchor, which is exactly the anchor at t = 1 and, unlike overwriting it with the
anchor at every step, stays on the path the network was trained on.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from training.configs import ACTION_DIM, ModelConfig
from training.models.goal_frame import START_FEATURES, GoalFrame
from training.models.layers import MLP, Block, sinusoidal_embedding
from training.models.point_transformer import NeighbourCache, ObservationEncoder, ObsFeatures

STD_FLOOR = 1e-3  # per-channel std floor, so a (near) constant channel cannot blow up to 1e6
#: Smallest 1 - t in the data-prediction velocity (a_1_hat - a_t) / (1 - t): the last Euler step
#: of 20 starts at t = 0.95, so sampling never reaches the clamp; training times beyond it do.
ONE_MINUS_T_MIN = 0.05


def build_encoder(cfg: ModelConfig) -> ObservationEncoder:
    state_dim = 6 + (START_FEATURES if cfg.action_frame == "goal" else 0)  # + where the robot starts
    return ObservationEncoder(cfg.stage_points, cfg.stage_dims, cfg.knn_k, cfg.width, cfg.sampling,
                              cfg.stage_voxel_m, state_dim=state_dim, goal_dim=cfg.goal_dim)


def logit_normal_time(n: int, mu: float, sigma: float, generator: torch.Generator | None = None,
                      device: torch.device | str = "cpu") -> torch.Tensor:
    """t = sigmoid(z), z ~ N(mu_t, sigma_t^2) (paper: mu_t = -1.2, sigma_t = 1.2) -> [n]."""
    z = torch.randn(n, generator=generator, device=device) * sigma + mu
    return torch.sigmoid(z)


class FlowPolicy(nn.Module):
    """v_theta(a_t, t, s) and its Euler sampler; carries the action normalisation as buffers."""

    def __init__(self, cfg: ModelConfig, action_mean: torch.Tensor, action_std: torch.Tensor):
        super().__init__()
        D = cfg.width
        self.encoder = build_encoder(cfg)
        # [9] per channel, or [H, 9] per waypoint (``model.normalization``; 9 values are repeated)
        shape = (cfg.horizon, ACTION_DIM) if cfg.normalization == "waypoint" else (ACTION_DIM,)

        def stat(x) -> torch.Tensor:
            x = torch.as_tensor(x, dtype=torch.float32)
            return (x.reshape(ACTION_DIM).expand(shape) if x.numel() == ACTION_DIM else x.reshape(shape)).clone()

        self.register_buffer("action_mean", stat(action_mean))
        self.register_buffer("action_std", stat(action_std).clamp_min(STD_FLOOR))
        self.action_in = nn.Linear(ACTION_DIM, D)
        self.horizon = cfg.horizon  # H of the dataset it is trained on
        self.pos = nn.Parameter(torch.randn(1, cfg.horizon, D) * 0.02)
        self.time_mlp = MLP((D, D, D))
        self.blocks = nn.ModuleList(Block(D, cfg.heads, cross=True) for _ in range(cfg.flow_layers))
        self.ln_out = nn.LayerNorm(D)
        self.head = nn.Linear(D, ACTION_DIM)
        self.prediction = cfg.prediction
        self.action_frame = cfg.action_frame
        self.neighbour_cache: NeighbourCache | None = None  # not a module state: never saved
        self.chunk_head = None
        if cfg.chunk_head:  # zero-initialised last layer: training starts from the per-token head alone
            self.chunk_head = MLP((D, 4 * D, self.horizon * ACTION_DIM))
            nn.init.zeros_(self.chunk_head[-1].weight)
            nn.init.zeros_(self.chunk_head[-1].bias)

    # --- observation and normalisation -------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.action_mean.device

    def encode(self, batch: dict[str, torch.Tensor], prefix: str = "") -> ObsFeatures:
        """Encode ``batch[prefix + 'obs_*']`` (prefix 'next_' for s'), moved to this policy's device.
        With ``self.neighbour_cache`` set and episode ids in the batch, the encoder's neighbour
        indices are computed once per observation and reused (training loops set it)."""
        pts, types, state, goal = (batch[prefix + k].to(self.device) for k in ("obs_points", "obs_types", "obs_state", "obs_goal"))
        if self.action_frame == "goal":
            gf = GoalFrame(goal)
            pts, goal = gf.points_in(pts), gf.goal_in(goal)
            state = torch.cat([state.float(), gf.start_features().float()], dim=-1)
        nbrs = None
        if self.neighbour_cache is not None and "episode_id" in batch:
            nbrs = self.neighbour_cache.get(self.encoder, pts, [prefix + str(e) for e in batch["episode_id"]])
        return self.encoder(pts, types, state, goal, nbrs)

    def normalize(self, a: torch.Tensor) -> torch.Tensor:
        """Policy-frame chunk -> normalised (``target`` does both steps from a batch)."""
        return (a - self.action_mean) / self.action_std

    def unnormalize(self, a_norm: torch.Tensor) -> torch.Tensor:
        return a_norm * self.action_std + self.action_mean

    def to_frame(self, a_local: torch.Tensor, obs_goal: torch.Tensor) -> torch.Tensor:
        """Start-frame chunk [B, H, 9] -> the policy's frame (identity for ``action_frame = "start"``)."""
        return GoalFrame(obs_goal.to(a_local.device)).chunk_in(a_local) if self.action_frame == "goal" else a_local

    def from_frame(self, a: torch.Tensor, obs_goal: torch.Tensor) -> torch.Tensor:
        return GoalFrame(obs_goal.to(a.device)).chunk_out(a) if self.action_frame == "goal" else a

    def target(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The batch's expert chunk a_1: ``action_local`` in the policy's frame, normalised [B, H, 9]."""
        a = batch["action_local"].float().to(self.device)
        return self.normalize(self.to_frame(a, batch["obs_goal"]))

    def to_local(self, a_norm: torch.Tensor, obs_goal: torch.Tensor) -> torch.Tensor:
        """Normalised policy-frame chunk -> start-frame chunk (what rollouts and metrics use)."""
        return self.from_frame(self.unnormalize(a_norm), obs_goal)

    def anchor(self, obs_state: torch.Tensor, obs_goal: torch.Tensor) -> torch.Tensor:
        """Normalised row 0, [B, 9]: the current configuration, [0, 0, 0, q_arm] in the start frame."""
        obs_state = obs_state.to(self.device)
        row0 = torch.cat([torch.zeros_like(obs_state[:, :3]), obs_state], dim=-1).float()
        row0 = self.to_frame(row0[:, None], obs_goal.to(self.device))[:, 0]
        mean, std = (self.action_mean, self.action_std) if self.action_mean.ndim == 1 else (self.action_mean[0], self.action_std[0])
        return (row0 - mean) / std

    # --- velocity field and loss ---------------------------------------------------------------
    def velocity(self, feat: ObsFeatures, a_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """a_t [B, H, 9] (normalised), t [B] in [0, 1] -> velocity [B, H, 9]."""
        return self.predict(feat, a_t, t)[0]

    def predict(self, feat: ObsFeatures, a_t: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(velocity, a_1_hat) at (a_t, t): the field and the clean chunk it points to (both [B, H, 9],
        normalised); a_1_hat = a_t + (1 - t) v, which for the data head is the head's output itself."""
        c = feat.cond + self.time_mlp(sinusoidal_embedding(t, feat.cond.shape[-1]))  # flow-time fusion
        x = self.action_in(a_t) + self.pos + c[:, None]
        ctx = torch.cat([c[:, None], feat.tokens], dim=1)
        for blk in self.blocks:
            x = blk(x, ctx)
        out = self.head(self.ln_out(x))
        if self.chunk_head is not None:
            out = out + self.chunk_head(c).view(-1, self.horizon, ACTION_DIM)
        one_minus_t = (1.0 - t)[:, None, None]
        if self.prediction == "velocity":
            return out, a_t + one_minus_t * out
        return (out - a_t) / one_minus_t.clamp_min(ONE_MINUS_T_MIN), out

    def flow_loss(self, feat: ObsFeatures, a1: torch.Tensor, a0: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Per-sample ||v_theta(a_t, t, s) - (a_1 - a_0)||^2 with a_t = (1 - t) a_0 + t a_1 -> [B].

        Summed over the 50 x 9 entries as in Appendix C's L_FM; the caller takes the batch mean
        (or a weighted mean for AWR / IQL). Adam makes the constant 450 irrelevant to training.
        """
        return self.flow_terms(feat, a1, a0, t)[0]

    def flow_terms(self, feat: ObsFeatures, a1: torch.Tensor, a0: torch.Tensor,
                   t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
        """(``flow_loss`` [B], the predicted clean chunk a_1_hat [B, H, 9]) from one forward pass."""
        tt = t[:, None, None]
        a_t = (1.0 - tt) * a0 + tt * a1
        v, a1_hat = self.predict(feat, a_t, t)
        return (v - (a1 - a0)).square().sum(dim=(1, 2)), a1_hat

    # --- sampling --------------------------------------------------------------------------------
    def decode(self, feat: ObsFeatures, w: torch.Tensor, anchor: torch.Tensor, steps: int = 20) -> torch.Tensor:
        """pi_dp^W(s, w): Euler-integrate da/dt = v from a_0 = w [B, H, 9] over ``steps`` uniform steps.

        Returns the normalised chunk [B, H, 9] with row 0 equal to ``anchor`` [B, 9].
        """
        a = w.clone()
        w0 = w[:, 0]
        dt = 1.0 / steps
        for k in range(steps):
            t = torch.full((w.shape[0],), k * dt, device=w.device)
            a = a + dt * self.velocity(feat, a, t)
            t_next = (k + 1) * dt
            a[:, 0] = (1.0 - t_next) * w0 + t_next * anchor
        a[:, 0] = anchor  # exact, whatever the float rounding of (1 - 1) * w0
        return a

    @torch.no_grad()
    def sample_local(self, batch: dict[str, torch.Tensor], w: torch.Tensor | None = None, steps: int = 20,
                     generator: torch.Generator | None = None) -> torch.Tensor:
        """Start-relative chunk [B, 50, 9] (un-normalised; row 0 exactly [0, 0, 0, q_arm]), on the
        batch's device. The noise is drawn on the CPU (``generator`` is a CPU generator), so a seed
        gives the same w on every device."""
        feat = self.encode(batch)
        B = feat.cond.shape[0]
        if w is None:
            w = torch.randn(B, self.horizon, ACTION_DIM, generator=generator)
        goal = batch["obs_goal"].to(self.device)
        a = self.to_local(self.decode(feat, w.to(self.device), self.anchor(batch["obs_state"], goal), steps), goal)
        a = a.float().to(batch["obs_state"].device)
        a[:, 0, :3] = 0.0
        a[:, 0, 3:] = batch["obs_state"].float()
        return a
