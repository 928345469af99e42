"""The one definition of the success criterion, the metrics and the quality label.

Appendix B: a rollout succeeds only if the final end-effector position error is below
4 cm, the orientation error below 20 degrees, and the whole executed trajectory has no
collision and no dynamic-constraint violation. Collisions are checked exactly: python-fcl
on the robot's convex collision hulls against the scene's convex pieces, densely
interpolated between waypoints. The metrics (Base Len., Arm Len., Smooth.) follow eqs.
base_path_metric, arm_path_metric and the positive counterpart of eq. smooth_reward.

The planner's labeller, the dataset generator and ``training evaluate`` all call
:func:`evaluate_trajectory`; the label adds the solver's convergence (Appendix B: high
quality = the optimizer converged and every check passes).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from planner import costs as C
from planner.robot import kinematics as K
from planner.robot.model import RobotModel

POS_TOL_M = 0.04  # Appendix B
ROT_TOL_RAD = math.radians(20.0)  # Appendix B
CLEARANCE_DEFECT_M = 0.01  # collision-free but closer than this to an obstacle: "clearance"
SLIP_TOL = 0.01  # lateral-slip ratio (eq. slip_reward's summand) allowed per segment
KAPPA_TOL = 0.05  # curvature above kappa_max + this (1/m) violates the turning radius
MIN_SEGMENT_M = 1e-3  # slip and curvature are judged on segments that actually move
JOINT_TOL_RAD = 1e-6
#: "non_smooth" defect: max per-step squared second difference of any collision sphere
#: above this (m^2): a 10 cm kink between consecutive 50-waypoint chunk steps. Measured on
#: chunks of 20 benchmark plans (docs/DECISIONS.md): smooth ones reach 1-6 cm (the gripper
#: of an unfolding arm curves at ~0.4 m radius while moving ~0.15 m per step), kinked
#: ones 19-26 cm.
NON_SMOOTH_MAX_DD2 = 1e-2
DENSE_STEP_M = 0.015  # no robot point moves more than this between exact collision checks

DEFECTS = ("goal", "collision", "self_collision", "clearance", "non_smooth", "curvature", "slip", "joint_limit")


@dataclass
class TrajectoryMetrics:
    success: bool
    ee_pos_error_m: float
    ee_rot_error_rad: float
    in_collision: bool  # scene collision anywhere along the densely interpolated motion
    self_collision: bool
    min_clearance_m: float  # exact (fcl) minimum robot-scene distance along the motion; 0 in collision
    joint_limit_violation: bool
    base_path_length_m: float
    arm_path_length_rad: float
    smoothness: float  # mean squared second difference of the sphere trajectories (m^2)
    max_curvature_per_m: float
    max_slip: float
    defects: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


class Checker:
    """Exact-geometry checks for one scene (fcl world + robot hulls), reused across trajectories."""

    def __init__(self, robot: RobotModel, world) -> None:
        from planner.world.collision import RobotCollisionModel

        self.robot, self.world = robot, world
        # one set of fcl hulls per robot object (built in ~2 s), kept on the robot itself: a
        # cache keyed by id() could hand a new robot the hulls of a freed one
        rcm = robot.__dict__.get("_collision_model")
        if rcm is None:
            rcm = robot.__dict__["_collision_model"] = RobotCollisionModel(robot)
        self.rcm = rcm


def rotation_error(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle (rad) between two rotations."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def path_lengths(q: np.ndarray) -> tuple[float, float]:
    """(L_base, L_arm) of eqs. base_path_metric and arm_path_metric."""
    d = np.diff(q, axis=0)
    return float(np.linalg.norm(d[:, :2], axis=1).sum()), float(np.abs(d[:, 3:]).sum())


def smoothness(robot: RobotModel, q: np.ndarray) -> tuple[float, float]:
    """(mean, max) of the per-step squared sphere second differences (positive smooth term)."""
    dd = C.sphere_second_differences(K.sphere_centers(robot, q))
    return float(dd.mean()), float(dd.max())


def base_violations(robot: RobotModel, q: np.ndarray) -> tuple[float, float]:
    """(max curvature, max slip ratio) over segments that move at least MIN_SEGMENT_M."""
    dx, dy, mid, dth = C.base_deltas(q[:, 0], q[:, 1], q[:, 2])
    ds = np.hypot(dx, dy)
    moving = ds >= MIN_SEGMENT_M
    kappa = C.curvature(dx, dy, dth)
    # a heading change while standing still is an in-place turn: infinite curvature
    still_turning = (~moving) & (np.abs(dth) > robot.kappa_max * MIN_SEGMENT_M + 1e-9)
    kmax = float(kappa[moving].max()) if moving.any() else 0.0
    if still_turning.any():
        kmax = math.inf
    slip = C.slip_terms(dx, dy, mid)
    smax = float(slip[moving].max()) if moving.any() else 0.0
    return kmax, smax


def self_collision(checker: Checker, q: np.ndarray) -> bool:
    """Exact hull-vs-hull check of the robot file's self-collision pairs at every waypoint."""
    import fcl

    rcm = checker.rcm
    T = K.body_transforms(checker.robot, q)
    req = fcl.CollisionRequest()
    for Tk in T:
        rcm.set_configuration(Tk)
        for a, b in checker.robot.self_collision_pairs:
            if fcl.collide(rcm.objects[a], rcm.objects[b], req, fcl.CollisionResult()):
                return True
    return False


