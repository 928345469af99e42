"""Point Transformer encoder of the robot-centric point cloud (Zhao et al. 2021), pure PyTorch.

Input per point: xyz in the robot frame plus its type (0 robot body, 1 target, 2 scene; the
paper's "one-dimensional type feature", embedded here as a learned 3-way vector, which is the
same as a linear layer on a one-hot). Two stages of

    farthest-point sampling -> kNN grouping (torch.cdist + topk) -> set abstraction (max-pool)
    -> Point Transformer layer (vector attention over the k nearest centres)

take N = 2816 points to ``stage_points`` tokens (default 512 then 128, k = 16). The last stage's
tokens are the context the flow decoder and critics cross-attend to; their max-pool is fused with
the arm state and the goal into one conditioning vector (the flow-time embedding is added to it
inside the flow policy, once per Euler step, so the point cloud is encoded once per sample).
No custom CUDA ops: FPS is a python loop of ``stage_points`` vectorised [B, N] updates.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn

from training.models.layers import MLP

NUM_POINT_TYPES = 3  # 0 robot, 1 target, 2 scene (ARCHITECTURE.md)


def farthest_point_sample(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """Indices [B, m] of ``m`` farthest points of ``xyz`` [B, N, 3], starting from point 0.

    Deterministic (no random start) so that the same observation always gives the same tokens,
    which keeps evaluation reproducible and lets tests compare outputs exactly.
    """
    B, N, _ = xyz.shape
    if m >= N:
        return torch.arange(N, device=xyz.device).expand(B, N)
    idx = torch.empty(B, m, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), device=xyz.device, dtype=xyz.dtype)
    far = torch.zeros(B, dtype=torch.long, device=xyz.device)
    rows = torch.arange(B, device=xyz.device)
    for i in range(m):
        idx[:, i] = far
        d = (xyz - xyz[rows, far][:, None]).square().sum(-1)  # [B, N]
        dist = torch.minimum(dist, d)
        far = dist.argmax(-1)
    return idx


def grid_sample(xyz: torch.Tensor, m: int, voxel_m: float) -> torch.Tensor:
    """Indices [B, m] of one point per occupied ``voxel_m`` voxel (vectorised, no python loop).

    Each voxel keeps the point of lowest fixed priority (a seeded permutation of the point index,
    so the choice is deterministic yet spatially unbiased). If more than ``m`` voxels are occupied,
    the m representatives of lowest priority are kept (uniform over voxels); if fewer, the rest is
    filled with non-representatives in priority order. About 20x cheaper than FPS on the CPU for
    B = 32, N = 2816, m = 256 (0.03 s vs 0.6 s), which is what makes CPU training practical.
    """
    B, N, _ = xyz.shape
    if m >= N:
        return torch.arange(N, device=xyz.device).expand(B, N)
    vox = torch.floor(xyz.detach() / voxel_m).long()
    vox = vox - vox.amin(dim=1, keepdim=True)
    ext = vox.amax(dim=(0, 1)) + 1  # [3] voxel-grid extent over the batch
    key = (vox[..., 0] * ext[1] + vox[..., 1]) * ext[2] + vox[..., 2]
    key = key + torch.arange(B, device=xyz.device)[:, None] * int(ext.prod())  # unique per sample
    _, inv = torch.unique(key.reshape(-1), return_inverse=True)
    gen = torch.Generator().manual_seed(N)
    prio = torch.randperm(N, generator=gen).to(xyz.device).expand(B, N).reshape(-1)
    best = torch.full((int(inv.max()) + 1,), N, dtype=torch.long, device=xyz.device)
    best = best.scatter_reduce(0, inv, prio, reduce="amin")
    score = prio + N * (prio != best[inv]).long()  # representatives first
    return score.view(B, N).topk(m, dim=1, largest=False).indices


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x [B, N, C] gathered at idx [B, ...] -> [B, ..., C]."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.view(*idx.shape, x.shape[-1])


def knn(query: torch.Tensor, source: torch.Tensor, k: int) -> torch.Tensor:
    """Indices [B, M, k] of the k nearest ``source`` [B, N, 3] points of each ``query`` [B, M, 3]."""
    d = torch.cdist(query, source)  # [B, M, N]
    return d.topk(min(k, source.shape[1]), dim=-1, largest=False).indices


class PointTransformerLayer(nn.Module):
    """Vector self-attention over each token's k nearest neighbours (eq. 3 of Point Transformer):
    y_i = sum_j softmax_j(gamma(phi x_i - psi x_j + delta_ij)) * (alpha x_j + delta_ij),
    delta_ij = theta(p_i - p_j)."""

    def __init__(self, dim: int, k: int):
        super().__init__()
        self.k = k
        self.ln = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.pos = MLP((3, dim, dim))
        self.attn = MLP((dim, dim, dim))
        self.out = nn.Linear(dim, dim)

    def forward(self, xyz: torch.Tensor, x: torch.Tensor, nbr: torch.Tensor) -> torch.Tensor:
        q, k, v = self.qkv(self.ln(x)).chunk(3, dim=-1)
        delta = self.pos(xyz[:, :, None] - gather(xyz, nbr))  # [B, M, k, C]
        logits = self.attn(q[:, :, None] - gather(k, nbr) + delta)
        w = torch.softmax(logits, dim=2)
        return x + self.out((w * (gather(v, nbr) + delta)).sum(2))


class SetAbstraction(nn.Module):
    """FPS to ``m`` centres, group the k nearest input points, MLP on (p_j - c_i, f_j), max-pool."""

    def __init__(self, m: int, k: int, in_dim: int, out_dim: int, sampling: str = "fps", voxel_m: float = 0.1):
        super().__init__()
        if sampling not in ("fps", "grid"):
            raise ValueError(f"sampling must be 'fps' or 'grid', got {sampling!r}")
        self.m, self.k, self.sampling, self.voxel_m = m, k, sampling, voxel_m
        self.mlp = MLP((in_dim + 3, out_dim, out_dim))
        self.ln = nn.LayerNorm(out_dim)

    @torch.no_grad()
    def indices(self, xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(centre indices [B, m], their k nearest inputs [B, m, k]): functions of the points alone."""
        if self.sampling == "fps":
            idx = farthest_point_sample(xyz.detach(), self.m)
        else:
            idx = grid_sample(xyz, self.m, self.voxel_m)
        return idx, knn(gather(xyz, idx), xyz, self.k)

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor, idx: torch.Tensor | None = None,
                nbr: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        if idx is None or nbr is None:
            idx, nbr = self.indices(xyz)
        centres = gather(xyz, idx)  # [B, m, 3]
        rel = gather(xyz, nbr) - centres[:, :, None]
        h = self.mlp(torch.cat([rel, gather(feat, nbr)], dim=-1)).amax(dim=2)
        return centres, self.ln(h)


