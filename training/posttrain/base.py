"""What every post-training method shares: the frozen encoder, decoding, the policy's action.

All methods start from the same pretrained flow policy. Its observation encoder is frozen for
every method (it is the "scene representation shared by policy and value networks"), so each
batch is encoded once, without gradients, and the features feed the decoder and all critics.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from training.configs import ACTION_DIM, TrainingConfig
from training.models.critics import TokenCritic
from training.models.flow_policy import FlowPolicy
from training.models.point_transformer import NeighbourCache, ObsFeatures
from training.task_losses import ChunkObjective


class PosttrainMethod:
    """Base class: subclasses build their networks in ``__init__`` and implement ``update``."""

    name = "base"

    def __init__(self, cfg: TrainingConfig, flow: FlowPolicy, generator_seed: int = 0, scene_dir=None):
        self.cfg = cfg
        self.scene_dir = scene_dir  # the dataset's scene store (the objective's collision term needs it)
        self.flow = flow
        for p in flow.encoder.parameters():
            p.requires_grad_(False)
        self.steps = cfg.pretrain.euler_steps
        flow.neighbour_cache = NeighbourCache()  # s and s' of D_RL repeat every epoch
        self.gen = torch.Generator().manual_seed(generator_seed)

    @property
    def device(self) -> torch.device:
        return self.flow.device

    def to(self, device: torch.device) -> "PosttrainMethod":
        """Every network of the method (the flow policy, critics, targets, steering) onto ``device``;
        parameters move in place, so the optimizers built in ``__init__`` keep pointing at them.
        The random generator stays on the CPU: a seed gives the same draws on every device."""
        for m in vars(self).values():
            if isinstance(m, nn.Module):
                m.to(device)
        return self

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
        return torch.randn(B, self.flow.horizon if tokens is None else tokens, ACTION_DIM, generator=self.gen).to(self.device)

    @torch.no_grad()
    def decode(self, feat: ObsFeatures, w: torch.Tensor, batch: dict[str, torch.Tensor], prefix: str = "") -> torch.Tensor:
        """pi_dp^W(s, w) -> normalised chunk [B, 50, 9] in the policy's frame (frozen or current flow,
        no grad); ``batch[prefix + 'obs_state' / 'obs_goal']`` anchor row 0 (prefix 'next_' for s')."""
        return self.flow.decode(feat, w.expand(-1, self.flow.horizon, -1) if w.shape[1] == 1 else w,
                                self.flow.anchor(batch[prefix + "obs_state"], batch[prefix + "obs_goal"]), self.steps)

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
    """The skeleton of the action-space baselines (AWR, IQL): a chunk critic Q(s, a) over the
    H x d_w action, a state critic V(s), a Polyak copy of one of them (``TARGET``), Adam on
    each, and the flow decoder (not the shared encoder) fine-tuned with an advantage-weighted
    flow-matching loss, mean_b(w_b * ||v - (a_1 - a_0)||^2). A method gives
    ``critic_update(f, f_next, a, r, d) -> (loss_v, loss_q, weights)``."""

    CRITICS = ("q", "v")  # construction order: the initial weights follow it
    TARGET = "q"  # the critic with a Polyak-averaged copy, ``<name>_target``

    def __init__(self, cfg: TrainingConfig, flow: FlowPolicy, generator_seed: int = 0, scene_dir=None):
        super().__init__(cfg, flow, generator_seed, scene_dir)
        m, pc = cfg.model, cfg.posttrain
        self._objective: ChunkObjective | None = None  # built on the first update: evaluation needs none
        self.opt_flow = adam(flow.parameters(), pc.policy_lr)  # encoder excluded: frozen
        tokens = {"q": m.horizon, "v": 0}  # Q reads the chunk, V the state alone
        for name in self.CRITICS:
            setattr(self, name, TokenCritic(m.width, m.heads, m.critic_layers, tokens[name], ACTION_DIM))
            if name == self.TARGET:
                setattr(self, f"{name}_target", frozen_copy(getattr(self, name)))
        self.opt_q, self.opt_v = adam(self.q.parameters(), pc.lr), adam(self.v.parameters(), pc.lr)

    def modules(self) -> dict[str, nn.Module]:
        return {"flow": self.flow, "q": self.q, "v": self.v, f"{self.TARGET}_target": getattr(self, f"{self.TARGET}_target")}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"flow": self.opt_flow, "q": self.opt_q, "v": self.opt_v}

    def critic_update(self, f: ObsFeatures, f_next: ObsFeatures, a: torch.Tensor, r: torch.Tensor,
                      d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # fmt: skip
        """One step of the critics on (s, a, r, s', d); returns (loss_v, loss_q, policy weights [B])."""
        raise NotImplementedError

    def update(self, batch: dict[str, torch.Tensor], t: int) -> dict[str, float]:
        pc = self.cfg.posttrain
        f, f_next = self.encode(batch), self.encode(batch, "next_")
        a = self.flow.target(batch)
        loss_v, loss_q, weights = self.critic_update(f, f_next, a, batch["reward"].float(), batch["done"].float())
        loss_pi = self.weighted_policy_loss(f, batch, weights)
        step(self.opt_flow, loss_pi, pc.grad_clip)
        return {"loss_v": loss_v.item(), "loss_q": loss_q.item(), "loss_pi": loss_pi.item(),
                "weight_mean": weights.mean().item()}

    def q_action(self, feat: ObsFeatures, a: torch.Tensor) -> torch.Tensor:
        return self.q(feat, a)

    def weighted_policy_loss(self, feat: ObsFeatures, batch: dict[str, torch.Tensor], weights: torch.Tensor) -> torch.Tensor:
        pc = self.cfg.pretrain
        self.flow.train()
        a1 = self.flow.target(batch)
        a0 = torch.randn(a1.shape, generator=self.gen).to(self.device)
        t = torch.sigmoid(torch.randn(a1.shape[0], generator=self.gen) * pc.time_sigma + pc.time_mu).to(self.device)
        flow, a1_hat = self.flow.flow_terms(feat, a1, a0, t)
        if self._objective is None:
            self._objective = ChunkObjective(pc, self.scene_dir)
        per_sample, _ = self._objective(self.flow, flow, a1_hat, batch, t)
        return (weights.detach() * per_sample).mean()

    @torch.no_grad()
    def policy_action(self, batch: dict[str, torch.Tensor], feat: ObsFeatures | None = None,
                      t: int | None = None) -> torch.Tensor:
        """Decode fixed-seed noise, so successive evaluation points compare the same a_0."""
        feat = self.encode(batch) if feat is None else feat
        gen = torch.Generator().manual_seed(self.cfg.evaluate.seed)
        w = torch.randn(feat.cond.shape[0], self.flow.horizon, ACTION_DIM, generator=gen).to(self.device)
        return self.decode(feat, w, batch)


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """IQL's asymmetric L2: |tau - 1(diff < 0)| * diff^2, mean."""
    weight = torch.where(diff < 0, 1.0 - expectile, expectile)
    return (weight * diff.square()).mean()
