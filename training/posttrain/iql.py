"""Action-space IQL baseline, initialised from the pretrained flow policy.

Formulation (Kostrikov et al. 2022, with the flow policy as the extracted policy):
  V(s):    expectile regression on Qbar(s, a), expectile 0.7;
  Q(s, a): (Q(s, a) - (r + gamma (1 - d) V(s')))^2, Qbar Polyak-averaged with tau;
  policy:  advantage-weighted flow matching, weights min(exp(beta (Qbar(s, a) - V(s))), 100),
           beta = 3 (IQL's defaults), on the fine-tuned flow decoder.
"""

from __future__ import annotations

import torch

from training.models.critics import polyak_update
from training.models.point_transformer import ObsFeatures
from training.posttrain.base import FlowFinetuneMethod, expectile_loss, step


class IQLMethod(FlowFinetuneMethod):
    name = "iql"
    CRITICS = ("q", "v")
    TARGET = "q"

    def critic_update(self, f: ObsFeatures, f_next: ObsFeatures, a: torch.Tensor, r: torch.Tensor, d: torch.Tensor):
        pc = self.cfg.posttrain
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
        return loss_v, loss_q, torch.exp(pc.iql_beta * (q_bar - v.detach())).clamp(max=pc.iql_max_weight)
