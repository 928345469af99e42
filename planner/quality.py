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
#: "non_smooth" defect (a kink): some collision sphere's second difference between
#: consecutive chunk waypoints is at least NON_SMOOTH_MIN_M long *and* at least KINK_RATIO
#: of that sphere's step there (the larger of its two steps, floored at KINK_MIN_STEP_M).
#: The ratio is how far the sphere's velocity turns or changes speed in one step, whatever
#: the path's length: on a rigid base turn every sphere's velocity turns by kappa * step
#: (0.4 at kappa_max and 0.2 m steps), a reversal gives 2, and an arm motion compressed
#: into one step ~1. A bare 10 cm threshold (the rule until 2026-12) flagged smooth
#: kappa_max turns of long paths, whose 50 waypoints lie 0.2-0.3 m apart: on 115 plans of
#: the six lowest-yield training scenes, 21 cusp-free plans were flagged, 8 of them at
#: ratios of 0.36-0.51 (6 with no other defect); every flagged chunk of a cusped guess
#: had a ratio >= 0.67 (docs/DECISIONS.md).
NON_SMOOTH_MIN_M = 0.10
KINK_RATIO = 0.6
KINK_MIN_STEP_M = 0.02
DENSE_STEP_M = 0.015  # no robot point moves more than this between exact collision checks

DEFECTS = ("goal", "collision", "self_collision", "clearance", "non_smooth", "curvature", "slip", "joint_limit")


@dataclass(frozen=True)
class LabelParams:
    """Every number the label rule uses (the module constants above are its defaults). A
    dataset's manifest stores them (``labels.parameters``), so anyone can relabel its rows
    with the same rule (``benchmarks/relabel_dataset.py``). ``kappa_max_per_m`` has no
    default: it is the robot file's (``for_robot``), never a copy."""

    kappa_max_per_m: float  # the robot file's kappa_max
    pos_tol_m: float = POS_TOL_M
    rot_tol_rad: float = ROT_TOL_RAD
    clearance_defect_m: float = CLEARANCE_DEFECT_M
    slip_tol: float = SLIP_TOL
    kappa_tol_per_m: float = KAPPA_TOL
    min_segment_m: float = MIN_SEGMENT_M
    joint_tol_rad: float = JOINT_TOL_RAD
    non_smooth_min_m: float = NON_SMOOTH_MIN_M
    kink_ratio: float = KINK_RATIO
    kink_min_step_m: float = KINK_MIN_STEP_M
    dense_step_m: float = DENSE_STEP_M

    @classmethod
    def for_robot(cls, robot: RobotModel) -> "LabelParams":
        return cls(kappa_max_per_m=float(robot.kappa_max))

    def as_dict(self) -> dict:
        return asdict(self)


#: how each parameter enters the rule, for the manifest (a reader needs no code to apply it)
LABEL_RULE = {
    "goal": "ee_pos_error_m >= pos_tol_m or ee_rot_error_rad >= rot_tol_rad (tool frame at the last waypoint)",
    "collision": "python-fcl collision of the robot hulls (labels.robot_hulls) with the scene's convex pieces anywhere "
                 "along the chunk, interpolated so no robot point moves more than dense_step_m between checks "
                 "(base on unicycle arcs between waypoints, arm joints linear)",
    "self_collision": "python-fcl collision of a self-collision pair of the robot file at a waypoint",
    "clearance": "collision-free and the exact minimum robot-scene distance along the chunk < clearance_defect_m",
    "non_smooth": "some collision sphere has a second difference |p_{i+2} - 2 p_{i+1} + p_i| >= non_smooth_min_m and "
                  ">= kink_ratio x max(its two steps |p_{i+1} - p_i|, |p_{i+2} - p_{i+1}|, kink_min_step_m)",
    "curvature": "on waypoint segments moving >= min_segment_m, |dtheta| / |dxy| > kappa_max_per_m + kappa_tol_per_m; "
                 "a heading change > kappa_max_per_m x min_segment_m on a segment that does not move is an in-place turn "
                 "(infinite curvature)",
    "slip": "on waypoint segments moving >= min_segment_m, the lateral-slip ratio of eq. slip_reward "
            "(dx sin(theta_mid) - dy cos(theta_mid))^2 / |dxy|^2 > slip_tol",
    "joint_limit": "an arm joint beyond the robot file's position limits by more than joint_tol_rad at a waypoint",
    "success": "no goal, collision, self_collision, curvature, slip or joint_limit defect (Appendix B)",
    "quality": "high = the optimizer converged and no defect; suboptimal rows (relaxed plans) have at least one defect",
    "geometry": "robot: one convex hull per body (labels.robot_hulls, body frame; the base deck box and the riser are one "
                "hull, so clearances near the base are up to a few cm below the exact gap); scene: the convex pieces "
                "of the scene (procedural scenes are regenerated from scenes.parquet's seed)",
}


