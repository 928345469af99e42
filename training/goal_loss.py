"""The goal-point loss: where the predicted chunk's last waypoint puts the gripper (``pretrain.goal_loss_weight``).

Why: Appendix B's success needs the tool within 4 cm and 20 deg of the target, and the flow loss
weighs that end pose like any of the 450 entries of the chunk. On the issue-20 dataset a policy at
0.17 m median final end-effector error (BENCHMARKS.md, "Training that fits") failed the goal test on
90 % of the seen tasks, collisions or not. This term measures the miss in the task space the
success rule uses: the gripper's goal points (Appendix A's goal distance, the same points and the
same FK as the planner and the reward) at the predicted clean chunk's last waypoint against the
target's, in units of the success tolerance,

    L_goal = t * mean_g ||p_g(a_1_hat[H]) - p_g*||^2 / tol^2,

weighted by the flow time t because a_1_hat is the conditional mean of the data: at small t it
averages several routes (and their end poses), at t -> 1 it is one route, which is what sampling's
last Euler step outputs. The paper trains with L_FM alone; ``goal_loss_weight = 0`` (the default and
``paper``) is exactly that.
"""

from __future__ import annotations

import torch

from planner.quality import POS_TOL_M
from planner.robot.model import RobotModel
from training.models.kinematics import TorchChain


def sideways_loss(policy, a1_hat: torch.Tensor, obs_goal: torch.Tensor, t: torch.Tensor,
                  tolerance_m: float = POS_TOL_M) -> torch.Tensor:  # fmt: skip
    """L_side [B] = t * sum_k lat_k^2 / tol^2: the sideways displacement of every base segment of the
    predicted clean chunk across its mid-segment heading, the numerator of eq. slip_reward (the same
    quantity as ``planner.quality.sideways_m``; the expert's chunks have ~2 mm in all).

    Why: the goal-point loss makes a chunk end on the target, but nothing ties a waypoint's
    predicted heading to the direction its base positions move; free headings asked the base to
    slide ~2 m sideways per chunk, which the tracker turns into swerves and collisions
    (BENCHMARKS.md, "Training that fits"). Zero on the data, so it biases nothing the data says.
    """
    c = policy.to_local(a1_hat, obs_goal.to(a1_hat.device)).float()
    d = c[:, 1:, :2] - c[:, :-1, :2]
    mid = (c[:, 1:, 2] + c[:, :-1, 2]) / 2
    lat = d[..., 0] * torch.sin(mid) - d[..., 1] * torch.cos(mid)
    return t.float() * lat.square().sum(dim=-1) / tolerance_m**2


class GoalPointLoss:
    """Per-sample goal-point miss of predicted chunks, differentiable through the policy's frame."""

    def __init__(self, robot: RobotModel | None = None, tolerance_m: float = POS_TOL_M):
        if robot is None:
            from planner.robot.model import load_robot

            robot = load_robot()
        self.chain = TorchChain(robot, dtype=torch.float32)
        self.tolerance_m = tolerance_m

    def miss_m(self, last_local: torch.Tensor, obs_goal: torch.Tensor) -> torch.Tensor:
        """Mean goal-point distance (m) [B] of start-frame waypoints [B, 9] to ``obs_goal``'s points."""
        pts = self.chain.goal_points(last_local.float())
        target = obs_goal[:, 7:].float().to(pts.device).reshape(pts.shape)
        return (pts - target).norm(dim=-1).mean(dim=-1)

    def __call__(self, policy, a1_hat: torch.Tensor, obs_goal: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``a1_hat`` [B, H, 9] normalised in ``policy``'s frame, flow times ``t`` [B] -> L_goal [B]."""
        obs_goal = obs_goal.to(a1_hat.device)
        last = policy.to_local(a1_hat, obs_goal)[:, -1]  # whole chunk: the statistics may be per waypoint
        pts = self.chain.goal_points(last.float())
        target = obs_goal[:, 7:].float().reshape(pts.shape)
        sq = (pts - target).square().sum(dim=-1).mean(dim=-1)
        return t.float() * sq / self.tolerance_m**2
