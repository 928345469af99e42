"""Whole-body IK: a collision-free configuration whose gripper goal spheres sit on the target.

One small NLP over q (9 variables), built once per robot with the same CasADi kinematics,
ESDF callback, collision penalty and self-collision terms as the trajectory NLP. Seeds put
the base on a ring around the target (facing it, on free floor, near the start first), so
the IK answers "is there a base pose from which the arm reaches the target cleanly".

On the compiled back end each seed is solved by a trust-region Newton method
(``planner.backend.newton``) over one compiled function that returns the objective, its
gradient and Hessian, the goal error and the spheres' clearance; it stops at the first
iterate that passes the acceptance test. IPOPT solved the same problem at 0.52 ms per
iteration, half of it IPOPT's own work, and ran every accepted seed to its iteration cap
(docs/DECISIONS.md, "The IK's own Newton method"). The interpreted back end, whose ESDF
has no second derivatives, keeps IPOPT with L-BFGS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner import costs as C
from planner.backend.newton import CompiledNewton
from planner.backend.problem import ESDFProblem
from planner.backend.self_collision import SelfCollisionTerms
from planner.robot import kinematics as K
from planner.robot.model import RobotModel
from planner.tasks import robot_clearance

GOAL_TOL_M = 0.005  # RMS goal-point error an IK solution must reach
#: spheres overshoot the meshes by 2-6 cm: a goal configuration may press its spheres this
#: far into the ESDF as long as the exact meshes (python-fcl) are collision-free
CLEARANCE_MIN_M = -0.03


@dataclass
class IKResult:
    q: np.ndarray | None
    reason: str  # "ok", "no_seed", "unreachable", "in_collision"
    goal_error_m: float
    clearance_m: float
    tries: int


@dataclass
class SeedResult:
    """One seed's solve: its last (or accepted) iterate and how the solver ended."""

    q: np.ndarray
    goal_error_m: float
    clearance_m: float
    ok: bool
    iterations: int
    status: str  # the Newton method's (planner.backend.newton), or "ipopt"


#: after an iterate passes the cheap tests (goal, spheres) but not the base footprint or the
#: exact check, the next such iterate is tested again only this many iterations later (or
#: at the last): the exact check costs as much as about three Newton iterations
RECHECK_EVERY = 5