@dataclass
class TrajectoryMetrics:
    success: bool
    ee_pos_error_m: float
    ee_rot_error_rad: float
    in_collision: bool  # scene collision anywhere along the densely interpolated motion
    self_collision: bool
    min_clearance_m: float  # exact (fcl) minimum robot-scene distance along the motion; 0 in collision
    joint_limit_violated: bool  # an arm joint beyond its limit by more than joint_tol_rad (the joint_limit defect)
    joint_limit_violation_rad: float  # largest excursion beyond a limit (rad; 0 within limits, no tolerance)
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
        self.robot, self.world = robot, world
        self.rcm = robot.collision_model  # one set of fcl hulls per robot object


def robot_hulls(checker_or_robot) -> dict:
    """The labeller's robot geometry for the manifest: per body of ``robot.bodies``, the
    convex hull's vertices in the body frame (m) and faces, as python-fcl gets them."""
    rcm = checker_or_robot.rcm if isinstance(checker_or_robot, Checker) else Checker(checker_or_robot, None).rcm
    return {"frame": "body frame of each robot body (planner.robot.kinematics.body_transforms)", "unit": "m",
            "bodies": [{"body": b, "vertices": np.round(h.vertices, 9).tolist(), "faces": h.faces.tolist()}
                       for b, h in zip(rcm.robot.bodies, rcm.hulls)]}  # a list: JSON objects lose their order


def labels_manifest_entry(robot: RobotModel) -> dict:
    """``manifest.labels``: the label rule, its parameters and the robot geometry it checks."""
    return {"parameters": LabelParams.for_robot(robot).as_dict(), "rule": dict(LABEL_RULE), "robot_hulls": robot_hulls(robot)}