def evaluate_trajectory(robot: RobotModel, world, q_traj: np.ndarray, target_goal_points: np.ndarray, target_T: np.ndarray,
                        checker: Checker | None = None) -> TrajectoryMetrics:  # fmt: skip
    """Metrics and success of a trajectory ``[H, 9]`` (world frame) for a target pose."""
    q = robot.check_q(q_traj, name="q_traj").reshape(-1, 9).copy()
    q[:, 2] = np.unwrap(q[:, 2])
    checker = checker or Checker(robot, world)
    T_end = K.tool_pose(robot, q[-1])
    pos_err = float(np.linalg.norm(T_end[:3, 3] - target_T[:3, 3]))
    rot_err = rotation_error(T_end[:3, :3], target_T[:3, :3])
    motion = world.check_motion(checker.rcm, q, max_step=DENSE_STEP_M, compute_distance=True)
    selfc = self_collision(checker, q)
    jl = bool(np.any(q[:, 3:] < robot.arm_lower - JOINT_TOL_RAD) or np.any(q[:, 3:] > robot.arm_upper + JOINT_TOL_RAD))
    lb, la = path_lengths(q)
    sm_mean, sm_max = smoothness(robot, q) if len(q) >= 3 else (0.0, 0.0)
    kmax, smax = base_violations(robot, q)
    defects = []
    if pos_err >= POS_TOL_M or rot_err >= ROT_TOL_RAD:
        defects.append("goal")
    if not motion.collision_free:
        defects.append("collision")
    if selfc:
        defects.append("self_collision")
    if motion.collision_free and motion.min_distance < CLEARANCE_DEFECT_M:
        defects.append("clearance")
    if sm_max > NON_SMOOTH_MAX_DD2:
        defects.append("non_smooth")
    if kmax > robot.kappa_max + KAPPA_TOL:
        defects.append("curvature")
    if smax > SLIP_TOL:
        defects.append("slip")
    if jl:
        defects.append("joint_limit")
    dynamic_ok = not ({"curvature", "slip", "joint_limit"} & set(defects))
    success = pos_err < POS_TOL_M and rot_err < ROT_TOL_RAD and motion.collision_free and not selfc and dynamic_ok
    return TrajectoryMetrics(success, pos_err, rot_err, not motion.collision_free, selfc, float(motion.min_distance), jl,
                             lb, la, sm_mean, kmax, smax, defects)  # fmt: skip


@dataclass
class Label:
    quality: str  # "high" or "suboptimal"
    defects: list[str]
    metrics: TrajectoryMetrics
    converged: bool


def label(robot: RobotModel, world, q_traj: np.ndarray, task, converged: bool, checker: Checker | None = None) -> Label:
    """High quality = the optimizer converged and the trajectory has no defect (Appendix B)."""
    m = evaluate_trajectory(robot, world, q_traj, task.target_goal_points, task.target_T, checker)
    high = converged and m.success and not m.defects
    return Label("high" if high else "suboptimal", list(m.defects), m, bool(converged))
