"""The expert planner: task sampling, front end (IK + hybrid A*), back end (IPOPT), output.

``ExpertPlanner(robot, cfg)`` builds its NLPs once; ``make_task`` and ``plan`` then serve
any scene (``set_scene`` keeps the scene's floor field and exact world; the ESDF is an
argument of every solve, ``planner.backend.problem.GridSolver``). Every solve is wrapped so a
failure inside IPOPT or the front end becomes a recorded status, never an exception that
kills the caller. ``plan(..., accept=...)`` re-plans a converged plan its caller rejects along
a short repair ladder (``config.RepairConfig``; off by default).
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from typing import Callable

import numpy as np

from planner import budget
from planner.backend.nlp import Softening, SolveResult, TrajectoryNLP
from planner.config import LAST_RESORTS, RELAXATIONS, REPAIR_STEPS, PlannerConfig, RelaxedMode
from planner.frontend.hybrid_astar import APPROACH_CLEARANCE_M, FloorField, Footprint, approach_segment, hybrid_astar
from planner.frontend.ik import WholeBodyIK
from planner.frontend.reach import ReachMap
from planner.quality import CLEARANCE_DEFECT_M, Checker, self_collision
from planner.robot import kinematics as K
from planner.robot.model import RobotModel
from planner.world.floor import raise_body_band
from planner.tasks import Rejections, Task, TaskConfig, approach_pitch_range, robot_clearance, sample_target_pose, travel_arm
from rlmm_core.geometry import arc_controls, arc_poses, yaw_matrix

FLOOR_BAND = "body"  # base paths avoid everything up to the tucked arm's height (not under tables)


@dataclass
class Plan:
    """One planned trajectory and how it was made."""

    q: np.ndarray  # [K, 9] knots; q[0] == task.start_q
    duration_s: float
    mode: str  # converged | relaxed
    status: str  # IPOPT status, or "frontend_failed:<reason>" / "error:<type>"
    success: bool  # the solver converged (relaxed solves never count)
    iterations: int
    solve_time_s: float  # back end only
    frontend_time_s: float
    cost: float
    constraint_violation: float
    guess: np.ndarray | None = None  # [K, 9] front-end initial guess
    info: dict = field(default_factory=dict)
    check_time_s: float = 0.0  # the caller's ``accept`` checks (plan(..., accept=...)), summed

    def dense(self, per_segment: int = 10) -> np.ndarray:
        return dense_trajectory(self.q, per_segment)


def dense_trajectory(q: np.ndarray, per_segment: int = 10) -> np.ndarray:
    """Evaluate the trajectory between knots: base along the unicycle arcs the NLP
    optimizes, arm joints linearly -> ``[(K-1) * per_segment + 1, 9]``."""
    u = arc_controls(q[:, :3])
    out = [q[:1]]
    t = np.linspace(0, 1, per_segment + 1)[1:]
    for i in range(len(q) - 1):
        s, dth = u[i]
        seg = np.empty((per_segment, 9))
        seg[:, :3] = arc_poses(q[i, :3], s * t, dth * t)
        seg[:, 3:] = q[i, 3:] + t[:, None] * (q[i + 1, 3:] - q[i, 3:])
        seg[-1] = q[i + 1]  # knots exactly
        out.append(seg)
    return np.vstack(out)


def _resample_path(path: np.ndarray, n: int) -> np.ndarray:
    """``n`` poses uniformly spaced in arc length along a dense ``[M, 3]`` path."""
    seg = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return np.repeat(path[:1], n, axis=0)
    u = np.linspace(0, s[-1], n)
    return np.column_stack([np.interp(u, s, path[:, k]) for k in range(3)])


def draw_relaxation(r: RelaxedMode, rng: np.random.Generator) -> tuple[int, float, Softening, dict]:
    """(iteration cap, weight scale, softening, info) of one relaxed solve: a relaxation
    drawn from ``r.mix`` (Appendix B's defect kinds, made by the optimizer itself: an
    early stop, and one part of the problem softened into a weaker penalty or dropped).
    ``info["relaxation"]`` names it (the dataset's ``planner_relaxation`` column)."""
    kind = RELAXATIONS[int(rng.choice(len(RELAXATIONS), p=r.mix.probabilities()))]
    lo, hi = (r.max_iter_min, r.max_iter_max) if kind == "early_stop" else r.soft_max_iter
    it = int(rng.integers(lo, hi + 1))
    scale = float(rng.uniform(*r.weight_scale))
    if kind == "soft_obstacles":
        soft = Softening(obstacle_scale=float(rng.uniform(*r.obstacle_scale)))
    elif kind == "free_drive":
        soft = Softening(smooth_scale=float(rng.uniform(*r.smooth_scale)), curvature_scale=float(rng.uniform(*r.smooth_scale)),
                         free_drive=True)  # fmt: skip
    elif kind == "soft_curvature":
        soft = Softening(curvature_scale=float(rng.uniform(*r.curvature_scale)), free_curvature=True)
    elif kind == "soft_joints":
        soft = Softening(joint_slack_rad=r.joint_slack_rad, joint_penalty=r.joint_penalty, hold_base=True)
    else:
        soft = Softening()
    soft = replace(soft, curvature_change_scale=r.curvature_change_scale, approach_scale=r.approach_scale)
    info = {"relaxation": kind, "relaxed_max_iter": it, "relaxed_weight_scale": scale,
            **{f"relaxed_{k}": v for k, v in asdict(soft).items() if v != getattr(Softening(), k)}}
    return it, scale, soft, info


class ExpertPlanner:
    def __init__(self, robot: RobotModel, cfg: PlannerConfig | None = None, task_cfg: TaskConfig | None = None) -> None:
        self.robot = robot
        self.cfg = cfg or PlannerConfig()
        self.task_cfg = task_cfg or TaskConfig()
        # the IK first: its library is the largest single source (one 5 MB function file), so
        # its compiler starts first on a fresh machine and the NLP's two sources share the
        # other CPU (longest job first); built the other way round, the NLP's sources took
        # both CPUs and the IK compiled alone after them
        self.ik = WholeBodyIK(robot, self.cfg)
        self.nlp = TrajectoryNLP(robot, self.cfg)
        self.reach = ReachMap.build(robot)
        self.footprint = Footprint.for_box(robot.base_length, robot.base_width)
        # the last-resort search's box: the label's own clearance (planner.quality) on a finer
        # sample grid, for bases parked where the default box's 3 cm margin leaves no move
        self.footprint_tight = Footprint.for_box(robot.base_length, robot.base_width, margin=CLEARANCE_DEFECT_M, spacing=0.04)
        self._scene_id = None
        self._field = self._search_field = None
        self._world = None
        self._checker = None

    # ------------------------------------------------------------------ scene
    def set_scene(self, scene) -> None:
        if scene.id != self._scene_id:
            self._scene_id = scene.id
            self._field = FloorField.from_floor_grid(scene.floor, FLOOR_BAND)
            self._search_field = self._field
            if self.cfg.travel_band_m > scene.floor.body_band_m:
                self._search_field = FloorField.from_floor_grid(raise_body_band(scene.floor, scene.esdf, self.cfg.travel_band_m), FLOOR_BAND)
            self._world = scene.collision_world()
            self._checker = Checker(self.robot, self._world)

    def _exact_free(self, q) -> bool:
        """Exact (python-fcl hulls) freedom from the scene and from self-collision."""
        q = np.asarray(q, float)
        if self._world.in_collision(self._checker.rcm, q):
            return False
        return not self_collision(self._checker, q[None])

    def _target_buried(self, scene, goal_pts: np.ndarray) -> bool:
        """A gripper goal sphere at the target would be inside an obstacle (ESDF)."""
        return float((scene.esdf.query(goal_pts) - self.robot.goal_radius).min()) < 0

    def _free_pose(self, x, y, th):
        """Footprint free of every obstacle up to the tucked arm's height (the A* test)."""
        return self.footprint.clearance(self._field, x, y, th) >= 0

    def _goal_base_reachable(self, pose) -> bool:
        """The goal base pose is free and, if it is tight against an obstacle, has a straight
        approach (``hybrid_astar``'s pre-pose): a base wedged into a pocket it cannot drive
        into made the front end exhaust its budget and fall back to a holonomic guess."""
        clear = float(self.footprint.clearance(self._field, *pose))
        if clear < 0:
            return False
        return clear >= APPROACH_CLEARANCE_M or approach_segment(self._field, self.footprint, np.asarray(pose, float))[0] is not None

    # ------------------------------------------------------------------ tasks
    def make_task(self, scene, rng: np.random.Generator, task_id: str, seed: int, rejections: Rejections | None = None) -> Task | None:
        """Draw a feasible task or return None after ``max_attempts`` (reasons counted)."""
        self.set_scene(scene)
        rej = rejections if rejections is not None else Rejections()
        cfg = self.task_cfg
        if not scene.regions:
            rej.add("scene_has_no_regions")
            return None
        for _ in range(cfg.max_attempts):
            budget.check("tasks")  # between attempts: never inside the IK or an fcl query
            region = scene.regions[rng.integers(len(scene.regions))]
            # a target on the region that some free base pose can reach (mount 0.25-0.6 m away)
            pts = region.sample(8, rng, cfg.target_height_m)
            stands = np.zeros((0, 3))
            pitches = approach_pitch_range(region)
            in_reach = [p for p in pts if self.reach.height_reachable(p[2], pitches)]
            for p in in_reach:
                stands = self.ik.base_poses_near(self._free_pose, p, rng, n=8)
                if len(stands):
                    break
            if len(stands) == 0:
                rej.add("no_base_pose_near_target" if in_reach else "target_out_of_reach")
                continue
            b = stands[rng.integers(len(stands))]
            mount = b[:2] + yaw_matrix(b[2])[:2, :2] @ np.asarray(self.robot.spec["mount"]["xyz_m"][:2])
            yaw = math.atan2(p[1] - mount[1], p[0] - mount[0]) + rng.normal(0.0, 0.3)
            T = sample_target_pose(region, rng, cfg, approach_yaw=yaw, position=p)
            if T[2, 0] > cfg.approach_max_up:
                rej.add("target_faces_up")
                continue
            if not self.reach.reachable(T):  # the IK would fail on every seed
                rej.add("target_out_of_reach")
                continue
            goal_pts = K.goal_points_for_pose(self.robot, T)
            if self._target_buried(scene, goal_pts):
                rej.add("target_in_obstacle")
                continue
            # start: free floor, metres away, collision-free travel arm
            xy = scene.floor.sample_free(8, rng, band=FLOOR_BAND)
            dist = np.linalg.norm(xy - T[:2, 3], axis=1)
            ok = (dist >= cfg.start_distance_m[0]) & (dist <= cfg.start_distance_m[1])
            if not ok.any():
                rej.add("no_start_at_distance")
                continue
            sxy = xy[np.argmax(ok)]
            start = np.concatenate([sxy, [rng.uniform(-math.pi, math.pi)], travel_arm(self.robot, rng, cfg)])
            if self.footprint.clearance(self._field, *start[:3]) < 0 or robot_clearance(self.robot, scene.esdf, start) < 0.02 or not self._exact_free(start):
                rej.add("start_in_collision")
                continue
            ik = self.ik.solve(scene.esdf, self._free_pose, goal_pts, T, rng, start_xy=start[:2], exact=self._exact_free)
            if ik.q is None:
                rej.add(f"ik_{ik.reason}")
                continue
            if not self._goal_base_reachable(ik.q[:3]):
                rej.add("goal_base_blocked")
                continue
            return Task(task_id, scene.id, int(seed), start, T, goal_pts, region.category, ik.q)
        rej.add("attempts_exhausted")
        return None

    def check_task(self, scene, task: Task, rng: np.random.Generator) -> tuple[bool, str]:
        """Is this (externally given) task feasible? (reason when not)."""
        self.set_scene(scene)
        if self._target_buried(scene, task.target_goal_points):
            return False, "target_in_obstacle"
        if robot_clearance(self.robot, scene.esdf, task.start_q) < 0:
            return False, "start_in_collision"
        ik = self._task_ik(scene, task, rng)
        if ik.q is None:
            return False, f"ik_{ik.reason}"
        return True, "ok"

    # ------------------------------------------------------------------ planning
    def _task_ik(self, scene, task: Task, rng):
        """A whole-body goal configuration for ``task``'s target (``WholeBodyIK.solve``)."""
        return self.ik.solve(scene.esdf, self._free_pose, task.target_goal_points, task.target_T, rng, start_xy=task.start_q[:2],
                             exact=self._exact_free)  # fmt: skip

    def _lattice(self, field: FloorField, task: Task, q_goal: np.ndarray):
        """The front end's lattice searches on ``field``, in turn (the first, the cusp-free
        retry, the last resorts): the result and its info."""
        _, pre = approach_segment(field, self.footprint, np.asarray(q_goal[:3], float))
        search = partial(hybrid_astar, field, start=task.start_q[:3], goal=pre, footprint=self.footprint, kappa_max=self.robot.kappa_max,
                         heuristic_weight=self.cfg.astar_heuristic_weight, shot_every=self.cfg.astar_shot_every,
                         native=None if self.cfg.backend == "auto" else self.cfg.backend == "native")  # fmt: skip
        res = search(max_expansions=self.cfg.astar_max_expansions, switch_penalty=self.cfg.astar_switch_penalty)
        info = {"astar_expansions": res.expansions, "astar_reason": res.reason, "astar_cusps": res.cusps}
        if (res.reason == "budget_grid_fallback" or res.cusps > 0) and self.cfg.astar_cuspfree_expansions > 0:
            retry = search(max_expansions=self.cfg.astar_cuspfree_expansions, switch_penalty=math.inf)  # cusps forbidden
            info.update(astar_cuspfree_expansions=retry.expansions, astar_cuspfree_reason=retry.reason)
            if retry.reason == "ok":
                info.update(astar_first_reason=res.reason, astar_first_cusps=res.cusps, astar_reason="ok_cuspfree", astar_cusps=0)
                res = retry
        # still no lattice path (budget spent, none found, start or pre-pose blocked), or one
        # with a cusp: the last resorts in turn, before the grid fallback
        # (PlannerConfig.astar_last_resorts; a cusp-free one also replaces a path with a cusp)
        for name in self.cfg.astar_last_resorts:
            tight, cuspfree = LAST_RESORTS[name]
            if res.path is not None and res.reason != "budget_grid_fallback" and not (cuspfree and res.cusps > 0):
                continue  # a lattice path already, and cusp-free unless this search is one
            retry = search(footprint=self.footprint_tight if tight else self.footprint, max_expansions=self.cfg.astar_last_resort_expansions,
                           switch_penalty=math.inf if cuspfree else self.cfg.astar_switch_penalty)  # fmt: skip
            info.update({f"astar_{name}_reason": retry.reason, f"astar_{name}_expansions": retry.expansions})
            if retry.reason == "ok":
                info.update(astar_first_reason=info.get("astar_first_reason", res.reason), astar_reason=f"ok_{name}", astar_cusps=retry.cusps)
                res = retry
        return res, info

    def front_end(self, scene, task: Task, rng: np.random.Generator, goal_q: np.ndarray | None = None,
                  arm_blend_start: float = 0.5) -> tuple[np.ndarray | None, float, str, dict]:  # fmt: skip
        """Initial guess ``[K, 9]`` and duration, or (None, 0, reason, info). ``goal_q``: the
        goal configuration (default the task's, else a fresh IK); ``arm_blend_start``: the
        fraction of the drive over which the guess holds the travel arm before blending."""
        self.set_scene(scene)
        q_goal = task.goal_q if goal_q is None else goal_q
        if q_goal is None:
            ik = self._task_ik(scene, task, rng)
            if ik.q is None:
                return None, 0.0, f"ik_{ik.reason}", {}
            q_goal = ik.q
            budget.check("ik")
        # the base path ends on the goal's approach pre-pose, short of the IK's base pose: the
        # optimizer then finds its own goal configuration. Guesses ending on the IK
        # configuration (its spheres may press 3 cm into the ESDF) took 4x the iterations
        res, info = self._lattice(self._search_field, task, q_goal)
        if self._search_field is not self._field and res.reason in ("start_blocked", "goal_blocked"):
            # the start or the goal's pre-pose under a table top (the travel band): the body
            # band's paths, whose arm the optimizer must keep clear
            tall = res.reason
            res, info = self._lattice(self._field, task, q_goal)
            info.update(travel_band="fell_back", travel_band_reason=tall)
        if res.path is None:
            return None, 0.0, f"astar_{res.reason}", info
        path = res.path.copy()
        path[:, 2] += task.start_q[2] - path[0, 2]  # same unwrapped branch as the start heading
        Kn = self.cfg.knots
        base = _resample_path(path, Kn)
        base[0] = task.start_q[:3]
        # arm: hold the travel pose for the first half of the drive, then blend to the goal
        t = np.linspace(0, 1, Kn)
        blend = np.clip((t - arm_blend_start) / (1.0 - arm_blend_start), 0, 1)
        arm = task.start_q[3:] + blend[:, None] * (q_goal[3:] - task.start_q[3:])
        guess = np.column_stack([base, arm])
        guess[0] = task.start_q
        L = float(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum())
        f = self.cfg.velocity_fraction
        dur = max(
            L / (f * self.robot.max_linear_velocity),
            float(np.abs(np.diff(path[:, 2])).sum()) / (f * self.robot.max_angular_velocity),
            float(np.abs(q_goal[3:] - task.start_q[3:]).max()) / (f * self.robot.velocity_limit[3]),
            self.cfg.min_duration_s,
        )
        info.update(path_length_m=L, duration_s=dur)
        return guess, dur, "ok", info

    def plan(self, scene, task: Task, mode: str = "converged", rng: np.random.Generator | None = None,
             accept: Callable[[Plan], list[str]] | None = None) -> Plan:  # fmt: skip
        """Plan one task; failures become a Plan with ``success=False`` and a status.

        ``accept(plan) -> defects`` (empty: accepted), when given, checks a converged plan the
        way the caller will label it; a rejected one is re-planned along the repair ladder
        (``cfg.repair``, ``REPAIR_STEPS``) until a step's plan is accepted. Then that plan is
        returned, else the first one; the times are summed over every attempt, the checks'
        in ``check_time_s``, and ``info["repair"]`` records the steps and their defects."""
        rng = rng if rng is not None else np.random.default_rng(task.seed)
        t0 = time.perf_counter()
        front = self._front(scene, task, rng)
        first = self._solve(scene, task, mode, rng, front)
        rep = self.cfg.repair
        if accept is None or mode != "converged" or rep.attempts == 0 or first.status.startswith("error"):
            return first
        t_check = time.perf_counter()
        defects = list(accept(first)) if first.success else ["not_converged"]
        check_s = time.perf_counter() - t_check
        if not defects:
            first.check_time_s = check_s
            return first
        log = [{"step": "plan", "defects": defects}]
        tried, chosen = [first], None
        for step in REPAIR_STEPS[: rep.attempts]:
            if time.perf_counter() - t0 >= rep.time_budget_s:
                log.append({"step": step, "skipped": "time_budget"})
                break
            budget.check("repair")  # between steps, never inside a solve
            try:
                cand = self._repair_step(scene, task, rng, step, front)
            except Exception as e:  # noqa: BLE001 - a failed repair step is that step's result (a DeadlineExceeded passes)
                log.append({"step": step, "status": f"error:{type(e).__name__}"})
                continue
            tried.append(cand)
            if cand.guess is None:
                log.append({"step": step, "status": cand.status})
                continue
            t_check = time.perf_counter()
            defects = list(accept(cand)) if cand.success else ["not_converged"]
            check_s += time.perf_counter() - t_check
            log.append({"step": step, "defects": defects})
            if not defects:
                chosen = cand
                break
        out = chosen if chosen is not None else first
        out.frontend_time_s = sum(p.frontend_time_s for p in tried)
        out.solve_time_s = sum(p.solve_time_s for p in tried)
        out.check_time_s = check_s
        out.info = {**out.info, "repair": log, "repaired": chosen is not None}
        return out

    def _front(self, scene, task: Task, rng, **kw) -> tuple:
        """``front_end``'s result with its time, failures as (None, 0, status, info)."""
        t0 = time.perf_counter()
        try:
            guess, dur, reason, info = self.front_end(scene, task, rng, **kw)
        except Exception as e:  # noqa: BLE001 - a planner bug must not kill a dataset run
            guess, dur, reason, info = None, 0.0, f"error:{type(e).__name__}", {"traceback": traceback.format_exc(limit=5)}
        return guess, dur, reason, info, time.perf_counter() - t0

    def _solve(self, scene, task: Task, mode: str, rng, front: tuple, weight_scale: float = 1.0) -> Plan:
        """The back end from a front-end result (``_front``)."""
        guess, dur, reason, info, t_front = front
        info = dict(info)
        if guess is None:
            status = reason if reason.startswith("error") else f"frontend_failed:{reason}"
            return self._failed(task, mode, status, t_front, info)
        budget.check("front_end")  # before the back end, never inside it
        try:
            if mode == "relaxed":
                it, scale, soft, rinfo = draw_relaxation(self.cfg.relaxed, rng)
                info.update(rinfo)
                sol = self.nlp.solve(scene.esdf, task.start_q, task.target_goal_points, guess, dur, mode="relaxed", max_iter=it,
                                     weight_scale=scale, soft=soft)  # fmt: skip
            else:
                sol = self.nlp.solve(scene.esdf, task.start_q, task.target_goal_points, guess, dur, weight_scale=weight_scale)
        except Exception as e:  # noqa: BLE001
            return self._failed(task, mode, f"error:{type(e).__name__}", t_front, {**info, "traceback": traceback.format_exc(limit=5)})
        return Plan(sol.q, dur, mode, sol.status, sol.success and mode == "converged", sol.iterations, sol.solve_time_s,
                    t_front, sol.cost, sol.constraint_violation, guess, info)  # fmt: skip

    def _repair_step(self, scene, task: Task, rng, step: str, front: tuple) -> Plan:
        """One converged re-plan of the repair ladder (``REPAIR_STEPS``)."""
        f = self.cfg.repair.weight_factor
        if step == "weights_up":
            return self._solve(scene, task, "converged", rng, (*front[:4], 0.0), weight_scale=f)
        if step == "weights_down":
            return self._solve(scene, task, "converged", rng, (*front[:4], 0.0), weight_scale=1.0 / f)
        if step == "early_arm":
            return self._solve(scene, task, "converged", rng, self._front(scene, task, rng, arm_blend_start=0.0))
        if step == "new_goal":
            t0 = time.perf_counter()
            ik = self._task_ik(scene, task, rng)
            if ik.q is None or not self._goal_base_reachable(ik.q[:3]):
                return self._failed(task, "converged", f"frontend_failed:ik_{ik.reason if ik.q is None else 'goal_base_blocked'}",
                                    time.perf_counter() - t0, {})  # fmt: skip
            guess, dur, reason, info, t_front = self._front(scene, task, rng, goal_q=ik.q)
            return self._solve(scene, task, "converged", rng, (guess, dur, reason, info, time.perf_counter() - t0))
        raise ValueError(f"unknown repair step {step!r}")

    def _failed(self, task: Task, mode: str, status: str, t_front: float, info: dict) -> Plan:
        q = np.repeat(task.start_q[None], self.cfg.knots, axis=0)
        return Plan(q, 0.0, mode, status, False, 0, 0.0, t_front, math.inf, math.inf, None, info)
