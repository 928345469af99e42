"""Latent steering networks pi^W(s) -> (mu_W, log sigma_W) and coarse-to-fine steering.

``CascadedLatentSteering`` (RLMM-Flow): a diagonal Gaussian over [H = 50, d_w = 9]. A base
branch (learned query per waypoint, Transformer blocks cross-attending to the observation)
predicts the base latent [H, 3]; the arm branch then predicts the arm latent [H, 6] from its own
queries plus the base branch's hidden state and base mean (the cascade: arm conditioned on base).
Conditioning on the base *mean* rather than a base *sample* keeps the joint distribution a
diagonal Gaussian, as the paper states it is. Heads are zero-initialised so pi^W starts at the
flow prior N(0, I) exactly (mu = 0, log sigma = 0).

``SharedLatentSteering`` (DSRL-NA): an MLP Gaussian over a horizon-shared 1 x d_w latent.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from training.configs import ACTION_DIM
from training.models.layers import MLP, Block
from training.models.point_transformer import ObsFeatures

BASE_DIM, ARM_DIM = 3, 6


def _zero(layer: nn.Linear) -> nn.Linear:
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class CascadedLatentSteering(nn.Module):
    """Base-then-arm Transformer steering network over an [H, d_w] latent."""

    def __init__(self, width: int, heads: int, layers: int, log_std_min: float, log_std_max: float,
                 horizon: int = 50):  # H: the methods pass the policy's (ModelConfig.horizon)
        super().__init__()
        self.horizon = horizon
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.cond_in = nn.Linear(width, width)
        self.base_q = nn.Parameter(torch.randn(1, horizon, width) * 0.02)
        self.arm_q = nn.Parameter(torch.randn(1, horizon, width) * 0.02)
        self.base_blocks = nn.ModuleList(Block(width, heads, cross=True) for _ in range(max(layers, 1)))
        self.arm_blocks = nn.ModuleList(Block(width, heads, cross=True) for _ in range(max(layers, 1)))
        self.ln_b, self.ln_a = nn.LayerNorm(width), nn.LayerNorm(width)
        self.base_head = _zero(nn.Linear(width, 2 * BASE_DIM))
        self.base_to_arm = nn.Linear(BASE_DIM, width)
        self.arm_head = _zero(nn.Linear(width, 2 * ARM_DIM))

    def forward(self, feat: ObsFeatures) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (mu [B, H, 9], log_std [B, H, 9]); channels ordered [base 3, arm 6] like the action."""
        c = self.cond_in(feat.cond)[:, None]
        ctx = torch.cat([c, feat.tokens], dim=1)
        hb = self.base_q + c
        for blk in self.base_blocks:
            hb = blk(hb, ctx)
        mu_b, ls_b = self.base_head(self.ln_b(hb)).chunk(2, dim=-1)
        ha = self.arm_q + c + hb + self.base_to_arm(mu_b)  # the cascade
        for blk in self.arm_blocks:
            ha = blk(ha, ctx)
        mu_a, ls_a = self.arm_head(self.ln_a(ha)).chunk(2, dim=-1)
        mu = torch.cat([mu_b, mu_a], dim=-1)
        log_std = torch.cat([ls_b, ls_a], dim=-1).clamp(self.log_std_min, self.log_std_max)
        return mu, log_std


class SharedLatentSteering(nn.Module):
    """DSRL-NA's compact latent actor: diagonal Gaussian over a horizon-shared [1, d_w] latent."""

    def __init__(self, width: int, log_std_min: float, log_std_max: float):
        super().__init__()
        self.horizon = 1
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.body = MLP((width, width, width))
        self.act = nn.GELU()
        self.head = _zero(nn.Linear(width, 2 * ACTION_DIM))

    def forward(self, feat: ObsFeatures) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (mu [B, 1, 9], log_std [B, 1, 9])."""
        mu, ls = self.head(self.act(self.body(feat.cond))).chunk(2, dim=-1)
        return mu[:, None], ls[:, None].clamp(self.log_std_min, self.log_std_max)


def rsample(mu: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """w_raw = mu + exp(log sigma) * eps, eps ~ N(0, I): differentiable in mu and log sigma."""
    eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype).to(mu.device)  # CPU generator: same draws on any device
    return mu + log_std.exp() * eps


def coarse(w: torch.Tensor) -> torch.Tensor:
    """w_coarse = Repeat(AvgPool_H(w), H): mean over the horizon (dim 1) only, [B, H, d_w]."""
    return w.mean(dim=1, keepdim=True).expand_as(w)


def ctf(w: torch.Tensor, step: int, t_cf: int, lambda_res: float) -> torch.Tensor:
    """CTF_t(w) of Algorithm 1: w_coarse for t < t_cf, else w_coarse + lambda_res * (w - w_coarse)."""
    wc = coarse(w)
    if step < t_cf:
        return wc
    return wc + lambda_res * (w - wc)


def expand_latent(w: torch.Tensor, horizon: int) -> torch.Tensor:
    """A [B, 1, d_w] horizon-shared latent repeated to the decoder's [B, H, d_w]; [B, H, d_w] unchanged."""
    return w.expand(-1, horizon, -1) if w.shape[1] == 1 else w
