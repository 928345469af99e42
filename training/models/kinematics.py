"""Differentiable forward kinematics of the robot's chain program, in torch.

The same ``RobotModel.joints`` / ``RobotModel.frames`` (read from pinocchio) that the numpy and
CasADi versions in ``planner.robot.kinematics`` interpret, so the training loss, the planner's
costs and the labeller's success rule see one robot. Used by the training losses in task space
(``training.task_losses``): the end-effector error of a predicted chunk's last waypoint and the
collision spheres' clearance along it.
"""

from __future__ import annotations

import torch

from planner.robot.model import RobotModel


def _axis_rotation(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues rotation about a fixed unit axis [3], batched over ``angle`` [B] -> [B, 3, 3]."""
    c, s = torch.cos(angle), torch.sin(angle)
    C = 1.0 - c
    x, y, z = axis.unbind(-1)
    rows = [
        c + x * x * C, x * y * C - z * s, x * z * C + y * s,
        y * x * C + z * s, c + y * y * C, y * z * C - x * s,
        z * x * C - y * s, z * y * C + x * s, c + z * z * C,
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(angle.shape + (3, 3))


class TorchChain:
    """FK of ``robot`` for configurations ``[B, 9]`` (base x, y, theta, arm q1..q6), any float dtype."""

    def __init__(self, robot: RobotModel, dtype: torch.dtype = torch.float64):
        self.robot = robot
        self.dtype = dtype
        self.placements = [torch.as_tensor(j.placement, dtype=dtype) for j in robot.joints]
        self.axes = [torch.as_tensor(j.axis if j.kind != "planar" else [0.0, 0.0, 1.0], dtype=dtype) for j in robot.joints]
        gf = robot.frames[robot.goal_frame]
        self.goal_joint = gf.joint
        self.goal_placement = torch.as_tensor(gf.placement, dtype=dtype)
        self.goal_points_local = torch.as_tensor(robot.goal_points_local, dtype=dtype)  # [G, 3]
        self.body_frames = [(robot.frames[n].joint, torch.as_tensor(robot.frames[n].placement, dtype=dtype)) for n in robot.bodies]
        sp = robot.spheres
        self.sphere_body = None if sp is None else torch.as_tensor(sp.body, dtype=torch.long)
        self.sphere_local = None if sp is None else torch.as_tensor(sp.center_local, dtype=dtype)  # [S, 3]
        self.sphere_radius = None if sp is None else torch.as_tensor(sp.radius, dtype=dtype)  # [S]

    def joint_transforms(self, q: torch.Tensor) -> list[torch.Tensor]:
        """World transform [B, 4, 4] of every chain joint (the frame the configuration's base pose is in)."""
        q = q.to(self.dtype)
        B = q.shape[0]
        out: list[torch.Tensor] = []
        for j, placement, axis in zip(self.robot.joints, self.placements, self.axes):
            R = torch.zeros(B, 3, 3, dtype=self.dtype, device=q.device)
            p = torch.zeros(B, 3, dtype=self.dtype, device=q.device)
            if j.kind == "planar":
                c, s = torch.cos(q[:, 2]), torch.sin(q[:, 2])
                R = torch.stack([c, -s, torch.zeros_like(c), s, c, torch.zeros_like(c),
                                 torch.zeros_like(c), torch.zeros_like(c), torch.ones_like(c)], dim=-1).reshape(B, 3, 3)  # fmt: skip
                p = torch.stack([q[:, 0], q[:, 1], torch.zeros_like(c)], dim=-1)
            else:
                R = _axis_rotation(axis.to(q.device), q[:, j.q_index])
            M = torch.cat([torch.cat([R, p[:, :, None]], dim=-1),
                           torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=self.dtype, device=q.device).expand(B, 1, 4)], dim=1)  # fmt: skip
            local = placement.to(q.device) @ M
            out.append(local if j.parent < 0 else out[j.parent] @ local)
        return out

    def sphere_centers(self, q: torch.Tensor) -> torch.Tensor:
        """Every collision sphere's centre [B, S, 3] (Appendix A, eq. collision_sphere_fk) of configurations [B, 9]."""
        if self.sphere_body is None:
            raise ValueError("this robot model has no collision spheres")
        oMi = self.joint_transforms(q)
        T = torch.stack([oMi[j] @ P.to(q.device) for j, P in self.body_frames], dim=1)[:, self.sphere_body]  # [B, S, 4, 4]
        c = self.sphere_local.to(q.device)
        return torch.einsum("bsij,sj->bsi", T[..., :3, :3], c) + T[..., :3, 3]

    def goal_points(self, q: torch.Tensor) -> torch.Tensor:
        """Gripper goal-point centres [B, G, 3] (Appendix A, eq. goal_distance) of configurations [B, 9]."""
        T = self.joint_transforms(q)[self.goal_joint] @ self.goal_placement.to(q.device)
        pts = self.goal_points_local.to(q.device)
        return torch.einsum("bij,gj->bgi", T[:, :3, :3], pts) + T[:, None, :3, 3]
