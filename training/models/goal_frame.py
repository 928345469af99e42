"""The goal frame: the policy's coordinates centred on the target (``model.action_frame = "goal"``).

Why: in the start frame the last waypoint is the goal pose composed with a stand-off, i.e. a
rotation of the whole 5 m task the network must learn from a few hundred rows; in a frame at the
target the end of every chunk is almost the same pose (the base a few decimetres from the target,
facing it). Measured on the issue-20 dataset (720 ``il`` rows, 6 scenes): the spread of the final
base pose falls from (2.95, 2.95 m, 1.82 rad) to (0.10, 0.22 m, 0.85 rad), and a goal-only MLP's
final end-effector error on held-out tasks from 0.34 m to 0.057 m median
(docs/DECISIONS.md, "Training that fits"; ``benchmarks/probe_goal_frame.py``).

The frame is planar (SE(2)): its origin is the target's x, y and its x axis the horizontal
direction of the tool's approach axis (the target's x axis; its y axis turned by -90 deg where the
x axis is within ~17 deg of vertical, so the yaw stays defined). Everything the policy sees and
emits is expressed in it: the observation points, the goal (then at x = y = 0, its yaw removed),
the chunk (x, y and heading theta - psi, unwrapped as in the start frame; arm joints unchanged),
and, appended to the arm state, where the robot starts: (x, y, cos, sin) of the start pose.
Every conversion is exact and invertible; ``to_local`` gives back the start-frame chunk the rest
of the code (rollouts, metrics, datasets) uses.
"""

from __future__ import annotations

import math

import torch

START_FEATURES = 4  # start pose in the goal frame: x, y, cos, sin
#: below this horizontal norm the target's x axis is too close to vertical to give a yaw
AXIS_MIN_HORIZONTAL = 0.3


def goal_yaw(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """[B, 4] target orientation in the robot frame -> [B] yaw of its approach direction."""
    w, x, y, z = quat_wxyz.double().unbind(-1)
    xa0, xa1 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)  # rotation matrix column 0, x and y
    ya0, ya1 = 2 * (x * y - w * z), 1 - 2 * (x * x + z * z)  # column 1
    yaw_x = torch.atan2(xa1, xa0)
    yaw_y = torch.atan2(ya1, ya0) - math.pi / 2
    yaw_y = torch.atan2(torch.sin(yaw_y), torch.cos(yaw_y))
    return torch.where(torch.hypot(xa0, xa1) >= AXIS_MIN_HORIZONTAL, yaw_x, yaw_y)


class GoalFrame:
    """The planar frame at one batch of targets (``obs_goal`` [B, 7 + 3G], robot frame)."""

    def __init__(self, obs_goal: torch.Tensor):
        g = obs_goal.double()
        self.dtype = obs_goal.dtype
        self.origin = g[:, :2]  # [B, 2]
        self.yaw = goal_yaw(g[:, 3:7])  # [B]
        self.c, self.s = torch.cos(self.yaw), torch.sin(self.yaw)

    def _broadcast(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """cos, sin [B, 1, ...] and origin [B, 1, ..., 2] shaped to act on points [B, ..., 2]."""
        lead = (xy.shape[0],) + (1,) * (xy.ndim - 2)
        return self.c.reshape(lead), self.s.reshape(lead), self.origin.reshape(*lead, 2)

    def xy_in(self, xy: torch.Tensor) -> torch.Tensor:
        """Robot-frame planar points [B, ..., 2] -> goal frame."""
        xy = xy.double()
        c, s, o = self._broadcast(xy)
        d = xy - o
        return torch.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], dim=-1)

    def xy_out(self, xy: torch.Tensor) -> torch.Tensor:
        """Goal-frame planar points [B, ..., 2] -> robot frame."""
        xy = xy.double()
        c, s, o = self._broadcast(xy)
        return torch.stack([o[..., 0] + c * xy[..., 0] - s * xy[..., 1], o[..., 1] + s * xy[..., 0] + c * xy[..., 1]], dim=-1)

    def chunk_in(self, a_local: torch.Tensor) -> torch.Tensor:
        """Start-frame chunk [B, H, 9] -> goal frame (same dtype)."""
        out = a_local.double().clone()
        out[..., :2] = self.xy_in(out[..., :2])
        out[..., 2] = out[..., 2] - self.yaw[:, None]
        return out.to(a_local.dtype)

    def chunk_out(self, a_goal: torch.Tensor) -> torch.Tensor:
        """Goal-frame chunk [B, H, 9] -> start frame (same dtype)."""
        out = a_goal.double().clone()
        out[..., :2] = self.xy_out(out[..., :2])
        out[..., 2] = out[..., 2] + self.yaw[:, None]
        return out.to(a_goal.dtype)

    def points_in(self, pts: torch.Tensor) -> torch.Tensor:
        """Robot-frame points [B, N, 3] -> goal frame (z unchanged)."""
        return torch.cat([self.xy_in(pts[..., :2]), pts[..., 2:].double()], dim=-1).to(pts.dtype)

    def goal_in(self, obs_goal: torch.Tensor) -> torch.Tensor:
        """``obs_goal`` in the goal frame: position (0, 0, z), quaternion with the yaw removed, points."""
        g = obs_goal.double()
        B = g.shape[0]
        pos = torch.cat([self.xy_in(g[:, None, :2])[:, 0], g[:, 2:3]], dim=-1)
        hw, hz = torch.cos(-self.yaw / 2), torch.sin(-self.yaw / 2)  # q_z(-psi) * q
        w, x, y, z = g[:, 3:7].unbind(-1)
        quat = torch.stack([hw * w - hz * z, hw * x - hz * y, hw * y + hz * x, hw * z + hz * w], dim=-1)
        pts = self.points_in(g[:, 7:].reshape(B, -1, 3)).reshape(B, -1)
        return torch.cat([pos, quat, pts], dim=-1).to(self.dtype)

    def start_features(self) -> torch.Tensor:
        """[B, 4]: the start pose (the robot frame's origin) in the goal frame: x, y, cos, sin."""
        xy = self.xy_in(torch.zeros_like(self.origin)[:, None])[:, 0]
        return torch.cat([xy, torch.cos(-self.yaw)[:, None], torch.sin(-self.yaw)[:, None]], dim=-1).to(self.dtype)
