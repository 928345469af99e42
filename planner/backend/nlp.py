"""The back end: one whole-body trajectory NLP per robot, solved by IPOPT (REMANI-style).

Decision variables are the whole-body knots 1..K-1 (base x, y, heading unwrapped, and the
arm joints). Every base segment is constrained to be a unicycle arc: its chord lies along the
mean heading (zero lateral slip, an equality), so its signed arc length is
``s_i = forward_i / sinc(dtheta_i / 2)`` and its curvature ``|dtheta_i| / |s_i|``. (An
earlier version optimized the arcs themselves, s_i and dtheta_i: slip-free by construction,
but every knot then depended on all earlier arcs, which conditioned L-BFGS badly: 408
median iterations and 70 % converged on the benchmark tasks, against 232 and 92 % here.)
``q_0`` is the start, a parameter, so the first waypoint equals the current configuration
exactly. Parameters carry the task
(start, target goal-sphere positions, duration, front-end guess, weight scales); the scene
enters through the ESDF function that ``problem.ESDFProblem`` binds to a grid before each
solve (compiled C by default, see ``native.py``). So the symbolic graph, its generated code
and the IPOPT instances are built once per robot and configuration and reused for every
scene and task.

Terms (each from ``planner.costs``, the definitions the rewards use):
- goal: ``d_goal^2`` of the gripper goal spheres at the last knot (cost),
  ``d_goal <= goal_tolerance`` and, centroids aligned, the points' RMS error below what a turn
  of ``goal_rotation_tolerance_deg`` causes (constraints: ``goal_rotation_rms_m``);
- obstacles: Phi(ESDF(p) - r) summed over the spheres, averaged over the knots and midpoints;
- approach: the goal points of the knot(s) before the last turned as the target is
  (``approach_turn``) and (off by default) on its pre-grasp line (``approach_offset``);
- self-collision: arm spheres against the base box (exact box distance) and arm-arm sphere
  pairs of links two or more apart;
- smoothness: squared second differences of sphere positions and of the configuration;
- nonholonomic base: unicycle arcs (lateral offset of each chord = 0, so the Appendix A
  slip term vanishes) with ``dtheta^2 <= kappa_max^2 s^2``, and the Appendix A softplus
  curvature penalty on the knots as a cost;
- limits: joint position bounds; per-step linear, angular and joint velocity limits.

Relaxed solves (``Softening``, drawn by ``planner.expert.draw_relaxation``) scale cost
weights through parameters and change bounds per solve: the turning-radius rows, the drive
direction, the base knots (held on the guess) and the arm bounds (widened, with eq.
joint_penalty's V(q) as a cost, weight 0 in every converged solve).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner import budget
from planner import costs as C
from planner.config import PlannerConfig
from planner.errors import PlannerUserError
from planner.robot import kinematics as K
from planner.robot.model import RobotModel
from rlmm_core.geometry import arc_controls, arc_poses

from .gauss_newton import blocks_source, gauss_newton_hessian
from .problem import ESDFProblem
from .self_collision import SelfCollisionTerms


#: compiler options of this library, after native.CFLAGS: GCC's tree full redundancy
#: elimination spent 47 of the 86 CPU-s that compiling the Gauss-Newton Hessian's source took
#: (-ftime-report; 127 -> 43 s wall without it, beside another compile), and finds next to
#: nothing in CasADi's code, whose common subexpressions are already shared: the same plans,
#: the same solve times (BENCHMARKS.md, issue 18, twelfth session). The IK's library keeps
#: it: its Newton iterations were 15 % slower without it, for 8 % less compile time
TRAJ_CFLAGS = ("-fno-tree-fre",)

#: the no-slip equality is on the lateral offset of each segment's chord in units of this
#: (a normalized violation of 1e-3 is 10 micrometres)
LATERAL_SCALE_M = 0.01

#: base arc length (m) below which a segment counts as "the base stands" in the arm-per-arc cost
SYNC_ARC_M = 0.05

#: IPOPT options every trajectory solve shares (termination options are per mode)
_BASE_OPTS = {
    "ipopt.sb": "yes",
    "print_time": False,
    # L-BFGS unless the problem brings its Gauss-Newton Hessian (gauss_newton.py; compiled
    # back end): CasADi generates ~90 MB of C for this problem's exact Lagrangian Hessian
    "ipopt.hessian_approximation": "limited-memory",
    "ipopt.limited_memory_max_history": 10,
    # "Acceptable" = feasible to 0.1 % of every (normalized) limit while the cost has
    # stopped moving for acceptable_iter iterations. The dual-infeasibility part of
    # IPOPT's error is switched off for it: the ESDF's trilinear gradient is only
    # piecewise smooth, so it never settles below ~1 (REMANI's L-BFGS likewise stops
    # on relative cost change).
    "ipopt.acceptable_compl_inf_tol": 1e-3,
    "ipopt.acceptable_constr_viol_tol": 1e-3,
    "ipopt.acceptable_dual_inf_tol": 1e10,
    "ipopt.mu_strategy": "adaptive",
    "ipopt.warm_start_init_point": "no",
    "error_on_fail": False,
}


def goal_rotation_rms_m(goal_points_local: np.ndarray, angle_rad: float) -> float:
    """The least RMS displacement of the goal points, centroids aligned, that a tool rotation by
    ``angle_rad`` causes (m); a centred RMS below it bounds the rotation below ``angle_rad``.

    For a rotation by phi about a unit axis n the centred points move by an RMS of
    sqrt(2 (1 - cos phi) (tr M - n^T M n)), M their centred second moment; the least is about
    M's principal axis, the direction along which the points spread. Why a row of its own: the
    RMS bound of ``goal_tolerance_m`` (1 cm) admits a 23.6 deg turn of the Z1's tool, over
    Appendix B's 20 deg (BENCHMARKS.md, issue 18, thirteenth session)."""
    g = np.asarray(goal_points_local, dtype=np.float64)
    c = g - g.mean(axis=0)
    M = c.T @ c / len(c)
    k = float(np.trace(M) - np.linalg.eigvalsh(M)[-1])
    if k <= 1e-12:
        raise PlannerUserError("the robot file's [goal_points] lie on one line, so they cannot bound the tool's "
                               "rotation (planner.goal_rotation_tolerance_deg); give three or more points off one line")
    return math.sqrt(2.0 * (1.0 - math.cos(angle_rad)) * k)


