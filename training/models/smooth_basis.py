"""A smooth output basis for action chunks (``model.action_basis = K``).

Why: the expert's chunks are arc-length resampled, smooth curves (their waypoint steps have a
standard deviation of ~3e-5 m), while a network emitting 50 x 9 free numbers adds waypoint-to-waypoint
jitter (0.06 m step std in the one-hour CPU run, BENCHMARKS.md), which lengthens the executed path
and makes the tracker swing into obstacles. Projecting the predicted clean chunk onto a
K-dimensional smooth span removes that jitter by construction, and leaves the network K x 9 numbers
to get right instead of H x 9.

The span is the polynomials of degree < K over the H waypoints, orthonormalised by a QR
factorisation of their Vandermonde matrix on [-1, 1] (discrete Legendre polynomials: well
conditioned at K ~ 20, unlike raw monomials). Measured on the issue-20 dataset's 720 ``il`` chunks
(``benchmarks/probe_goal_frame.py`` dataset), the projection of the expert's own chunks moves the
final end effector by 0.7 mm median (p95 3.8 mm) at K = 12 and 0.1 mm (p95 0.6 mm) at K = 16;
a cubic B-spline basis of the same size does no better and a cosine (DCT) basis, whose even
extension forces zero slope at both ends, is 50x worse (5.5 cm at K = 12).
"""

from __future__ import annotations

import numpy as np
import torch


def polynomial_projector(horizon: int, k: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """[H, H] orthogonal projector onto polynomials of degree < ``k`` sampled at H waypoints."""
    x = np.linspace(-1.0, 1.0, horizon)
    Q, _ = np.linalg.qr(np.vander(x, k, increasing=True))
    return torch.as_tensor(Q @ Q.T, dtype=dtype)


def project(P: torch.Tensor, chunk: torch.Tensor) -> torch.Tensor:
    """Apply an [H, H] projector along the waypoint axis of chunks [B, H, C]."""
    return torch.einsum("ij,bjc->bic", P.to(chunk.dtype), chunk)


#: below this step (m) a waypoint's path direction is too short to define its heading, which then
#: falls back smoothly to the predicted one (weight 1 - exp(-step^2 / eps^2))
HEADING_STEP_EPS_M = 0.01


def heading_from_path(chunk: torch.Tensor) -> torch.Tensor:
    """Chunks [B, H, 9] (x, y, theta, arm) with each waypoint's heading (rows 1..H-1) set to the
    direction of the base path there, forward or reversed, whichever is nearer the chunk's own
    heading: a differential-drive base moves along its heading (``model.base_heading = "path"``).

    Direction: central differences inside the chunk (exact on circular arcs), and at the end the
    arc through the last segment. Row 0 (the
    anchored current pose) is kept. Differentiable away from the forward/reverse switch; where the
    base barely moves the predicted heading is kept (``HEADING_STEP_EPS_M``).
    """
    xy, theta = chunk[..., :2], chunk[..., 2]
    d = torch.cat([xy[:, 2:] - xy[:, :-2], xy[:, -1:] - xy[:, -2:-1]], dim=1)  # [B, H-1, 2] for rows 1..H-1
    tangent = torch.atan2(d[..., 1], d[..., 0])
    # the last row: the end heading of the arc through its last segment, leaving row H-2 along
    # its tangent (the chord direction turned once more by the chord-to-tangent angle)
    chord, before = tangent[:, -1], tangent[:, -2]
    turn = torch.atan2(torch.sin(chord - before), torch.cos(chord - before))
    tangent = torch.cat([tangent[:, :-1], (chord + turn)[:, None]], dim=1)
    pred = theta[:, 1:]
    delta = tangent - pred
    delta = torch.atan2(torch.sin(2 * delta), torch.cos(2 * delta)) / 2  # to the nearer of tangent, tangent + pi
    step2 = d.square().sum(-1) / torch.tensor([4.0] * (d.shape[1] - 1) + [1.0], dtype=d.dtype, device=d.device)
    w = 1.0 - torch.exp(-step2 / HEADING_STEP_EPS_M**2)  # 1 to float precision beyond a few eps
    out = chunk.clone()
    out[:, 1:, 2] = pred + w * delta
    return out
