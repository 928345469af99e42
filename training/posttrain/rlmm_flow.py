"""Algorithm 1 (RLMM-Flow) and its variants: DSRL-NA, RLMM-Flow-QA, RLMM-Flow-CF.

Per iteration t (1-based) on a batch (s, a, r, s', d) of the ``rl`` split:

  Stage 1, t <= N_pre (only with Q^A warm-up): w' ~ N(0, I), a' = pi_dp(s', w'),
      y^A = r + gamma (1 - d) Qbar^A(s', a'); minimise (Q^A(s, a) - y^A)^2; Polyak Qbar^A.
      Q^W and pi^W are not touched.
  Stage 2, t > N_pre:
      Q^A as above with w' = CTF_t(mu'_W + sigma'_W * eps') from pi^W(s');
      Q^W: w ~ q_t = rho N(0, I) + (1 - rho) sg[pi^W_CTF,t], y^W = sg[Q^A(s, pi_dp(s, w))],
           minimise (Q^W(s, w) - y^W)^2;
      pi^W: maximise Q^W(s, CTF_t(mu_W + sigma_W * eps)) by reparameterisation.

Variants (Appendix C table): without warm-up N_pre = 0 (joint 1:1:1 updates from the start);
without coarse-to-fine CTF_t is the identity. DSRL-NA additionally uses its compact latent: a
horizon-shared 1 x d_w actor and critic (repeated over H for the decoder) and, having no "mixed
prior-actor sampling" (Appendix C), trains Q^W on prior latents only (rho = 1).

Choices where the paper is silent: the three updates of one iteration share one sampled batch
(the expectation is the same as three independent draws; it saves two encoder passes); a
per-sample mixture (each row's latent is a prior draw with probability rho); at evaluation the
steering network's mean latent CTF_t(mu_W(s)) is decoded.
"""

from __future__ import annotations

import torch

from training.configs import TrainingConfig
from training.models.critics import TokenCritic, polyak_update
from training.models.flow_policy import FlowPolicy
from training.models.latent_steering import CascadedLatentSteering, SharedLatentSteering, ctf, rsample
from training.models.point_transformer import ObsFeatures
from training.posttrain.base import PosttrainMethod, adam, frozen_copy, step