def approach_axis_weights(goal_points_local: np.ndarray) -> np.ndarray:
    """Weights ``c`` [G] with ``points @ c`` = the tool's x axis (its approach, ``planner.tasks``)
    for any rigid placement ``points`` [3, G] of the goal points: ``sum c = 0`` removes the
    translation and ``local^T c = e_x`` picks the axis (least-norm solution)."""
    g = np.asarray(goal_points_local, dtype=np.float64)
    A = np.vstack([g.T, np.ones(len(g))])
    b = np.array([1.0, 0.0, 0.0, 0.0])
    c = np.linalg.lstsq(A, b, rcond=None)[0]
    if np.abs(A @ c - b).max() > 1e-9:
        raise PlannerUserError("the robot file's [goal_points] do not spread along the tool's x axis, so they cannot "
                               "give the approach direction (planner.weights.approach_offset); set that weight to 0")
    return c


def approach_turn(points, goal):
    """The tool's turn away from the target's orientation at the goal points ``points`` [3, G]
    of a knot before the last: the mean squared spread of their offsets from ``goal`` [3, G]
    about the common offset (m^2; 0 for any translation of the target). Why: a tool that
    arrives already turned to the target's orientation does not swing across the target's
    edges (a shelf lip) on the last segment (CasADi SX or DM)."""
    G = goal.shape[1]
    D = points - goal
    return ca.sumsqr(D - ca.repmat(ca.sum2(D) / G, 1, G)) / G


