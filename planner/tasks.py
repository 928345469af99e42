"""Tasks: a collision-free start configuration and a target end-effector pose.

A target is drawn on a reachable region (table tops, shelf boards, counters) and kept only
if a collision-free whole-body goal configuration exists, found by the planner's own
CasADi IK (``planner.frontend.ik``) from the target pose alone. Starts are drawn on the
same connected free floor, metres away (the paper's trajectories move the base 4.4-5.5 m
on average), with the arm in a collision-free travel pose.

Rejections are counted by reason so a run can say why tasks were dropped.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from planner.errors import PlannerUserError
from planner.robot import kinematics as K
from planner.robot.model import RobotModel
from rlmm_core.config import StrictConfig
from rlmm_core.geometry import quat_wxyz_from_matrix

#: Travel poses the start arm is drawn around (q1..q6): folded-forward and raised.
TRAVEL_POSES = np.array(
    [
        [0.0, 0.6, -0.9, 0.3, 0.0, 0.0],
        [0.0, 1.0, -1.4, 0.4, 0.0, 0.0],
        [0.0, 0.3, -0.6, 0.3, 0.0, 0.0],
    ]
)


@dataclass
class TaskConfig(StrictConfig):
    """The ``[tasks]`` table: how starts and targets are drawn."""

    SECTION = "tasks"
    ERROR = PlannerUserError

    start_distance_m: tuple[float, float] = (2.0, 7.0)  # straight-line base start-goal distance
    target_height_m: tuple[float, float] = (0.10, 0.25)  # tool centre above the region surface
    approach_max_up: float = 0.3  # tool x axis (approach) z-component at most this (no reaching upward)
    travel_pose_noise_rad: float = 0.25
    # the folded travel arm turned about its vertical shoulder axis (q1) and its wrist roll
    # (q6) by uniform angles in +-these (clipped to the joint limits): the robot arrives with
    # its folded arm in any orientation. The stored chunks' mean arm path rose from 4.6 to
    # 5.9 rad with them (30 seeds; the paper's Table 1: about 8 rad)
    travel_yaw_range_rad: float = 2.6
    travel_roll_range_rad: float = 2.8
    max_attempts: int = 40

    def check(self) -> None:
        self.ordered_pair("start_distance_m", "target_height_m", lo=0.0)
        self.in_range("approach_max_up", lo=-1.0, hi=1.0)
        self.in_range("travel_pose_noise_rad", "travel_yaw_range_rad", "travel_roll_range_rad", lo=0.0)
        self.in_range("max_attempts", lo=1)


@dataclass
class Task:
    """One planning problem. Quaternions are wxyz."""

    task_id: str
    scene_id: str
    seed: int
    start_q: np.ndarray  # [9]
    target_T: np.ndarray  # [4, 4] tool pose, world
    target_goal_points: np.ndarray  # [G, 3] where the gripper goal spheres must end
    region: str = ""
    goal_q: np.ndarray | None = None  # the IK solution that proved feasibility (a hint, not ground truth)

    @property
    def target_pos(self) -> np.ndarray:
        return self.target_T[:3, 3].copy()

    @property
    def target_quat_wxyz(self) -> np.ndarray:
        return quat_wxyz_from_matrix(self.target_T[:3, :3])


@dataclass
class Rejections:
    counts: Counter = field(default_factory=Counter)

    def add(self, reason: str) -> None:
        self.counts[reason] += 1

    def as_dict(self) -> dict[str, int]:
        return dict(sorted(self.counts.items()))


def _look_rotation(approach: np.ndarray, roll: float) -> np.ndarray:
    """Tool frame with x along ``approach`` and a roll about it."""
    x = approach / np.linalg.norm(approach)
    up = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    y = np.cross(up, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    c, s = math.cos(roll), math.sin(roll)
    return np.column_stack([x, c * y + s * z, -s * y + c * z])


#: downward approach pitch (rad) of targets: 0 = horizontal, 0.9 ~ 50 degrees down; inside
#: a shelf (free height below SHELF_FREE_HEIGHT_M) close to horizontal
APPROACH_PITCH_RAD = (0.0, 0.9)
SHELF_APPROACH_PITCH_RAD = (0.0, 0.3)
SHELF_FREE_HEIGHT_M = 0.35


def approach_pitch_range(region) -> tuple[float, float]:
    """The pitch range targets on ``region`` are drawn from."""
    return SHELF_APPROACH_PITCH_RAD if region.free_height < SHELF_FREE_HEIGHT_M else APPROACH_PITCH_RAD


def sample_target_pose(region, rng: np.random.Generator, cfg: TaskConfig, approach_yaw=None, position=None) -> np.ndarray:
    """A tool pose above ``region``: approach horizontal-to-downward, given (or random) yaw
    and a random roll. The caller picks the yaw from a free base pose, so the gripper comes
    from the side the robot can stand on (not through the wall behind a shelf)."""
    p = region.sample(1, rng, cfg.target_height_m)[0] if position is None else np.asarray(position, float)
    yaw = rng.uniform(-math.pi, math.pi) if approach_yaw is None else float(approach_yaw)
    pitch = rng.uniform(*APPROACH_PITCH_RAD)
    if region.free_height < SHELF_FREE_HEIGHT_M:  # inside a shelf: approach close to horizontal
        pitch = rng.uniform(*SHELF_APPROACH_PITCH_RAD)
    approach = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)])
    T = np.eye(4)
    T[:3, :3] = _look_rotation(approach, rng.uniform(-0.5, 0.5))
    T[:3, 3] = p
    return T


def travel_arm(robot: RobotModel, rng: np.random.Generator, cfg: TaskConfig) -> np.ndarray:
    base = TRAVEL_POSES[rng.integers(len(TRAVEL_POSES))]
    q = base + rng.normal(0.0, cfg.travel_pose_noise_rad, size=6)
    q[0] += rng.uniform(-cfg.travel_yaw_range_rad, cfg.travel_yaw_range_rad)
    q[5] += rng.uniform(-cfg.travel_roll_range_rad, cfg.travel_roll_range_rad)
    return np.clip(q, robot.arm_lower, robot.arm_upper)


def robot_clearance(robot: RobotModel, esdf, q: np.ndarray) -> float:
    """Min over spheres of ESDF(centre) - radius (m) at configuration ``q``."""
    c = K.sphere_centers(robot, q)
    return float((esdf.query(c) - robot.spheres.radius).min())
