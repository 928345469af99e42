"""Action-space IQL baseline, initialised from the pretrained flow policy.

Formulation (Kostrikov et al. 2022, with the flow policy as the extracted policy):
  V(s):    expectile regression on Qbar(s, a), expectile 0.7;
  Q(s, a): (Q(s, a) - (r + gamma (1 - d) V(s')))^2, Qbar Polyak-averaged with tau;
  policy:  advantage-weighted flow matching, weights min(exp(beta (Qbar(s, a) - V(s))), 100),
           beta = 3 (IQL's defaults), on the fine-tuned flow decoder.
"""

from __future__ import annotations

import torch

from training.configs import TrainingConfig
from training.models.critics import TokenCritic, polyak_update
from training.models.flow_policy import FlowPolicy
from training.models.point_transformer import ObsFeatures
from training.posttrain.base import FlowFinetuneMethod, adam, expectile_loss, frozen_copy, step


class IQLMethod(FlowFinetuneMethod):
    name = "iql"

    def __init__(self, cfg: TrainingConfig, flow: FlowPolicy, generator_seed: int = 0):
        super().__init__(cfg, flow, generator_seed)
        m, pc = cfg.model, cfg.posttrain
        self.q = TokenCritic(m.width, m.heads, m.critic_layers, m.horizon, 9)
        self.q_target = frozen_copy(self.q)
        self.v = TokenCritic(m.width, m.heads, m.critic_layers, 0, 9)
        self.opt_q, self.opt_v = adam(self.q.parameters(), pc.lr), adam(self.v.parameters(), pc.lr)

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"flow": self.flow, "q": self.q, "q_target": self.q_target, "v": self.v}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"flow": self.opt_flow, "q": self.opt_q, "v": self.opt_v}

    def update(self, batch: dict[str, torch.Tensor], t: int) -> dict[str, float]:
        pc = self.cfg.posttrain
        f, f_next = self.encode(batch), self.encode(batch, "next_")
        a = self.flow.normalize(batch["action_local"].float())
        r, d = batch["reward"].float(), batch["done"].float()
        with torch.no_grad():
            q_bar = self.q_target(f, a)
        v = self.v(f)
        loss_v = expectile_loss(q_bar - v, pc.iql_expectile)
        step(self.opt_v, loss_v, pc.grad_clip)
        with torch.no_grad():
            y = r + pc.gamma * (1.0 - d) * self.v(f_next)
        loss_q = (self.q(f, a) - y).square().mean()
        step(self.opt_q, loss_q, pc.grad_clip)
        polyak_update(self.q_target, self.q, pc.tau)
        weights = torch.exp(pc.iql_beta * (q_bar - v.detach())).clamp(max=pc.iql_max_weight)
        loss_pi = self.weighted_flow_loss(f, batch, weights)
        step(self.opt_flow, loss_pi, pc.grad_clip)
        return {"loss_v": loss_v.item(), "loss_q": loss_q.item(), "loss_pi": loss_pi.item(),
                "weight_mean": weights.mean().item()}

    def q_action(self, feat: ObsFeatures, a: torch.Tensor) -> torch.Tensor:
        return self.q(feat, a)