@dataclass
class ObsFeatures:
    """What the encoder gives every head: point tokens and a fused conditioning vector."""

    tokens: torch.Tensor  # [B, M, D] last-stage point tokens (position embedding added)
    cond: torch.Tensor  # [B, D] fused scene (max-pool) + arm state + goal

    def detach(self) -> "ObsFeatures":
        return ObsFeatures(self.tokens.detach(), self.cond.detach())

    def index(self, i: torch.Tensor | slice) -> "ObsFeatures":
        return ObsFeatures(self.tokens[i], self.cond[i])


class ObservationEncoder(nn.Module):
    """Point Transformer over (xyz, type), fused with arm state [6] and goal [3 + 4 + 3G]."""

    def __init__(self, stage_points: tuple[int, ...], stage_dims: tuple[int, ...], knn_k: int,
                 width: int, sampling: str = "fps", stage_voxel_m: tuple[float, ...] = (0.1, 0.25),
                 state_dim: int = 6, goal_dim: int = 19):
        super().__init__()
        if len(stage_points) != len(stage_dims) or not stage_points:
            raise ValueError(f"stage_points {stage_points} and stage_dims {stage_dims} must be non-empty and equal length")
        self.knn_k = knn_k
        self.type_emb = nn.Embedding(NUM_POINT_TYPES, stage_dims[0])
        self.point_in = nn.Linear(3, stage_dims[0])
        self.stages = nn.ModuleList()
        self.blocks = nn.ModuleList()
        in_dim = stage_dims[0]
        if sampling == "grid" and len(stage_voxel_m) != len(stage_points):
            raise ValueError(f"stage_voxel_m {stage_voxel_m} needs one voxel size per stage {stage_points}")
        voxels = stage_voxel_m if sampling == "grid" else (0.0,) * len(stage_points)
        for m, d, v in zip(stage_points, stage_dims, voxels):
            self.stages.append(SetAbstraction(m, knn_k, in_dim, d, sampling, v))
            self.blocks.append(PointTransformerLayer(d, knn_k))
            in_dim = d
        self.token_out = nn.Linear(in_dim, width)
        self.token_pos = MLP((3, width, width))
        self.state_in = MLP((state_dim, width, width))
        self.goal_in = MLP((goal_dim, width, width))
        self.fuse = MLP((3 * width, 2 * width, width))
        self.ln = nn.LayerNorm(width)

    @torch.no_grad()
    def neighbourhoods(self, obs_points: torch.Tensor) -> list[torch.Tensor]:
        """Every index the forward pass needs, per stage: centres, their input neighbours and the
        centres' own neighbours. They depend on the points only (no weights, no gradients), so a
        training loop can compute them once per observation (``NeighbourCache``); on this CPU
        the top-k searches were 20 % of a cpu_small step."""
        xyz, out = obs_points.float(), []
        for sa in self.stages:
            idx, nbr = sa.indices(xyz)
            xyz = gather(xyz, idx)
            out += [idx, nbr, knn(xyz, xyz, self.knn_k)]
        return out

    def forward(self, obs_points: torch.Tensor, obs_types: torch.Tensor, obs_state: torch.Tensor,
                obs_goal: torch.Tensor, nbrs: list[torch.Tensor] | None = None) -> ObsFeatures:
        """obs_points [B, N, 3] robot frame, obs_types [B, N] int64, obs_state [B, 6], obs_goal [B, 19];
        ``nbrs``: ``neighbourhoods(obs_points)`` if already known (same result, less work)."""
        xyz = obs_points.float()
        feat = self.point_in(xyz) + self.type_emb(obs_types.long().clamp(0, NUM_POINT_TYPES - 1))
        nbrs = nbrs if nbrs is not None else self.neighbourhoods(xyz)
        for i, (sa, pt) in enumerate(zip(self.stages, self.blocks)):
            idx, nbr, own = nbrs[3 * i: 3 * i + 3]
            xyz, feat = sa(xyz, feat, idx, nbr)
            feat = pt(xyz, feat, own)
        tokens = self.token_out(feat) + self.token_pos(xyz)  # [B, M, D]
        cond = self.fuse(torch.cat([tokens.amax(dim=1), self.state_in(obs_state.float()),
                                    self.goal_in(obs_goal.float())], dim=-1))
        return ObsFeatures(tokens=tokens, cond=self.ln(cond))