def approach_offset(points, goal, axis_weights):
    """How far the common offset of ``points`` from ``goal`` (both [3, G]) is from the
    target's *pre-grasp line*, the target moved back along its approach axis (m^2): the
    offset's part across the axis, and any part of it ahead of the target. With
    ``approach_turn`` it is zero exactly on a pre-grasp of the target."""
    G = goal.shape[1]
    m = ca.sum2(points - goal) / G
    a = ca.mtimes(goal, ca.DM(axis_weights))
    lam = ca.dot(a, m)
    return ca.sumsqr(m - lam * a) + ca.fmax(lam, 0) ** 2


def curvature_changes(arc, dtheta):
    """Change of signed curvature between consecutive segments ``[K-2]`` from per-segment
    signed arc lengths and heading changes ``[K-1]`` (numpy arrays or CasADi row vectors).

    A jump at a knot (an S-bend taken as +kappa then -kappa, a sharp first turn that
    straightens at once) swings the velocity of the base's corner spheres, which lie near
    the turn's centre, within one chunk step: the ``non_smooth`` defect of otherwise clean
    cusp-free plans. The curvature ``dtheta s / (s^2 + SYNC_ARC_M^2)`` is ``dtheta / s`` on
    moving segments and goes to 0 on a standing base instead of dividing by zero."""
    kap = dtheta * arc / (arc**2 + SYNC_ARC_M**2)
    return kap[1:] - kap[:-1]


def wall_time_cap(max_cpu_time: float) -> float:
    """IPOPT's wall-time cap for a solve whose CPU-time cap is ``max_cpu_time``: the same,
    or the open task budget's full length where that is longer (``planner/budget.py``).

    Both caps are safety nets (the iteration cap decides a solve). A fixed wall cap fired
    again on every retry the generator opened with a larger budget, so on a loaded machine
    a relaxed candidate ended as ``timeout`` after all of them and rows depended on load;
    CPU time barely grows under load, wall time does. The budget lengths are few (1x, 2x,
    4x), so the cached IPOPT instances stay few."""
    b = budget.total()
    return float(max_cpu_time) if b is None else max(float(max_cpu_time), float(b))


@dataclass(frozen=True)
class Softening:
    """How a relaxed solve softens the problem (``planner.config.RelaxedMode`` draws one per
    task). The defaults change nothing: a converged solve is this with every field at rest.

    - ``obstacle_scale`` / ``smooth_scale`` / ``curvature_scale``: multipliers of the
      obstacle + self-collision, smoothness, and curvature + arm-per-arc (+ curvature-change)
      cost weights;
    - ``curvature_change_scale``: a further multiplier of the curvature-change cost (relaxed
      solves take ``RelaxedMode.curvature_change_scale``);
    - ``approach_scale``: a multiplier of the approach costs (relaxed solves take
      ``RelaxedMode.approach_scale``);
    - ``joint_slack_rad`` > 0: the arm's position bounds are widened by this and the
      excursion is priced by ``joint_penalty`` times the mean V(q) of eq. joint_penalty
      (hard bounds become a penalty);
    - ``free_curvature``: the turning-radius constraint is dropped (only its cost remains);
    - ``free_drive``: segments may change the guess's drive direction (cusps allowed);
    - ``hold_base``: the base knots stay on the guess's (only the arm is optimized).
    """

    obstacle_scale: float = 1.0
    smooth_scale: float = 1.0
    curvature_scale: float = 1.0
    curvature_change_scale: float = 1.0
    approach_scale: float = 1.0
    joint_slack_rad: float = 0.0
    joint_penalty: float = 0.0
    free_curvature: bool = False
    free_drive: bool = False
    hold_base: bool = False


@dataclass
class SolveResult:
    q: np.ndarray  # [K, 9] knots, q[0] == start
    status: str  # IPOPT return status
    success: bool  # IPOPT reported convergence (Solve_Succeeded / Solved_To_Acceptable_Level)
    iterations: int
    solve_time_s: float
    cost: float
    constraint_violation: float  # max violation of g bounds and variable bounds
    mode: str  # "converged" or "relaxed"


