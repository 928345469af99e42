"""Action-space AWR baseline, initialised from the pretrained flow policy.

Formulation (the paper gives none beyond "AWR in the full 50 x 9 action-chunk space"):
  V(s) regresses the one-step TD target y = r + gamma (1 - d) Vbar(s') (Polyak target, tau);
  advantage A = y - V(s) (AWR's return-minus-baseline with one-step TD returns, the natural
  choice for chunk-level transitions);
  policy: fine-tune the flow decoder with the advantage-weighted flow-matching loss
  mean_b(min(exp(A_b / beta), w_max) * ||v(a_t, t, s) - (a_1 - a_0)||^2), beta = 1, w_max = 20
  (AWR paper's defaults; the normalised rewards are O(1) per component).
A chunk critic Q(s, a) is fitted to the same y only to give the evaluation reward curve the same
meaning as for the other methods (mean Q of the policy's action); it does not drive the update.
"""

from __future__ import annotations

import torch

from training.configs import TrainingConfig
from training.models.critics import TokenCritic, polyak_update
from training.models.flow_policy import FlowPolicy
from training.models.point_transformer import ObsFeatures
from training.posttrain.base import FlowFinetuneMethod, adam, frozen_copy, step


class AWRMethod(FlowFinetuneMethod):
    name = "awr"

    def __init__(self, cfg: TrainingConfig, flow: FlowPolicy, generator_seed: int = 0):
        super().__init__(cfg, flow, generator_seed)
        m, pc = cfg.model, cfg.posttrain
        self.v = TokenCritic(m.width, m.heads, m.critic_layers, 0, 9)
        self.v_target = frozen_copy(self.v)
        self.q = TokenCritic(m.width, m.heads, m.critic_layers, m.horizon, 9)
        self.opt_v, self.opt_q = adam(self.v.parameters(), pc.lr), adam(self.q.parameters(), pc.lr)

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"flow": self.flow, "v": self.v, "v_target": self.v_target, "q": self.q}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"flow": self.opt_flow, "v": self.opt_v, "q": self.opt_q}

    def update(self, batch: dict[str, torch.Tensor], t: int) -> dict[str, float]:
        pc = self.cfg.posttrain
        f, f_next = self.encode(batch), self.encode(batch, "next_")
        r, d = batch["reward"].float(), batch["done"].float()
        with torch.no_grad():
            y = r + pc.gamma * (1.0 - d) * self.v_target(f_next)
        v = self.v(f)
        adv = (y - v).detach()
        loss_v = (v - y).square().mean()
        step(self.opt_v, loss_v, pc.grad_clip)
        polyak_update(self.v_target, self.v, pc.tau)
        loss_q = (self.q(f, self.flow.normalize(batch["action_local"].float())) - y).square().mean()
        step(self.opt_q, loss_q, pc.grad_clip)
        weights = torch.exp(adv / pc.awr_beta).clamp(max=pc.awr_max_weight)
        loss_pi = self.weighted_flow_loss(f, batch, weights)
        step(self.opt_flow, loss_pi, pc.grad_clip)
        return {"loss_v": loss_v.item(), "loss_q": loss_q.item(), "loss_pi": loss_pi.item(),
                "weight_mean": weights.mean().item()}

    def q_action(self, feat: ObsFeatures, a: torch.Tensor) -> torch.Tensor:
        return self.q(feat, a)