def rotation_error(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle (rad) between two rotations."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def path_lengths(q: np.ndarray) -> tuple[float, float]:
    """(L_base, L_arm) of eqs. base_path_metric and arm_path_metric."""
    d = np.diff(q, axis=0)
    return float(np.linalg.norm(d[:, :2], axis=1).sum()), float(np.abs(d[:, 3:]).sum())


def smoothness(robot: RobotModel, q: np.ndarray, params: LabelParams | None = None) -> tuple[float, float]:
    """(mean per-step squared sphere second difference (m^2; the positive smooth term),
    kink ratio): ``q`` [H >= 3, 9]."""
    P = K.sphere_centers(robot, q)  # [H, S, 3]
    dd2 = C.sphere_second_differences(P)
    return float(dd2.mean()), kink_ratio(P, dd2, params)


def kink_ratio(P: np.ndarray, dd2: np.ndarray | None = None, params: LabelParams | None = None) -> float:
    """Largest ``|second difference| / step`` over the sphere paths ``P`` [H, S, 3] where
    the second difference is at least NON_SMOOTH_MIN_M (0 when none is): ``KINK_RATIO``.
    ``dd2``: ``sphere_second_differences(P)`` when the caller has it already."""
    min_step, min_dd = (params.kink_min_step_m, params.non_smooth_min_m) if params else (KINK_MIN_STEP_M, NON_SMOOTH_MIN_M)
    dd = np.sqrt(C.sphere_second_differences(P) if dd2 is None else dd2)  # [H-2, S]
    step = np.linalg.norm(np.diff(P, axis=0), axis=-1)  # [H-1, S]
    ratio = dd / np.maximum(np.maximum(step[1:], step[:-1]), min_step)
    big = dd >= min_dd
    return float(ratio[big].max()) if big.any() else 0.0


def base_violations(robot: RobotModel, q: np.ndarray, min_segment_m: float = MIN_SEGMENT_M) -> tuple[float, float]:
    """(max curvature, max slip ratio) over segments that move at least MIN_SEGMENT_M."""
    dx, dy, mid, dth = C.base_deltas(q[:, 0], q[:, 1], q[:, 2])
    ds = np.hypot(dx, dy)
    moving = ds >= min_segment_m
    kappa = C.curvature(dx, dy, dth)
    # a heading change while standing still is an in-place turn: infinite curvature
    still_turning = (~moving) & (np.abs(dth) > robot.kappa_max * min_segment_m + 1e-9)
    kmax = float(kappa[moving].max()) if moving.any() else 0.0
    if still_turning.any():
        kmax = math.inf
    slip = C.slip_terms(dx, dy, mid)
    smax = float(slip[moving].max()) if moving.any() else 0.0
    return kmax, smax


def path_collides(checker: Checker, q: np.ndarray, params: LabelParams | None = None) -> bool:
    """Whether the robot sweeping ``q`` [H, 9] (world frame) hits the scene, at the dense step of
    the success rule; stops at the first contact (no distance). The evaluation applies it to the
    planned chunk, to tell a plan that collides from an execution that does."""
    lp = params or LabelParams.for_robot(checker.robot)
    q = np.asarray(q, dtype=float).reshape(-1, 9).copy()
    q[:, 2] = np.unwrap(q[:, 2])
    return not checker.world.check_motion(checker.rcm, q, max_step=lp.dense_step_m, compute_distance=False).collision_free


def sideways_m(q: np.ndarray) -> float:
    """Total sideways motion of the base along ``q`` [H, 9] (m): the sum over segments of the
    displacement across the mid-segment heading, the numerator of eq. slip_reward. A
    differential-drive base cannot do it; a tracker turns it into swerves (expert chunks: ~2 mm)."""
    dx, dy, mid, _ = C.base_deltas(q[:, 0], q[:, 1], q[:, 2])
    return float(np.abs(dx * np.sin(mid) - dy * np.cos(mid)).sum())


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


def joint_limit_violation_rad(robot: RobotModel, q: np.ndarray) -> float:
    """Largest arm-joint excursion beyond its limit along ``q`` [T, 9] (rad; 0 within limits),
    from the one definition V(q) of eq. joint_penalty (V is the squared excursion)."""
    return float(np.sqrt(np.max(C.joint_violation(q[:, 3:], robot.arm_lower, robot.arm_upper))))


def evaluate_trajectory(robot: RobotModel, world, q_traj: np.ndarray, target_goal_points: np.ndarray, target_T: np.ndarray,
                        checker: Checker | None = None, params: LabelParams | None = None) -> TrajectoryMetrics:  # fmt: skip
    """Metrics and success of a trajectory ``[H, 9]`` (world frame) for a target pose.
    ``params``: the rule's numbers (default: this module's, with the robot's kappa_max)."""
    lp = params or LabelParams.for_robot(robot)
    q = robot.check_q(q_traj, name="q_traj").reshape(-1, 9).copy()
    q[:, 2] = np.unwrap(q[:, 2])
    checker = checker or Checker(robot, world)
    T_end = K.tool_pose(robot, q[-1])
    pos_err = float(np.linalg.norm(T_end[:3, 3] - target_T[:3, 3]))
    rot_err = rotation_error(T_end[:3, :3], target_T[:3, :3])
    motion = world.check_motion(checker.rcm, q, max_step=lp.dense_step_m, compute_distance=True)
    selfc = self_collision(checker, q)
    jl = bool(np.any(q[:, 3:] < robot.arm_lower - lp.joint_tol_rad) or np.any(q[:, 3:] > robot.arm_upper + lp.joint_tol_rad))
    jl_rad = joint_limit_violation_rad(robot, q)
    lb, la = path_lengths(q)
    sm_mean, kink = smoothness(robot, q, lp) if len(q) >= 3 else (0.0, 0.0)
    kmax, smax = base_violations(robot, q, lp.min_segment_m)
    defects = []
    if pos_err >= lp.pos_tol_m or rot_err >= lp.rot_tol_rad:
        defects.append("goal")
    if not motion.collision_free:
        defects.append("collision")
    if selfc:
        defects.append("self_collision")
    if motion.collision_free and motion.min_distance < lp.clearance_defect_m:
        defects.append("clearance")
    if kink >= lp.kink_ratio:
        defects.append("non_smooth")
    if kmax > lp.kappa_max_per_m + lp.kappa_tol_per_m:
        defects.append("curvature")
    if smax > lp.slip_tol:
        defects.append("slip")
    if jl:
        defects.append("joint_limit")
    dynamic_ok = not ({"curvature", "slip", "joint_limit"} & set(defects))
    success = pos_err < lp.pos_tol_m and rot_err < lp.rot_tol_rad and motion.collision_free and not selfc and dynamic_ok
    return TrajectoryMetrics(success, pos_err, rot_err, not motion.collision_free, selfc, float(motion.min_distance), jl,
                             jl_rad, lb, la, sm_mean, kmax, smax, defects)  # fmt: skip


@dataclass
class Label:
    quality: str  # "high" or "suboptimal"
    defects: list[str]
    metrics: TrajectoryMetrics
    converged: bool


def label(robot: RobotModel, world, q_traj: np.ndarray, task, converged: bool, checker: Checker | None = None,
          params: LabelParams | None = None) -> Label:  # fmt: skip
    """High quality = the optimizer converged and the trajectory has no defect (Appendix B).

    A plan that did not converge but has no defect is labelled "suboptimal" here (by its
    solver status); the generator keeps such plans out of the dataset, so every stored
    suboptimal row shows at least one defect (``datagen.generate.worker``)."""
    m = evaluate_trajectory(robot, world, q_traj, task.target_goal_points, task.target_T, checker, params)
    high = converged and m.success and not m.defects
    return Label("high" if high else "suboptimal", list(m.defects), m, bool(converged))
