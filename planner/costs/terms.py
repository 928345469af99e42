"""The one definition of every cost and reward term (paper, Appendix A).

Each term is written once, over an ``ops`` namespace, so the IPOPT back end (CasADi
symbols), the reward module and the labeller (numpy arrays) evaluate literally the same
formula. ``NUMPY`` and ``CASADI`` are the two namespaces; a function picks one with
:func:`ops_for` from the type of its input.

Shapes (numpy): base arrays ``x, y, theta`` are ``[..., H]``; sphere trajectories
``[..., H, S, 3]``; joint trajectories ``[..., H, n]``. CasADi versions take column
vectors / matrices with the same element order.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

# ---- constants of Appendix A (also in the paper's Table of hyperparameters)
D_MAX = 0.20  # goal-reward truncation distance d_max, m
LAMBDA_KAPPA = 0.1  # weight of the curvature penalty inside r_lim
BETA_KAPPA = 10.0  # softplus sharpness
EPS_C = 0.05  # collision safety margin epsilon_c, m
EPS = 1e-6  # numerical epsilon in slip, curvature and normalization


def _np_softplus(x):
    return np.logaddexp(0.0, x)


def _np_wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


NUMPY = SimpleNamespace(
    name="numpy",
    where=np.where,
    maximum=np.maximum,
    sqrt=np.sqrt,
    sin=np.sin,
    cos=np.cos,
    abs=np.abs,
    softplus=_np_softplus,
    wrap=_np_wrap,
)


def _casadi_ops():
    import casadi as ca

    def softplus(x):  # overflow-safe: max(x, 0) + log(1 + exp(-|x|))
        return ca.fmax(x, 0) + ca.log(1 + ca.exp(-ca.fabs(x)))

    return SimpleNamespace(
        name="casadi",
        where=ca.if_else,
        maximum=ca.fmax,
        sqrt=ca.sqrt,
        sin=ca.sin,
        cos=ca.cos,
        abs=ca.fabs,
        softplus=softplus,
        wrap=lambda a: ca.atan2(ca.sin(a), ca.cos(a)),
    )


def _torch_ops():
    import torch

    def tensors(a, b):
        """Both operands as tensors, a Python number taking the other operand's dtype and device."""
        ref = a if isinstance(a, torch.Tensor) else b
        return tuple(x if isinstance(x, torch.Tensor) else torch.as_tensor(x, dtype=ref.dtype, device=ref.device) for x in (a, b))

    return SimpleNamespace(
        name="torch",
        where=lambda c, a, b: torch.where(c, *tensors(a, b)),
        maximum=lambda a, b: torch.maximum(*tensors(a, b)),
        sqrt=torch.sqrt,
        sin=torch.sin,
        cos=torch.cos,
        abs=torch.abs,
        softplus=torch.nn.functional.softplus,
        wrap=lambda a: torch.atan2(torch.sin(a), torch.cos(a)),
    )


_CASADI = None
_TORCH = None


def ops_for(x) -> SimpleNamespace:
    """numpy ops for arrays and numbers, CasADi ops for SX/MX/DM, torch ops for tensors (the
    training losses that reuse a term, differentiably)."""
    global _CASADI, _TORCH
    module = type(x).__module__
    if module.startswith("casadi"):
        if _CASADI is None:
            _CASADI = _casadi_ops()
        return _CASADI
    if module.startswith("torch"):
        if _TORCH is None:
            _TORCH = _torch_ops()
        return _TORCH
    return NUMPY


# ----------------------------------------------------------------------------- collision
def collision_penalty(delta, eps_c: float = EPS_C):
    """Phi of eq. collision_penalty on clearance ``delta = D_ESDF(p) - r`` (element-wise).

    Linear inside obstacles (``eps_c/2 - delta``), quadratic in the buffer
    (``(delta - eps_c)^2 / (2 eps_c)``), zero beyond ``eps_c``; C^1 at both joints.
    """
    o = ops_for(delta)
    buffer = o.maximum(eps_c - delta, 0.0)
    return o.where(delta < 0, eps_c / 2 - delta, buffer * buffer / (2 * eps_c))


