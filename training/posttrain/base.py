"""What every post-training method shares: the frozen encoder, decoding, the policy's action.

All methods start from the same pretrained flow policy. Its observation encoder is frozen for
every method (it is the "scene representation shared by policy and value networks"), so each
batch is encoded once, without gradients, and the features feed the decoder and all critics.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from training.configs import ACTION_DIM, TrainingConfig
from training.models.flow_policy import FlowPolicy
from training.models.point_transformer import ObsFeatures


class PosttrainMethod:
    """Base class: subclasses build their networks in ``__init__`` and implement ``update``."""

    name = "base"

    def __init__(self, cfg: TrainingConfig, flow: FlowPolicy, generator_seed: int = 0):
        self.cfg = cfg
        self.flow = flow
        for p in flow.encoder.parameters():
            p.requires_grad_(False)
        self.steps = cfg.pretrain.euler_steps
        self.gen = torch.Generator().manual_seed(generator_seed)

    # --- networks and optimizers, for checkpoints ------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        raise NotImplementedError

    # --- shared helpers --------------------------------------------------------------------------
    @torch.no_grad()
    def encode(self, batch: dict[str, torch.Tensor], prefix: str = "") -> ObsFeatures:
        self.flow.encoder.eval()
        return self.flow.encode(batch, prefix)

    def prior(self, B: int, tokens: int | None = None) -> torch.Tensor:
        """w ~ N(0, I) of shape [B, tokens, d_w] (tokens: the policy's H unless given)."""
        return torch.randn(B, self.flow.horizon if tokens is None else tokens, ACTION_DIM, generator=self.gen)

    @torch.no_grad()
    def decode(self, feat: ObsFeatures, w: torch.Tensor, obs_state: torch.Tensor) -> torch.Tensor:
        """pi_dp^W(s, w) -> normalised local chunk [B, 50, 9] (frozen or current flow, no grad)."""
        return self.flow.decode(feat, w.expand(-1, self.flow.horizon, -1) if w.shape[1] == 1 else w,
                                self.flow.anchor(obs_state), self.steps)

    def update(self, batch: dict[str, torch.Tensor], t: int) -> dict[str, float]:
        """One iteration t (1-based, Algorithm 1's counter) -> scalar logs."""
        raise NotImplementedError

    @torch.no_grad()
    def policy_action(self, batch: dict[str, torch.Tensor], feat: ObsFeatures | None = None,
                      t: int | None = None) -> torch.Tensor:
        """The policy's action at iteration t (None: after training), normalised local chunk [B, 50, 9]."""
        raise NotImplementedError

    @torch.no_grad()
    def eval_q(self, batch: dict[str, torch.Tensor], t: int) -> float:
        """Default evaluation reward at iteration t: mean Q^A(s, policy action) over the batch."""
        feat = self.encode(batch)
        return float(self.q_action(feat, self.policy_action(batch, feat, t)).mean())

    def q_action(self, feat: ObsFeatures, a: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the paper's betas (0.9, 0.999) and no weight decay (Appendix C)."""
    return torch.optim.Adam([p for p in params if p.requires_grad], lr=lr, betas=(0.9, 0.999), weight_decay=0.0,
                            foreach=True)  # one fused update per tensor list: 3x less CPU overhead


def step(opt: torch.optim.Optimizer, loss: torch.Tensor, clip: float) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if clip > 0:
        torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]], clip)
    opt.step()


def frozen_copy(module: nn.Module) -> nn.Module:
    import copy

    target = copy.deepcopy(module)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


class FlowFinetuneMethod(PosttrainMethod):
    """Shared part of the action-space baselines: the flow decoder (not the shared encoder) is
    fine-tuned with an advantage-weighted flow-matching loss, mean_b(w_b * ||v - (a_1 - a_0)||^2)."""

    def __init__(self, cfg: TrainingConfig, flow: FlowPolicy, generator_seed: int = 0):
        super().__init__(cfg, flow, generator_seed)
        self.opt_flow = adam(flow.parameters(), cfg.posttrain.policy_lr)  # encoder excluded: frozen

    def weighted_flow_loss(self, feat: ObsFeatures, batch: dict[str, torch.Tensor], weights: torch.Tensor) -> torch.Tensor:
        pc = self.cfg.pretrain
        self.flow.train()
        a1 = self.flow.normalize(batch["action_local"].float())
        a0 = torch.randn(a1.shape, generator=self.gen)
        t = torch.sigmoid(torch.randn(a1.shape[0], generator=self.gen) * pc.time_sigma + pc.time_mu)
        return (weights.detach() * self.flow.flow_loss(feat, a1, a0, t)).mean()

    @torch.no_grad()
    def policy_action(self, batch: dict[str, torch.Tensor], feat: ObsFeatures | None = None,
                      t: int | None = None) -> torch.Tensor:
        """Decode fixed-seed noise, so successive evaluation points compare the same a_0."""
        feat = self.encode(batch) if feat is None else feat
        gen = torch.Generator().manual_seed(self.cfg.evaluate.seed)
        w = torch.randn(feat.cond.shape[0], self.flow.horizon, ACTION_DIM, generator=gen)
        return self.decode(feat, w, batch["obs_state"])


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """IQL's asymmetric L2: |tau - 1(diff < 0)| * diff^2, mean."""
    weight = torch.where(diff < 0, 1.0 - expectile, expectile)
    return (weight * diff.square()).mean()
