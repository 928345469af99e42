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

from training.models.critics import polyak_update
from training.models.point_transformer import ObsFeatures
from training.posttrain.base import FlowFinetuneMethod, step


class AWRMethod(FlowFinetuneMethod):
    name = "awr"
    CRITICS = ("v", "q")
    TARGET = "v"

    def critic_update(self, f: ObsFeatures, f_next: ObsFeatures, a: torch.Tensor, r: torch.Tensor, d: torch.Tensor):
        pc = self.cfg.posttrain
        with torch.no_grad():
            y = r + pc.gamma * (1.0 - d) * self.v_target(f_next)
        v = self.v(f)
        adv = (y - v).detach()
        loss_v = (v - y).square().mean()
        step(self.opt_v, loss_v, pc.grad_clip)
        polyak_update(self.v_target, self.v, pc.tau)
        loss_q = (self.q(f, a) - y).square().mean()  # for the evaluation curve only
        step(self.opt_q, loss_q, pc.grad_clip)
        return loss_v, loss_q, torch.exp(adv / pc.awr_beta).clamp(max=pc.awr_max_weight)