def collision_penalty_gn_weight(delta, eps_c: float = EPS_C):
    """Gauss-Newton curvature of Phi along ``delta`` (element-wise, >= 0), for the back end's
    Hessian model: Phi written as ``rho^2 / 2`` with ``rho = sqrt(2 Phi)``, the weight is
    ``rho'(delta)^2``. In the buffer this is Phi's exact curvature ``1 / eps_c``; inside an
    obstacle, where Phi is linear and its exact curvature 0 would give a penetrating sphere
    no Newton model, it is ``1 / (eps_c - 2 delta)``, continuous at contact; 0 beyond eps_c.
    """
    o = ops_for(delta)
    return o.where(delta < 0, 1.0 / (eps_c - 2 * delta), o.where(delta < eps_c, 1.0 / eps_c, 0.0 * delta))


# ----------------------------------------------------------------------------- goal
def goal_distance(p, p_star):
    """d_goal of eq. goal_distance: RMS distance of the gripper goal spheres, ``[..., G, 3]``."""
    if ops_for(p).name == "casadi":
        import casadi as ca

        d = p - p_star
        return ca.sqrt(ca.sumsqr(d) / d.numel() * 3)
    p, p_star = np.asarray(p), np.asarray(p_star)
    return np.sqrt(((p - p_star) ** 2).sum(-1).mean(-1))


def goal_reward(d_goal, d_max: float = D_MAX):
    """r~_goal of eq. goal_reward: ``max(1 - d/d_max, 0)``."""
    o = ops_for(d_goal)
    return o.maximum(1.0 - d_goal / d_max, 0.0)


# ----------------------------------------------------------------------------- base
def base_deltas(x, y, theta):
    """(dx_i, dy_i, theta_mid_i, dtheta_i wrapped) for segments i = 1..H-1 (eq. base_delta)."""
    o = ops_for(x)
    if o.name == "casadi":  # row vectors 1 x H (CasADi has no Ellipsis indexing)
        nxt, prv = (lambda a: a[:, 1:]), (lambda a: a[:, :-1])
    else:
        nxt, prv = (lambda a: a[..., 1:]), (lambda a: a[..., :-1])
    dx, dy = nxt(x) - prv(x), nxt(y) - prv(y)
    mid = (nxt(theta) + prv(theta)) / 2
    dth = o.wrap(nxt(theta) - prv(theta))
    return dx, dy, mid, dth


def slip_terms(dx, dy, theta_mid, eps: float = EPS):
    """Per-segment lateral-slip ratio of eq. slip_reward (>= 0; the reward is minus its mean)."""
    o = ops_for(dx)
    lat = dx * o.sin(theta_mid) - dy * o.cos(theta_mid)
    return lat * lat / (dx * dx + dy * dy + eps)


def curvature(dx, dy, dtheta, eps: float = EPS):
    """kappa_i of eq. curvature_definition."""
    o = ops_for(dx)
    return o.abs(dtheta) / (o.sqrt(dx * dx + dy * dy) + eps)


def curvature_penalty(kappa, kappa_max: float, beta: float = BETA_KAPPA):
    """softplus(beta (kappa - kappa_max)) / beta, per segment (eq. curvature_reward);
    ``kappa_max`` is the robot file's (``RobotModel.kappa_max``: 2 m^-1 for the Z1 on the Tracer)."""
    o = ops_for(kappa)
    return o.softplus(beta * (kappa - kappa_max)) / beta


# ----------------------------------------------------------------------------- smoothness
def sphere_second_differences(P):
    """||p_{i+2} - 2 p_{i+1} + p_i||^2 per step and sphere: ``[..., H, S, 3] -> [..., H-2, S]``."""
    P = np.asarray(P)
    a = P[..., 2:, :, :] - 2 * P[..., 1:-1, :, :] + P[..., :-2, :, :]
    return (a * a).sum(-1)


def sphere_second_difference_sum(frames):
    """Sum over steps and spheres of the squared second differences, for a list of per-step
    sphere arrays (numpy ``[S, 3]`` or CasADi ``3 x S``): the symbolic twin of
    ``sphere_second_differences(P).sum()``."""
    if ops_for(frames[0]).name == "casadi":
        import casadi as ca

        sumsqr = ca.sumsqr
    else:
        sumsqr = lambda x: float((np.asarray(x) ** 2).sum())  # noqa: E731
    return sum(sumsqr(c - 2 * b + a) for a, b, c in zip(frames[:-2], frames[1:-1], frames[2:]))


# ----------------------------------------------------------------------------- joints
def joint_violation(q, lower, upper):
    """V(q) of eq. joint_penalty: squared distance beyond the nearer limit, element-wise."""
    o = ops_for(q)
    lo = o.maximum(lower - q, 0.0)
    hi = o.maximum(q - upper, 0.0)
    return lo * lo + hi * hi
