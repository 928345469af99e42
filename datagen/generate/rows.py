"""One dataset row from a task, its plan and its label (schema: ``datasets/schema/row_schema.json``).

Every row is a complete one-chunk episode (``done`` is always true): the chunk is the
whole planned trajectory from the start to the target, and the paper's protocol executes
one chunk to its end and scores it, so s' is terminal whether the chunk succeeded or not
(a bootstrap from s' would query the critic where no transition of D_RL starts).

The chunk is stored as float32; the rewards and the next observation are computed from
those stored values (cast back to float64), so a reader recomputing them from the row
gets the same numbers. Metrics and the success flag are the labeller's (computed on the
dense trajectory, as the paper's metrics are on the executed trajectory).
"""

from __future__ import annotations

import math
from dataclasses import asdict, is_dataclass
from typing import Any

import numpy as np

from datagen.chunks import resample
from datagen.dataset.schema import metric_columns
from datagen.observations import ObservationBuilder
from datagen.rewards import raw_rewards

#: The row schema's metrics group; every one is a ``TrajectoryMetrics`` field of the same name.
METRIC_COLUMNS = tuple(metric_columns())


def metrics_dict(metrics: Any) -> dict[str, Any]:
    """The labeller's ``TrajectoryMetrics`` as a plain dict (dataclass or attribute object)."""
    if is_dataclass(metrics):
        return asdict(metrics)
    return {k: getattr(metrics, k) for k in ("success", *METRIC_COLUMNS)}


def is_meaningful(plan, metrics: dict[str, Any], max_goal_error_m: float, min_motion_m: float) -> bool:
    """A suboptimal trajectory must still be whole-body motion toward the target (Appendix
    B: "structured", not random): the back end ran, the result is finite, the base moved
    and the gripper ended near the target."""
    status = str(plan.status)
    if status.startswith(("frontend_failed", "error", "timeout")) or not np.isfinite(plan.q).all():
        return False
    return (float(metrics["ee_pos_error_m"]) <= max_goal_error_m
            and float(metrics["base_path_length_m"]) + float(metrics["arm_path_length_rad"]) * 0.3 >= min_motion_m)


def _finite(x: float, fallback: float) -> float:
    x = float(x)
    return x if math.isfinite(x) else fallback


def make_chunk(plan, task, horizon: int, dense_per_segment: int, min_base_path_m: float):
    """(chunk, stored): the resampled chunk and its values as stored (float32 -> float64),
    which the label, the rewards and the next observation are computed on."""
    chunk = resample(plan.dense(dense_per_segment), horizon, task.start_q, min_base_path_m)
    return chunk, chunk.q.astype(np.float32).astype(np.float64)


def relaxation_of(plan) -> str:
    """The relaxation a relaxed plan was made with (``planner.config.RELAXATIONS``), or
    ``"none"`` for a converged-mode plan."""
    info = getattr(plan, "info", None) or {}
    return str(info.get("relaxation", "none")) if plan.mode == "relaxed" else "none"


def build_row(robot, scene, task, plan, label, chunk, stored: np.ndarray, *, split: str, episode_id: str,
              obs: ObservationBuilder, obs_rng: np.random.Generator, timings: dict[str, float]) -> dict[str, Any]:
    """The full row dict (``reward`` is a placeholder: the writer's finalize fills it)."""
    import time

    t0 = time.perf_counter()
    action = stored.astype(np.float32)
    rw = raw_rewards(robot, scene.esdf, stored, task.target_goal_points)
    o = obs.observe(scene, task.start_q, task.target_T, task.target_goal_points, obs_rng)
    o_next = obs.observe(scene, stored[-1], task.target_T, task.target_goal_points, obs_rng, prefix="next_")
    m = metrics_dict(label.metrics)
    success = bool(m["success"])
    row: dict[str, Any] = {
        "episode_id": episode_id, "scene_id": scene.id, "task_id": task.task_id, "split": split, "seed": int(task.seed),
        "quality": str(label.quality), "defects": sorted(str(d) for d in label.defects),
        "success": success,
        "start_q": np.asarray(task.start_q, np.float64), "target_pos": task.target_pos,
        "target_quat_wxyz": task.target_quat_wxyz, "target_goal_points": np.asarray(task.target_goal_points, np.float64),
        "action": action, "resample_mode": chunk.mode, **o, **o_next, **rw.as_row(), "reward": 0.0,
        "done": True,  # every row is a whole one-chunk episode (row schema, docs/DECISIONS.md)
        "planner_mode": str(plan.mode), "planner_relaxation": relaxation_of(plan), "planner_status": str(plan.status), "planner_iterations": int(plan.iterations),
        "planner_solve_time_s": float(plan.solve_time_s), "planner_cost": _finite(plan.cost, -1.0),
        "planner_constraint_violation": _finite(plan.constraint_violation, -1.0),
    }
    for k in METRIC_COLUMNS:
        row[k] = bool(m[k]) if k == "in_collision" else float(m[k])
    timings["observations"] = timings.get("observations", 0.0) + time.perf_counter() - t0
    return row