class LatentSteeringMethod(PosttrainMethod):
    """Latent-space post-training of a frozen flow policy (Algorithm 1, all four variants)."""

    def __init__(self, cfg: TrainingConfig, flow: FlowPolicy, *, warmup: bool, ctf: bool, shared_latent: bool,
                 generator_seed: int = 0, scene_dir=None):
        super().__init__(cfg, flow, generator_seed, scene_dir)
        for p in flow.parameters():  # Line 3: freeze pi_dp^W
            p.requires_grad_(False)
        m, pc = cfg.model, cfg.posttrain
        self.use_ctf = ctf
        self.n_pre = pc.warmup_updates if warmup else 0
        self.rho = 1.0 if shared_latent else pc.rho
        self.latent_tokens = 1 if shared_latent else m.horizon
        self.qa = TokenCritic(m.width, m.heads, m.critic_layers, m.horizon, 9)
        self.qa_target = frozen_copy(self.qa)  # Line 2: Qbar^A <- Q^A
        self.qw = TokenCritic(m.width, m.heads, m.critic_layers, self.latent_tokens, 9)
        if shared_latent:
            self.actor: torch.nn.Module = SharedLatentSteering(m.width, pc.log_std_min, pc.log_std_max)
        else:
            self.actor = CascadedLatentSteering(m.width, m.heads, m.steer_layers, pc.log_std_min, pc.log_std_max, m.horizon)
        self.opt_qa, self.opt_qw, self.opt_pi = adam(self.qa.parameters(), pc.lr), adam(self.qw.parameters(), pc.lr), \
            adam(self.actor.parameters(), pc.lr)

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"flow": self.flow, "qa": self.qa, "qa_target": self.qa_target, "qw": self.qw, "actor": self.actor}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"qa": self.opt_qa, "qw": self.opt_qw, "actor": self.opt_pi}

    # --- the steered latent ----------------------------------------------------------------------
    def transform(self, w_raw: torch.Tensor, t: int) -> torch.Tensor:
        """CTF_t for the coarse-to-fine variants, identity otherwise."""
        pc = self.cfg.posttrain
        return ctf(w_raw, t, pc.t_cf, pc.lambda_res) if self.use_ctf else w_raw

    def steered_latent(self, feat: ObsFeatures, t: int, mean: bool = False) -> torch.Tensor:
        """w_pi = CTF_t(mu_W + exp(log sigma_W) * eps) (or CTF_t(mu_W) with ``mean``) [B, tokens, 9]."""
        mu, log_std = self.actor(feat)
        return self.transform(mu if mean else rsample(mu, log_std, self.gen), t)

    # --- Algorithm 1, one iteration ----------------------------------------------------------------
    def update(self, batch: dict[str, torch.Tensor], t: int) -> dict[str, float]:
        clip = self.cfg.posttrain.grad_clip
        gamma, tau = self.cfg.posttrain.gamma, self.cfg.posttrain.tau
        f, f_next = self.encode(batch), self.encode(batch, "next_")
        a = self.flow.target(batch)
        r, d = batch["reward"].float(), batch["done"].float()
        B = a.shape[0]
        warm = t <= self.n_pre
        # action-space critic (both stages)
        with torch.no_grad():
            w_next = self.prior(B) if warm else self.steered_latent(f_next, t)
            a_next = self.decode(f_next, w_next, batch, "next_")
            y_a = r + gamma * (1.0 - d) * self.qa_target(f_next, a_next)
        loss_qa = (self.qa(f, a) - y_a).square().mean()
        step(self.opt_qa, loss_qa, clip)
        polyak_update(self.qa_target, self.qa, tau)
        logs = {"loss_qa": loss_qa.item(), "stage": 1.0 if warm else 2.0}
        if warm:
            return logs
        # latent critic by value distillation over q_t = rho N(0, I) + (1 - rho) sg[pi^W_CTF,t]
        with torch.no_grad():
            from_prior = (torch.rand(B, generator=self.gen) < self.rho).to(self.device)
            w = torch.where(from_prior[:, None, None], self.prior(B, self.latent_tokens), self.steered_latent(f, t))
            y_w = self.qa(f, self.decode(f, w, batch))
        loss_qw = (self.qw(f, w) - y_w).square().mean()
        step(self.opt_qw, loss_qw, clip)
        # Gaussian latent steering network, reparameterised: maximise Q^W(s, w_pi)
        q_pi = self.qw(f, self.steered_latent(f, t))
        loss_pi = -q_pi.mean()
        step(self.opt_pi, loss_pi, clip)
        logs.update(loss_qw=loss_qw.item(), loss_pi=loss_pi.item(), q_w_pi=q_pi.mean().item())
        return logs

    # --- acting and evaluation -----------------------------------------------------------------------
    @torch.no_grad()
    def policy_action(self, batch: dict[str, torch.Tensor], feat: ObsFeatures | None = None,
                      t: int | None = None) -> torch.Tensor:
        feat = self.encode(batch) if feat is None else feat
        t = self.cfg.posttrain.total_updates if t is None else t
        return self.decode(feat, self.steered_latent(feat, t, mean=True), batch)

    def q_action(self, feat: ObsFeatures, a: torch.Tensor) -> torch.Tensor:
        return self.qa(feat, a)

    @torch.no_grad()
    def latent_values(self, batch: dict[str, torch.Tensor], t: int) -> tuple[float, float]:
        """(mean Q^W of steered latents, mean Q^W of prior latents) on ``batch``."""
        feat = self.encode(batch)
        B = feat.cond.shape[0]
        return (float(self.qw(feat, self.steered_latent(feat, t)).mean()),
                float(self.qw(feat, self.prior(B, self.latent_tokens)).mean()))
