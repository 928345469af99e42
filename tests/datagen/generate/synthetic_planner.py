"""SYNTHETIC TEST PLANNER: fast, deterministic stand-in for ``planner.expert.ExpertPlanner``
and ``planner.quality.label``, so the run machinery (work units, executors, kill and
resume, worker-count independence) is tested in seconds. Selected by the pipeline keys
``generate.planner`` / ``generate.labeller``; nothing here is used outside tests.

Tasks: a start on the free floor and a goal configuration 2-4 m away (the target is the
tool pose there). Plans: straight base line with the heading along it, arm blended
linearly; relaxed plans stop 90 % of the way. Labels: converged -> high unless the seed
says otherwise (every 4th), relaxed -> suboptimal with a goal defect.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from planner.expert import Plan
from planner.robot import kinematics as K
from planner.tasks import Task

SLEEP_S = float(os.environ.get("SYNTH_PLANNER_SLEEP_S", "0"))
# a task id ending in this hangs its plan (stands for a solve stuck in native code: no
# stage seam is reached, so only the executor's watchdog can end it)
HANG = os.environ.get("SYNTH_PLANNER_HANG", "")


@dataclass
class Metrics:
    success: bool
    ee_pos_error_m: float
    ee_rot_error_rad: float
    min_clearance_m: float
    in_collision: bool
    joint_limit_violation_rad: float
    base_path_length_m: float
    arm_path_length_rad: float
    smoothness: float
    max_curvature_per_m: float


@dataclass
class Label:
    quality: str
    defects: list = field(default_factory=list)
    metrics: Metrics | None = None


class SyntheticPlanner:
    def __init__(self, robot, cfg=None, task_cfg=None) -> None:
        self.robot = robot

    def make_task(self, scene, rng, task_id, seed, rejections=None):
        xy = scene.floor.sample_free(2, rng)
        if np.linalg.norm(xy[1] - xy[0]) < 0.5:
            if rejections is not None:
                rejections.add("too_close")
            return None
        arm0 = np.array([0.0, 0.6, -0.9, 0.3, 0.0, 0.0])
        start = np.concatenate([xy[0], [rng.uniform(-math.pi, math.pi)], arm0])
        goal = np.concatenate([xy[1], [math.atan2(*(xy[1] - xy[0])[::-1])], arm0 + rng.uniform(-0.3, 0.3, 6)])
        T = K.tool_pose(self.robot, goal)
        return Task(task_id, scene.id, int(seed), start, T, K.goal_points(self.robot, goal), "synthetic", goal)

    def plan(self, scene, task, mode="converged", rng=None):
        if HANG and task.task_id.endswith(HANG):
            time.sleep(3600)
        if SLEEP_S:
            time.sleep(SLEEP_S)
        end = 1.0 if mode == "converged" else 0.9
        t = np.linspace(0, end, 12)
        heading = task.goal_q[2]
        q = task.start_q + t[:, None] * (task.goal_q - task.start_q)
        q[1:, 2] = heading
        q[0] = task.start_q
        return Plan(q, 5.0, mode, "Solve_Succeeded" if mode == "converged" else "Maximum_Iterations_Exceeded",
                    mode == "converged", 10, 0.001, 0.0, 1.0, 0.0)


#: task ids that this worker process's RepairingSyntheticPlanner repaired (``label`` passes them)
_REPAIRED: set = set()


class RepairingSyntheticPlanner(SyntheticPlanner):
    """A one-step repair ladder (``cfg.repair.attempts``, as ``ExpertPlanner``): a converged plan
    the worker's ``accept`` rejects is replaced by one the label passes, and that one is checked
    too. A missing ``accept``, or defects other than the label's, end as a failed plan."""

    cfg = SimpleNamespace(repair=SimpleNamespace(attempts=1))

    def plan(self, scene, task, mode="converged", rng=None, accept=None):
        first = super().plan(scene, task, mode, rng)
        if mode != "converged":
            return first
        if accept is None:
            return Plan(first.q, 5.0, mode, "no_accept", False, 0, 0.0, 0.0, 1.0, 0.0)
        defects = accept(first)
        if defects != ([] if task.seed % 4 else ["goal"]):
            return Plan(first.q, 5.0, mode, "accept_mismatch", False, 0, 0.0, 0.0, 1.0, 0.0)
        if not defects:
            first.check_time_s = 1e-4
            return first
        _REPAIRED.add(task.task_id)
        fixed = Plan(first.q.copy(), 5.0, mode, "Solve_Succeeded", True, 10, 0.001, 0.0, 1.0, 0.0,
                     info={"repair": [{"step": "plan", "defects": defects}, {"step": "weights_up", "defects": []}], "repaired": True})
        if accept(fixed):
            return Plan(first.q, 5.0, mode, "accept_mismatch", False, 0, 0.0, 0.0, 1.0, 0.0)
        fixed.check_time_s = 2e-4
        return fixed


def label(robot, world, q_traj, task, converged, checker=None):
    """Same signature as ``planner.quality.label``."""
    d = np.asarray(q_traj)
    err = float(np.linalg.norm(K.tool_pose(robot, d[-1])[:3, 3] - task.target_pos))
    high = converged and (task.seed % 4 != 0 or task.task_id in _REPAIRED)
    m = Metrics(high, err, 0.0, 0.1, False, 0.0, float(np.linalg.norm(np.diff(d[:, :2], axis=0), axis=1).sum()),
                float(np.abs(np.diff(d[:, 3:], axis=0)).sum()), 0.0, 0.0)
    return Label("high" if high else "suboptimal", [] if high else ["goal"], m)
