"""The five raw reward components of Appendix A on one stored action chunk.

Every formula comes from ``planner.costs.terms`` (the one definition the optimizer and
the labeller use too); this module only wires them to the chunk: forward kinematics for
the collision spheres and gripper goal points, the scene's ESDF for D_ESDF, the robot's
arm limits.

The components are evaluated on the chunk **as stored** (``float32`` cast back to
float64), so anyone can recompute a row's rewards from its ``action`` column and get the
same numbers. Signs follow the paper: ``goal`` is in [0, 1] (1 = exact hit), the other
four are <= 0 (0 = no violation); ``lim = L_slip + lambda L_kappa`` with both L <= 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.rewards_norm import REWARD_KEYS
from planner.costs import terms as T
from planner.robot import kinematics as K
from planner.robot.model import RobotModel


@dataclass(frozen=True)
class RawRewards:
    """r~_goal, r~_lim, r~_colli, r~_smooth, r~_joint of one chunk (plus parts for checks)."""

    goal: float
    lim: float
    colli: float
    smooth: float
    joint: float
    d_goal_m: float  # RMS gripper goal-sphere error at the last waypoint
    slip: float  # L_slip (<= 0)
    curvature: float  # L_kappa (<= 0)

    def as_row(self) -> dict[str, float]:
        """The ``reward_<k>_raw`` columns."""
        return {f"reward_{k}_raw": float(getattr(self, k)) for k in REWARD_KEYS}

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, k) for k in REWARD_KEYS], dtype=np.float64)


def goal_component(robot: RobotModel, q_last: np.ndarray, target_goal_points: np.ndarray) -> tuple[float, float]:
    """(r~_goal, d_goal): eqs. goal_distance and goal_reward at the chunk's last waypoint."""
    p = K.goal_points(robot, np.asarray(q_last, dtype=np.float64))
    d = float(T.goal_distance(p, np.asarray(target_goal_points, dtype=np.float64)))
    return float(T.goal_reward(d)), d


def lim_component(robot: RobotModel, q: np.ndarray) -> tuple[float, float, float]:
    """(r~_lim, L_slip, L_kappa) of eqs. lim_reward, slip_reward, curvature_reward on ``q`` [H, 9],
    with the robot file's kappa_max."""
    q = np.asarray(q, dtype=np.float64)
    dx, dy, mid, dth = T.base_deltas(q[:, 0], q[:, 1], q[:, 2])
    l_slip = -float(np.mean(T.slip_terms(dx, dy, mid)))
    l_kappa = -float(np.mean(T.curvature_penalty(T.curvature(dx, dy, dth), robot.kappa_max)))
    return l_slip + T.LAMBDA_KAPPA * l_kappa, l_slip, l_kappa


def colli_component(robot: RobotModel, esdf, spheres_world: np.ndarray) -> float:
    """r~_colli of eq. collision_reward: minus the mean Phi over H x M_tot spheres."""
    delta = esdf.query(spheres_world) - robot.spheres.radius  # [H, S] clearance delta
    return -float(np.mean(T.collision_penalty(delta)))


def smooth_component(spheres_world: np.ndarray) -> float:
    """r~_smooth of eq. smooth_reward: minus the mean squared sphere second difference."""
    return -float(np.mean(T.sphere_second_differences(spheres_world)))


def joint_component(robot: RobotModel, q: np.ndarray) -> float:
    """r~_joint of eq. joint_reward: minus the mean V(q) over H x 6 arm joints."""
    arm = np.asarray(q, dtype=np.float64)[:, 3:]
    return -float(np.mean(T.joint_violation(arm, robot.arm_lower, robot.arm_upper)))


def raw_rewards(robot: RobotModel, esdf, chunk_q: np.ndarray, target_goal_points: np.ndarray) -> RawRewards:
    """All five raw components of a chunk ``[H, 9]`` (use the stored float32 values)."""
    q = np.asarray(chunk_q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 9 or q.shape[0] < 3:
        raise ValueError(f"chunk must be [H >= 3, 9], got {q.shape}")
    spheres = K.sphere_centers(robot, q)  # [H, S, 3]
    goal, d = goal_component(robot, q[-1], target_goal_points)
    lim, slip, kappa = lim_component(robot, q)
    return RawRewards(goal=goal, lim=lim, colli=colli_component(robot, esdf, spheres), smooth=smooth_component(spheres),
                      joint=joint_component(robot, q), d_goal_m=d, slip=slip, curvature=kappa)