class WholeBodyIK:
    def __init__(self, robot: RobotModel, cfg, ipopt: bool = False) -> None:
        """``ipopt=True``: solve with IPOPT on the compiled back end too (its exact Hessian;
        the solver before the Newton method, for comparisons)."""
        self.robot, self.cfg = robot, cfg
        lbx = np.where(np.isfinite(robot.lower), robot.lower, -1e19)
        ubx = np.where(np.isfinite(robot.upper), robot.upper, 1e19)
        self.lbx, self.ubx = lbx, ubx
        S = robot.spheres.count
        self._esdf_name = f"esdf_{S}"
        opts = {
            "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
            "ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": int(cfg.ik_max_iter),
            "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 5,
            "ipopt.max_cpu_time": 10.0, "error_on_fail": False,  # safety net: max_iter binds
        }  # fmt: skip
        # exact Hessians where the ESDF is compiled: 9 variables, ~10 Newton steps instead of
        # hundreds of L-BFGS ones
        self.problem = ESDFProblem("ik", self._make_problem, {self._esdf_name: S}, opts, cfg.backend,
                                   native_opts={"ipopt.hessian_approximation": "exact"}, ipopt=ipopt,
                                   sources=[CompiledNewton.source("ik_fgh", "ik_f", 9)])  # fmt: skip
        self._use_newton = not ipopt and self.problem.backend == "native"
        self.solver = None if self._use_newton else self.problem.solver({})
        self._newton: CompiledNewton | None = None

    #: the Newton method's settings. A seed whose objective fell by less than 0.3 % over its
    #: last 5 iterations without passing is given up (IPOPT's acceptable_iter /
    #: acceptable_obj_change_tol in kind): a quarter of the IK's time went to such seeds, for 1
    #: of 129 accepted calls (338 replayed calls). The gate is the cheap part of the acceptance test (goal error,
    #: spheres' clearance: outputs of ik_fgh); the rest (footprint, python-fcl) runs where it opens
    NEWTON = {"slow_window": 5, "slow_rtol": 3e-3, "gate": (GOAL_TOL_M, CLEARANCE_MIN_M, RECHECK_EVERY)}

    @property
    def newton(self) -> CompiledNewton | None:
        """The Newton method over the compiled functions (None: IPOPT solves). Built on first
        use, so the library compiles in the background until then."""
        if self._use_newton and self._newton is None:
            self._newton = CompiledNewton(self.problem.library(), "ik_fgh", 9, int(self.cfg.ik_max_iter), **self.NEWTON)
        return self._newton

    def _make_problem(self, esdf_fns: dict) -> dict:
        robot, cfg = self.robot, self.cfg
        S, G = robot.spheres.count, len(robot.goal_points_local)
        fk = K.casadi_fk_function(robot)
        q = ca.SX.sym("q", 9)
        goal = ca.SX.sym("goal", 3, G)
        seed = ca.SX.sym("seed", 9)
        sph, gp, _, _ = fk(q)
        self_terms = SelfCollisionTerms(robot, cfg)
        J_self = ca.sum1(self_terms(sph, q)) / max(self_terms.count, 1)
        d2 = ca.sumsqr(gp - goal) / G
        J_arm_reg = ca.sumsqr(q[3:] - seed[3:]) / 6
        J_base = ca.sumsqr(q[:2] - seed[:2])  # pull to the seed's base pose (cfg.ik_base_weight)
        p = ca.vertcat(ca.reshape(goal, -1, 1), seed)
        sph_fn = ca.Function("ik_spheres", [q, p], [sph])
        rest = ca.Function("ik_rest", [q, p], [1e4 * d2 + 50.0 * J_self + 1e-3 * J_arm_reg + (0.5e-3 + cfg.ik_base_weight) * J_base])
        d_sym = ca.SX.sym("d", 1, S)
        obst = ca.Function("ik_obst", [d_sym], [ca.sum2(C.collision_penalty(d_sym - ca.DM(robot.spheres.radius).T)) / S])
        qm, pm = ca.MX.sym("q", 9), ca.MX.sym("p", p.shape[0])
        d = esdf_fns[self._esdf_name](sph_fn(qm, pm))
        f = rest(qm, pm) + 400.0 * obst(d)

        def functions() -> dict:
            # what the Newton method evaluates: (f, grad, dense Hessian, RMS goal error, min
            # clearance) at an iterate, f alone at a trial point; the acceptance quantities
            # are C.goal_distance and robot_clearance, computed in the same pass
            H, g = ca.hessian(f, qm)
            gp_m = fk(qm)[1]
            err = C.goal_distance(gp_m, ca.reshape(pm[: 3 * G], 3, G))
            clear = ca.mmin(d - ca.DM(robot.spheres.radius).T)
            return {"ik_fgh": ca.Function("ik_fgh", [qm, pm], [f, g, ca.densify(H), err, clear]),
                    "ik_f": ca.Function("ik_f", [qm, pm], [f])}

        return {"x": qm, "p": pm, "f": f, "functions": functions}

    def base_poses_near(self, free_pose, target_xyz: np.ndarray, rng: np.random.Generator, n: int = 24, radius=(0.25, 0.6)) -> np.ndarray:
        """Free base poses ``[m, 3]`` facing ``target_xyz`` with the mount ``radius`` m from it."""
        T = np.eye(4)
        T[:3, 3] = target_xyz
        T[:3, 0] = [0.0, 0.0, -1.0]  # vertical approach: no preferred side
        return self.seeds(free_pose, T, None, rng, n, radius)

    def seeds(self, free_pose, target_T: np.ndarray, start_xy: np.ndarray | None, rng: np.random.Generator, n: int, radius=(0.25, 0.6)):
        """Base poses whose arm mount is 0.25-0.6 m (horizontally) from the target, facing it,
        with the footprint free (``free_pose(x, y, theta) -> bool[...]``)."""
        t = target_T[:3, 3]
        ax = target_T[:3, 0]  # approach direction: stand behind it
        behind = math.atan2(-ax[1], -ax[0]) if math.hypot(ax[0], ax[1]) > 0.2 else None
        mount = np.asarray(self.robot.spec["mount"]["xyz_m"][:2])
        m = 6 * n  # drawn as arrays: a loop of scalar draws cost 0.3 ms a call (3 % of task sampling)
        r = rng.uniform(*radius, size=m)
        a = rng.uniform(-math.pi, math.pi, size=m) if behind is None else behind + rng.normal(0.0, 0.5, size=m)
        th = a + math.pi  # face the target
        # the arm base is ahead of the base centre: place the mount, not the centre, on the ring
        c, s = np.cos(th), np.sin(th)
        bx = t[0] + r * np.cos(a) - (mount[0] * c - mount[1] * s)
        by = t[1] + r * np.sin(a) - (mount[0] * s + mount[1] * c)
        cands = np.stack([bx, by, th + rng.normal(0.0, 0.2, size=m)], axis=1)
        cands = cands[free_pose(cands[:, 0], cands[:, 1], cands[:, 2])]
        if start_xy is not None and len(cands):
            cands = cands[np.argsort(np.linalg.norm(cands[:, :2] - start_xy, axis=1))]
        return cands[:n]

    def solve(self, esdf, free_pose, target_goal_points, target_T, rng, start_xy=None, arm_seed=None, exact=None) -> IKResult:
        """``free_pose(x, y, theta) -> bool[...]``: whether the base footprint is free there;
        ``exact(q) -> bool``: exact collision-freedom (python-fcl), when given."""
        seeds = self.seeds(free_pose, target_T, start_xy, rng, self.cfg.ik_seeds)
        if len(seeds) == 0:
            return IKResult(None, "no_seed", math.inf, -math.inf, 0)
        arm0 = np.array([0.0, 1.2, -1.2, 0.0, 0.0, 0.0]) if arm_seed is None else np.asarray(arm_seed)
        best = IKResult(None, "unreachable", math.inf, -math.inf, 0)
        gp = np.asarray(target_goal_points, float)
        for k, b in enumerate(seeds):
            q0 = np.concatenate([b, arm0])
            p = np.concatenate([gp.T.reshape(-1, order="F"), q0])
            r = self.solve_seed(esdf, q0, p, gp, free_pose, exact)
            q, err, clear = r.q, r.goal_error_m, r.clearance_m
            if r.ok:
                return IKResult(q, "ok", err, clear, k + 1)
            if err < best.goal_error_m:
                reason = "in_collision" if err <= GOAL_TOL_M else "unreachable"
                best = IKResult(None, reason, err, clear, k + 1)
        return best

    def solve_seed(self, esdf, q0: np.ndarray, p: np.ndarray, gp: np.ndarray, free_pose, exact) -> "SeedResult":
        """One seed from ``q0``. Accepted (``ok``): the goal reached within
        GOAL_TOL_M, no sphere deeper than CLEARANCE_MIN_M, the footprint free and, when
        ``exact`` is given, the exact geometry collision-free."""

        def full(q) -> bool:
            return bool(free_pose(q[0], q[1], q[2])) and (exact is None or bool(exact(q)))

        newton = self.newton
        if newton is None:  # IPOPT (the interpreted back end), tested at its last iterate
            sol = self.solver(esdf, x0=q0, p=p, lbx=self.lbx, ubx=self.ubx)
            q = np.asarray(sol["x"]).ravel()
            err = float(C.goal_distance(K.goal_points(self.robot, q), gp))
            clear = robot_clearance(self.robot, esdf, q)
            ok = err <= GOAL_TOL_M and clear >= CLEARANCE_MIN_M and full(q)
            return SeedResult(q, err, clear, ok, int(self.solver.stats()["iter_count"]), "ipopt")
        tested: list = [None]  # the iterate of the last footprint / exact test

        def stop(q, aux, it) -> bool:  # asked where the gate (goal, spheres) is open
            tested[0] = q
            return full(q)

        self.problem.bind(esdf)
        r = newton.solve(q0, p, self.lbx, self.ubx, stop)
        err, clear = float(r.aux[0][0]), float(r.aux[1][0])
        ok = r.status == "stopped"
        if not ok and err <= GOAL_TOL_M and clear >= CLEARANCE_MIN_M and not (tested[0] is not None and np.array_equal(tested[0], r.x)):
            ok = full(r.x)  # converged or stalled between two tests: test the answer
        return SeedResult(r.x, err, clear, ok, r.iterations, r.status)