class NeighbourCache:
    """``neighbourhoods`` per observation, kept across epochs.

    The key is the caller's id (prefix + episode id) plus a fingerprint of the points themselves
    (a fixed random projection, float64), so an observation rebuilt under the same episode id,
    e.g. when a rollout replans from where the robot stopped, is never served stale indices.

    Stored as int32 on the CPU (about 40 kB per observation for cpu_small, 100 kB for the paper's
    encoder); ``max_rows`` bounds the memory: when full, new observations are computed, not kept.
    """

    def __init__(self, max_rows: int = 100_000):
        self.max_rows = max_rows
        self.store: dict[str, list[torch.Tensor]] = {}
        self._proj: dict[int, torch.Tensor] = {}

    def fingerprints(self, points: torch.Tensor) -> list[str]:
        n = points.shape[1]
        if n not in self._proj:
            self._proj[n] = torch.randn(n, 3, generator=torch.Generator().manual_seed(n), dtype=torch.float64)
        fp = (points.detach().cpu().double() * self._proj[n]).sum(dim=(1, 2))
        return [f"{float(x):.12e}" for x in fp]

    def get(self, encoder: "ObservationEncoder", points: torch.Tensor, ids: list[str]) -> list[torch.Tensor]:
        keys = [f"{i}:{f}" for i, f in zip(ids, self.fingerprints(points))]
        missing = [i for i, k in enumerate(keys) if k not in self.store]
        if len(self.store) + len(missing) > self.max_rows:  # full: compute, keep nothing
            return encoder.neighbourhoods(points)
        if missing:
            fresh = encoder.neighbourhoods(points[missing])
            for j, i in enumerate(missing):
                self.store[keys[i]] = [t[j].to("cpu", torch.int32) for t in fresh]
        return [torch.stack([self.store[k][n] for k in keys]).to(points.device, torch.long)
                for n in range(len(self.store[keys[0]]))]
