"""Training losses in task space, on the predicted clean chunk a_1_hat (all off in ``paper``).

- the goal-point loss (``pretrain.goal_loss_weight``): where the last waypoint puts the gripper;
- the sideways loss (``pretrain.sideways_loss_weight``): base motion across the heading;
- the collision loss (``pretrain.collision_loss_weight``): the robot's collision spheres against
  the scene's ESDF, with the planner's own penalty (eq. collision_penalty).

``ChunkObjective`` adds them to the flow loss with the config's weights: pretraining takes its batch
mean, the action-space post-training baselines (AWR, IQL) its advantage-weighted mean, so a policy
is fine-tuned with the objective it was pretrained with.

The goal-point loss, in detail:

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

    def __call__(self, policy, a1_hat: torch.Tensor, obs_goal: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``a1_hat`` [B, H, 9] normalised in ``policy``'s frame, flow times ``t`` [B] -> L_goal [B]."""
        obs_goal = obs_goal.to(a1_hat.device)
        last = policy.to_local(a1_hat, obs_goal)[:, -1]  # whole chunk: the statistics may be per waypoint
        pts = self.chain.goal_points(last.float())
        target = obs_goal[:, 7:].float().reshape(pts.shape)
        sq = (pts - target).square().sum(dim=-1).mean(dim=-1)
        return t.float() * sq / self.tolerance_m**2


class TorchESDF:
    """A scene's signed distance grid (``planner.world.esdf.ESDF``) queried in torch: trilinear,
    clamped onto the grid box, differentiable in the query points (the same field as ``ESDF.query``)."""

    def __init__(self, esdf, dtype: torch.dtype = torch.float32):
        self.values = torch.as_tensor(esdf.values, dtype=dtype)
        self.origin = torch.as_tensor(esdf.origin, dtype=dtype)
        self.resolution = float(esdf.resolution)
        self.n = torch.as_tensor(esdf.values.shape, dtype=dtype)

    def query(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance [...] at points [..., 3]."""
        p = points.reshape(-1, 3).to(self.values.dtype)
        u = ((p - self.origin) / self.resolution).clamp(min=torch.zeros(3, dtype=p.dtype), max=self.n - 1)
        i0 = torch.minimum(u.detach().floor().long(), (self.n - 2).long())
        f = u - i0
        nx, ny, nz = self.values.shape
        flat = self.values.reshape(-1)
        out = torch.zeros(p.shape[0], dtype=p.dtype)
        for a in (0, 1):
            wa = f[:, 0] if a else 1 - f[:, 0]
            for b in (0, 1):
                wb = f[:, 1] if b else 1 - f[:, 1]
                for c in (0, 1):
                    wc = f[:, 2] if c else 1 - f[:, 2]
                    idx = ((i0[:, 0] + a) * ny + (i0[:, 1] + b)) * nz + (i0[:, 2] + c)
                    out = out + wa * wb * wc * flat[idx]
        return out.reshape(points.shape[:-1])


class CollisionLoss:
    """L_col [B] = t * sum_{k, s} Phi(D(c_s(q_k)) - r_s) / eps_c over the waypoints k of the predicted
    clean chunk (every ``stride``-th) and the robot's collision spheres s: the planner's collision
    penalty (``planner.costs.collision_penalty``: linear inside obstacles, quadratic in the eps_c
    buffer, zero beyond), in units of its margin, on the scene's ESDF.

    Why: with the goal-point and sideways losses the planned chunks reach the target but their
    route still cuts through obstacles (planned chunks collide as often as executed ones,
    BENCHMARKS.md "Training that fits"); the flow loss sees a route 0.1 m through a table leg as a
    0.1 m error like any other. The expert's chunks keep the buffer, so on the data it is ~0.

    Needs the batch's ``scene_id`` and ``start_q`` (world start pose); scenes are read from the
    dataset's scene store once each.
    """

    def __init__(self, scene_dir, robot: RobotModel | None = None, stride: int = 2):
        from datagen.scenes.store import SceneStore

        if robot is None:
            from planner.robot.model import load_robot

            robot = load_robot()
        self.chain = TorchChain(robot, dtype=torch.float32)
        if self.chain.sphere_radius is None:
            raise ValueError("the collision loss needs a robot model with collision spheres")
        self.store = SceneStore(scene_dir)
        self.stride = int(stride)
        self._esdf: dict[str, TorchESDF] = {}

    def esdf(self, scene_id: str) -> TorchESDF:
        if scene_id not in self._esdf:
            self._esdf[scene_id] = TorchESDF(self.store.load(scene_id).esdf)
        return self._esdf[scene_id]

    def __call__(self, policy, a1_hat: torch.Tensor, batch: dict, t: torch.Tensor) -> torch.Tensor:
        from planner.costs import collision_penalty
        from planner.costs.terms import EPS_C
        from training.data.transforms import action_to_world

        local = policy.to_local(a1_hat, batch["obs_goal"].to(a1_hat.device))[:, :: self.stride].float()
        world = action_to_world(local, batch["start_q"][:, :3].float().to(local.device))
        B, K = world.shape[:2]
        centres = self.chain.sphere_centers(world.reshape(B * K, 9)).reshape(B, K, -1, 3)
        ids = list(batch["scene_id"])
        out = torch.zeros(B, dtype=torch.float32, device=a1_hat.device)
        for sid in sorted(set(ids)):
            rows = torch.tensor([i for i, x in enumerate(ids) if x == sid])
            d = self.esdf(sid).query(centres[rows].cpu()).to(centres.device)
            phi = collision_penalty(d - self.chain.sphere_radius.to(d.device))
            out = out.index_add(0, rows.to(out.device), phi.sum(dim=(1, 2)) / EPS_C)
        return t.float() * out


class ChunkObjective:
    """The per-sample pretraining objective on one flow forward pass,

        L [B] = L_FM + w_goal L_goal + w_side L_side + w_col L_col,

    with the weights of a ``PretrainConfig`` (all zero: L_FM alone, Appendix C). Each term is built
    only when its weight is positive; the collision loss needs the dataset's scene store."""

    def __init__(self, pc, scene_dir=None, robot: RobotModel | None = None):
        from training.errors import TrainingError

        self.weights = {"goal": float(pc.goal_loss_weight), "sideways": float(pc.sideways_loss_weight),
                        "collision": float(pc.collision_loss_weight)}
        self.goal = GoalPointLoss(robot) if self.weights["goal"] > 0 else None
        self.collision = None
        if self.weights["collision"] > 0:
            if scene_dir is None:
                raise TrainingError("pretrain.collision_loss_weight > 0 needs the dataset's scene store (scene_dir)")
            self.collision = CollisionLoss(scene_dir, robot)

    def __call__(self, policy, flow: torch.Tensor, a1_hat: torch.Tensor, batch: dict,
                 t: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # fmt: skip
        """(L [B], {term name: [B]} for the terms in use) from ``flow_terms``' outputs. The task-space
        terms run in float32 (FK is a chain of small matmuls; outside any autocast region)."""
        a1_hat = a1_hat.float()
        terms: dict[str, torch.Tensor] = {}
        if self.goal is not None:
            terms["goal"] = self.goal(policy, a1_hat, batch["obs_goal"], t)
        if self.weights["sideways"] > 0:
            terms["sideways"] = sideways_loss(policy, a1_hat, batch["obs_goal"], t)
        if self.collision is not None:
            terms["collision"] = self.collision(policy, a1_hat, batch, t)
        total = flow.float()
        for name, term in terms.items():
            total = total + self.weights[name] * term
        return total, terms