class TrajectoryNLP:
    """Symbolic problem + cached IPOPT instances for one robot and one PlannerConfig."""

    def __init__(self, robot: RobotModel, cfg: PlannerConfig) -> None:
        self.robot, self.cfg = robot, cfg
        Kn = cfg.knots
        self.n_conf = Kn + (Kn - 1 if cfg.midpoint_checks else 0)
        n_pts = robot.spheres.count * self.n_conf
        self.esdf_name = f"esdf_{n_pts}"
        self.blocks_name = f"gn_blocks_k{Kn}_c{self.n_conf}"
        externals = {self.blocks_name: blocks_source(self.blocks_name, robot.spheres.count, self.n_conf, Kn)} if cfg.hessian == "gauss-newton" else {}
        self._bounds()
        self.problem = ESDFProblem(f"traj_k{Kn}", self._make_problem, {self.esdf_name: n_pts}, _BASE_OPTS, cfg.backend,
                                   externals=externals, cflags=TRAJ_CFLAGS)  # fmt: skip

    @property
    def backend(self) -> str:
        return self.problem.backend

    # ------------------------------------------------------------------ symbolic problem
    def _bounds(self) -> None:
        robot, n1 = self.robot, self.cfg.knots - 1
        self.lbg = np.concatenate([np.zeros(n1), np.full(n1, -np.inf), np.full(n1, -1.0), np.full(n1, -1.0), np.full(6 * n1, -1.0), [0.0, 0.0]])
        self.ubg = np.concatenate([np.zeros(n1), np.full(n1, 1e-8), np.full(n1, 1.0), np.full(n1, 1.0), np.full(6 * n1, 1.0), [1.0, 1.0]])
        self.lbx = np.concatenate([np.full(3 * n1, -1e19), np.tile(robot.arm_lower, n1)])
        self.ubx = np.concatenate([np.full(3 * n1, 1e19), np.tile(robot.arm_upper, n1)])
        self._curv_rows = slice(n1, 2 * n1)  # the turning-radius rows (<= 0) in g
        self._speed_rows = slice(2 * n1, 3 * n1)  # the normalized arc lengths s_i / (v dt) in g

    def _make_problem(self, esdf_fns: dict) -> dict:
        """The MX problem. Per-configuration pieces (FK, self-collision) are small SX functions
        *mapped* over the knots, so the graph (and the generated C) stays compact."""
        robot, cfg = self.robot, self.cfg
        Kn, S, G = cfg.knots, robot.spheres.count, len(robot.goal_points_local)
        n_conf, w = self.n_conf, cfg.weights
        fk = K.casadi_fk_function(robot)

        # ---- SX: decision variables and parameters -> knots
        B = ca.SX.sym("B", 3, Kn - 1)  # base knots 1..K-1: x, y, theta (unwrapped)
        A = ca.SX.sym("A", 6, Kn - 1)  # arm joints at knots 1..K-1
        q0 = ca.SX.sym("q0", 9)
        goal = ca.SX.sym("goal", 3, G)
        dt = ca.SX.sym("dt")
        guess = ca.SX.sym("guess", 9, Kn - 1)
        # relaxed mode (planner.config.RelaxedMode) softens the problem through these; a
        # converged solve passes 0 for the joint penalty (its arm bounds are hard) and 1 else
        w_joint = ca.SX.sym("w_joint")  # weight on the mean V(q) of the arm knots (soft joint bounds)
        scale_curv = ca.SX.sym("scale_curv")  # multiplies the curvature and arm-per-arc costs
        scale_dkap = ca.SX.sym("scale_dkap")  # multiplies the curvature-change cost on top
        scale_app = ca.SX.sym("scale_app")  # multiplies the approach costs
        scale_obst = ca.SX.sym("scale_obst")  # multiplies the obstacle and self-collision costs
        scale_smooth = ca.SX.sym("scale_smooth")  # multiplies the smoothness costs
        X = ca.vertcat(B, A)  # 9 x (K-1)
        Q = ca.horzcat(q0, X)  # 9 x K
        # each segment must be a unicycle arc: its chord along the mean heading (no lateral
        # slip); then its signed arc length is s = forward / sinc(dtheta / 2)
        dxs, dys, dths = Q[0, 1:] - Q[0, :-1], Q[1, 1:] - Q[1, :-1], Q[2, 1:] - Q[2, :-1]
        thm = 0.5 * (Q[2, 1:] + Q[2, :-1])
        lat = dxs * ca.sin(thm) - dys * ca.cos(thm)
        fwd = dxs * ca.cos(thm) + dys * ca.sin(thm)
        half = dths / 2
        sinc = ca.if_else(ca.fabs(half) < 1e-6, 1 - half * half / 6, ca.sin(half) / half)
        U = ca.vertcat(fwd / sinc, dths)  # per segment: signed arc length (m), heading change (rad)
        Qall = ca.horzcat(Q, 0.5 * (Q[:, :-1] + Q[:, 1:])) if cfg.midpoint_checks else Q

        xs = ca.vertcat(ca.reshape(B, -1, 1), ca.reshape(A, -1, 1))
        p = ca.vertcat(q0, ca.reshape(goal, -1, 1), dt, ca.reshape(guess, -1, 1), w_joint, scale_curv, scale_dkap, scale_app, scale_obst,
                       scale_smooth)  # fmt: skip
        self.knots_fn = ca.Function("knots", [xs, p], [Q], ["x", "p"], ["Q"])
        conf_fn = ca.Function("configs", [xs, p], [Qall])

        # base and joint terms, and the constraints, straight on the knots
        ddQ = Q[:, 2:] - 2 * Q[:, 1:-1] + Q[:, :-2]
        J_sj = ca.sumsqr(ddQ) / ((Kn - 2) * 9)
        dx, dy, _, dth = C.base_deltas(Q[0, :], Q[1, :], Q[2, :])  # the curvature term of Appendix A
        J_curv = ca.sum2(C.curvature_penalty(C.curvature(dx, dy, dth), robot.kappa_max)) / (Kn - 1)
        J_reg = ca.sumsqr(X - guess) / ((Kn - 1) * 9)
        J_len = ca.sumsqr(U[0, :]) / (Kn - 1)  # mild preference for short base motion
        # equal arc length per segment: chunks are resampled uniformly in base arc length
        # (Appendix C), so an arm that moves while the base stands would jump in the chunk
        J_unif = ca.sumsqr(U[0, :] - ca.sum2(U[0, :]) / (Kn - 1)) / (Kn - 1)
        # arm joint travel: with a Newton-type Hessian the optimizer otherwise folds the arm in
        # and out along the base's turns (it lowers the spheres' accelerations) and doubles
        # the arm's path length
        dA = Q[3:, 1:] - Q[3:, :-1]  # arm joint steps per segment
        J_arm = ca.sumsqr(dA) / ((Kn - 1) * 6)
        # arm motion per base arc length: the stored chunk is resampled uniformly in base arc
        # length (Appendix C), so an arm step on a segment where the base barely moves lands
        # in a single chunk step (labelled non_smooth)
        J_sync = ca.sum2(ca.sum1(dA**2) / (U[0, :] ** 2 + SYNC_ARC_M**2)) / (Kn - 1)
        # change of signed curvature from one segment to the next (curvature_changes)
        J_dkap = ca.sumsqr(curvature_changes(U[0, :], U[1, :])) / max(Kn - 2, 1)
        # eq. joint_penalty's V(q) on the arm knots: 0 within the limits, so it only acts where
        # a relaxed solve has its arm bounds widened (joint_slack_rad)
        lo, hi = ca.repmat(ca.DM(robot.arm_lower), 1, Kn - 1), ca.repmat(ca.DM(robot.arm_upper), 1, Kn - 1)
        J_joint = ca.sum1(ca.sum2(C.joint_violation(A, lo, hi))) / ((Kn - 1) * 6)
        J_app = 0.0
        if w.approach_turn > 0 or w.approach_offset > 0:  # the knots before the last: approach_turn, approach_offset
            cw = approach_axis_weights(robot.goal_points_local) if w.approach_offset > 0 else None
            for j in range(2, 2 + cfg.approach_knots):
                _, g_pre, _, _ = fk(Q[:, -j])
                J_app = J_app + w.approach_turn / cfg.approach_knots * approach_turn(g_pre, goal)
                if cw is not None:
                    J_app = J_app + w.approach_offset / cfg.approach_knots * approach_offset(g_pre, goal, cw)
        J_q = (scale_curv * (w.arm_per_arc * J_sync + w.curvature * J_curv + w.curvature_change * scale_dkap * J_dkap) + scale_smooth * w.smooth_joint * J_sj + w.regularize * J_reg
               + w.path_length * J_len + w.uniform_speed * J_unif + w.arm_motion * J_arm + w_joint * J_joint + scale_app * J_app)  # fmt: skip
        q_terms = ca.Function("q_terms", [xs, p], [J_q])
        # every constraint is normalized so a violation of 1e-3 means 0.1 % of its limit
        v, om, oma = robot.max_linear_velocity, robot.max_angular_velocity, float(robot.velocity_limit[3])
        # <= 0: |dtheta| <= kappa_max |s| (s = chord / sinc), without a square root
        curv_g = (dths * sinc) ** 2 - (robot.kappa_max**2) * (dxs**2 + dys**2)
        dq = dA / (dt * oma)
        _, g_last, _, _ = fk(Q[:, -1])
        d_goal2 = ca.sumsqr(g_last - goal) / G  # goal: d_goal^2 at the last knot (Appendix A)
        # the tool's turn: the goal points' mean squared error with their centroids aligned (the
        # approach cost's approach_turn, here at the last knot), against the RMS that a turn by
        # goal_rotation_tolerance_deg leaves at the least (goal_rotation_rms_m)
        rot_rms = goal_rotation_rms_m(robot.goal_points_local, math.radians(cfg.goal_rotation_tolerance_deg))
        g = ca.vertcat((lat / LATERAL_SCALE_M).T, curv_g.T, (U[0, :] / (dt * v)).T, (U[1, :] / (dt * om)).T, ca.reshape(dq, -1, 1),
                       d_goal2 / cfg.goal_tolerance_m**2, approach_turn(g_last, goal) / rot_rms**2)  # fmt: skip
        g_fn = ca.Function("g", [xs, p], [g, d_goal2])

        # ---- per-configuration SX pieces, mapped
        q1 = ca.SX.sym("q", 9)
        sph1, _, _, _ = fk(q1)
        sph_fn = ca.Function("sph", [q1], [sph1])
        self_terms = SelfCollisionTerms(robot, cfg)
        Sk = ca.SX.sym("Sk", 3, S)
        self_fn = ca.Function("self", [Sk, q1], [ca.sum1(self_terms(Sk, q1))])
        d1 = ca.SX.sym("d", 1, S)  # the collision penalty Phi summed over one configuration's spheres
        obst_fn = ca.Function("obst", [d1], [ca.sum2(C.collision_penalty(d1 - ca.DM(robot.spheres.radius).T))])
        a, b, c = (ca.SX.sym(n, 3, S) for n in "abc")  # one step of Appendix A eq. smooth_reward
        smooth_fn = ca.Function("smooth", [a, b, c], [C.sphere_second_difference_sum([a, b, c])])

        # ---- MX composition: knots -> mapped FK -> ESDF -> penalties
        xm, pm = ca.MX.sym("x", xs.shape[0]), ca.MX.sym("p", p.shape[0])
        Qm = conf_fn(xm, pm)
        P_all = sph_fn.map(n_conf, "serial")(Qm)  # 3 x (S n_conf); knots first, then midpoints
        P_knots = P_all[:, : S * Kn]
        J_self = ca.sum2(self_fn.map(Kn - 1, "serial")(P_knots[:, S:], Qm[:, 1:Kn])) / ((Kn - 1) * self_terms.count)
        J_obst = ca.sum2(obst_fn.map(n_conf, "serial")(esdf_fns[self.esdf_name](P_all))) / n_conf
        J_ss = ca.sum2(smooth_fn.map(Kn - 2, "serial")(P_knots[:, : -2 * S], P_knots[:, S:-S], P_knots[:, 2 * S :])) / ((Kn - 2) * S)
        gm, d_goal2_m = g_fn(xm, pm)
        s_obst, s_smooth = pm[-2], pm[-1]
        J = (
            w.goal * d_goal2_m
            + q_terms(xm, pm)
            + s_obst * (w.collision * J_obst + w.self_collision * J_self)
            + s_smooth * w.smooth_sphere * J_ss
        )
        out = {"x": xm, "p": pm, "f": J, "g": gm}
        if cfg.hessian == "gauss-newton" and self.blocks_name in esdf_fns:  # compiled back end only
            out["hess_lag"] = gauss_newton_hessian(
                robot=robot, cfg=cfg, n_conf=n_conf, xs=xs, p=p, f_knots=w.goal * d_goal2 + J_q, g=g, xm=xm, pm=pm, Qm=Qm,
                P_all=P_all, esdf=esdf_fns[self.esdf_name], blocks=esdf_fns[self.blocks_name], sph_fn=sph_fn, scale_obst=s_obst,
                scale_smooth=s_smooth)  # fmt: skip
        return out

    # ------------------------------------------------------------------ solving
    def _solver(self, max_iter: int, tol: float, acceptable_tol: float, acceptable_iter: int, max_cpu_time: float,
                obj_change_tol: float, hessian: str | None = None):  # fmt: skip
        # "limited-memory" forces L-BFGS; otherwise the problem's own (Gauss-Newton if it has one)
        extra = {"ipopt.hessian_approximation": "limited-memory"} if hessian == "limited-memory" else {}
        return self.problem.solver({
            **extra,
            "ipopt.print_level": int(self.cfg.ipopt_print_level),
            "ipopt.mumps_scaling": int(self.cfg.mumps_scaling),
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": float(tol),
            "ipopt.acceptable_tol": float(acceptable_tol),
            "ipopt.acceptable_iter": int(acceptable_iter),
            "ipopt.acceptable_obj_change_tol": float(obj_change_tol),
            "ipopt.max_cpu_time": float(max_cpu_time),
            "ipopt.max_wall_time": wall_time_cap(max_cpu_time),
        })  # fmt: skip

    # the unicycle arcs between base knots (rlmm_core.geometry), under the planner's names
    base_controls = staticmethod(arc_controls)
    arc_poses = staticmethod(arc_poses)

    @staticmethod
    def drive_directions(knots: np.ndarray, min_arc_m: float = 1e-3) -> np.ndarray:
        """Per segment of base knots ``[K, 3]``: +1 forward, -1 reverse, 0 free (a segment
        that barely moves, or one next to a change of direction, where a cusp may sit)."""
        s = TrajectoryNLP.base_controls(knots)[:, 0]
        d = np.where(np.abs(s) < min_arc_m, 0, np.sign(s)).astype(int)
        free = d == 0
        free[1:] |= d[1:] != d[:-1]
        free[:-1] |= d[:-1] != d[1:]
        return np.where(free, 0, d)

    def constraint_bounds(self, guess: np.ndarray, keep_direction: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(lbg, ubg)`` for a solve from ``guess``: each segment keeps the front end's
        drive direction (its normalized arc length bounded to [0, 1] forward, [-1, 0] in
        reverse) except around the guess's own cusps. The stored chunk is resampled
        uniformly in base arc length (Appendix C), where a cusp the optimizer adds (a few
        centimetres of reverse to tighten a turn) is a kink: it made most of the chunks'
        curvature, slip and non_smooth defects."""
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        if not (self.cfg.keep_drive_direction and keep_direction):
            return lbg, ubg
        d = self.drive_directions(np.asarray(guess, float)[:, :3])
        lbg[self._speed_rows][d > 0] = 0.0
        ubg[self._speed_rows][d < 0] = 0.0
        return lbg, ubg

    def guess_to_x(self, guess: np.ndarray) -> np.ndarray:
        return np.concatenate([guess[1:, :3].reshape(-1), guess[1:, 3:].reshape(-1)])

    def param_vector(self, q0, goal_pts, duration_s: float, guess: np.ndarray, scale_obst=1.0, scale_smooth=1.0,
                     w_joint=0.0, scale_curv=1.0, scale_curv_change=1.0, scale_approach=1.0) -> np.ndarray:  # fmt: skip
        dt = duration_s / (self.cfg.knots - 1)
        return np.concatenate(
            [np.asarray(q0, float), np.asarray(goal_pts, float).T.reshape(-1, order="F"), [dt], guess[1:].T.reshape(-1, order="F"),
             [w_joint, scale_curv, scale_curv_change, scale_approach, scale_obst, scale_smooth]]
        )  # fmt: skip

    def solve(
        self,
        esdf,
        q0: np.ndarray,
        goal_pts: np.ndarray,
        guess: np.ndarray,
        duration_s: float,
        *,
        mode: str = "converged",
        max_iter: int | None = None,
        weight_scale: float = 1.0,
        soft: Softening | None = None,
    ) -> SolveResult:
        """Optimize from the front-end ``guess`` ([K, 9], guess[0] = q0) in the given ESDF.

        ``weight_scale`` scales the obstacle and smoothness weights (relaxed mode);
        ``soft`` (relaxed mode only) softens constraints into penalties (``Softening``)."""
        cfg = self.cfg
        if mode == "converged":
            o = cfg.converged
            solver = self._solver(o.max_iter, o.tol, o.acceptable_tol, o.acceptable_iter, o.max_cpu_time, o.obj_change_tol)
        elif mode == "relaxed":
            r = cfg.relaxed
            it = int(max_iter if max_iter is not None else r.max_iter_max)
            solver = self._solver(it, 1e-2, 1e-1, 1, r.max_cpu_time, cfg.converged.obj_change_tol, r.hessian)
        else:
            raise ValueError(f"mode must be 'converged' or 'relaxed', got {mode!r}")
        if soft is not None and mode != "relaxed":
            raise ValueError("softened constraints are for relaxed solves only")
        sf = soft or Softening()
        p = self.param_vector(q0, goal_pts, duration_s, guess, scale_obst=weight_scale * sf.obstacle_scale,
                              scale_smooth=weight_scale * sf.smooth_scale, w_joint=sf.joint_penalty if sf.joint_slack_rad > 0 else 0.0,
                              scale_curv=sf.curvature_scale, scale_curv_change=sf.curvature_change_scale,
                              scale_approach=sf.approach_scale)  # fmt: skip
        x0 = self.guess_to_x(guess)
        lbg, ubg = self.constraint_bounds(guess, keep_direction=not sf.free_drive)
        lbx, ubx = self.lbx, self.ubx
        if sf.joint_slack_rad > 0:  # arm bounds widened; J_joint (eq. joint_penalty's V) prices the excursion
            n_base = 3 * (self.cfg.knots - 1)
            lbx, ubx = lbx.copy(), ubx.copy()
            lbx[n_base:] -= sf.joint_slack_rad
            ubx[n_base:] += sf.joint_slack_rad
        if sf.hold_base:
            n_base = 3 * (self.cfg.knots - 1)
            lbx, ubx = lbx.copy(), ubx.copy()
            lbx[:n_base] = x0[:n_base]
            ubx[:n_base] = x0[:n_base]
        if sf.free_curvature:  # the turning-radius constraint rows: |dtheta| <= kappa_max |s| no longer enforced
            ubg = ubg.copy()
            ubg[self._curv_rows] = np.inf
        t0 = time.perf_counter()
        sol = solver(esdf, x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        elapsed = time.perf_counter() - t0
        st = solver.stats()
        x = np.asarray(sol["x"]).ravel()
        gv = np.asarray(sol["g"]).ravel()
        viol = max(
            float(np.max(np.maximum(lbg - gv, 0), initial=0)),
            float(np.max(np.maximum(gv - ubg, 0), initial=0)),
            float(np.max(np.maximum(lbx - x, 0), initial=0)),
            float(np.max(np.maximum(x - ubx, 0), initial=0)),
        )
        q = np.asarray(self.knots_fn(x, p)).T
        status = str(st.get("return_status", "unknown"))
        success = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        return SolveResult(q, status, success, int(st.get("iter_count", -1)), elapsed, float(sol["f"]), viol, mode)
