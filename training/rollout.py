"""Closed-loop rollouts: a chunk is executed by the tracking controller and the executed
trajectory is scored (Appendix B: "the same low-level MPC controller tracks the generated
base-arm trajectory"; success is judged on "the complete executed trajectory").

``RolloutRunner.run(row, chunk_world, replan)``:

1. the chunk (world frame, first waypoint = the task's start) is executed by
   ``planner.control.ChunkTracker`` from rest (time-parameterized under the robot file's
   limits, tracked by the MPC, until the robot settles on its last waypoint);
2. the protocol's default (``max_chunks = 1``) is the paper's: one chunk executed to its end;
   with ``max_chunks > 1`` the robot replans from a fresh observation at the state it stopped
   in when the execution so far has not succeeded (and has not collided: a collision cannot
   be undone), and with ``replan_every = k`` it executes only the first k segments of each
   chunk before replanning, as a deployed robot would;
3. the *whole* execution is scored by ``planner.quality.evaluate_trajectory``, the one success
   criterion: final pose within 4 cm / 20 deg, no collision and no dynamic-constraint violation
   anywhere, so reaching the target and leaving it again fails.

Beside the criterion's metrics a rollout reports the tracking error, the executed duration,
whether the *planned* chunk asked for a joint beyond its limits (the controller never
executes one), the smoothness of the execution resampled to the chunk's H waypoints by arc
length (``datagen.chunks.resample``, so it is on the dataset's scale), and the normalized
Appendix A reward of that resampled execution under the dataset's mu / sigma.
"""

from __future__ import annotations

import math

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training.errors import TrainingError

#: (batch dict of one observation, start_q [9] world) -> world chunk [H, 9]
Replanner = Callable[[dict[str, Any], np.ndarray], np.ndarray]
FAILURE_ORDER = ("collision", "self_collision", "goal", "curvature", "slip", "joint_limit")


@dataclass
class RolloutResult:
    success: bool
    failures: list[str]  # criteria of Appendix B that failed (empty on success)
    metrics: Any  # planner.quality.TrajectoryMetrics of the whole execution
    executed: np.ndarray  # [T, 9]
    planned: list[np.ndarray]  # world chunks, in the order they were executed
    tracking: dict[str, float]
    duration_s: float
    controller_cpu_s: float
    ref_joint_violation: bool
    smoothness: float
    reward: float
    scene_id: str = ""
    episode_id: str = ""
    planned_collision: bool = False  # the first planned chunk itself hits the scene


def failure_reasons(m) -> list[str]:
    """Which parts of the success criterion a trajectory's metrics fail."""
    return [d for d in FAILURE_ORDER if d in m.defects]


class RolloutRunner:
    """Executes and scores rollouts on the scenes of one scene store (scenes, fcl checkers,
    ESDFs and observation pools loaded once per scene id)."""

    def __init__(self, scene_dir: str | Path, robot=None, *, replan_every: int = 0, max_chunks: int = 1,
                 reward_norm: dict | None = None, horizon: int = 50, tracker=None) -> None:
        from datagen.scenes.store import SceneStore
        from planner.control import ChunkTracker
        from planner.robot.model import load_robot

        if max_chunks < 1 or replan_every < 0:
            raise TrainingError(f"rollouts need max_chunks >= 1 and replan_every >= 0, got {max_chunks}, {replan_every}")
        self.robot = robot or load_robot()
        self.tracker = tracker or ChunkTracker(self.robot)
        self.scene_dir = Path(scene_dir)
        self.store = SceneStore(scene_dir)
        self.replan_every, self.max_chunks = int(replan_every), int(max_chunks)
        self.norm, self.horizon = reward_norm, int(horizon)
        self._scenes: dict[str, tuple[Any, Any]] = {}
        self._obs = None

    @classmethod
    def for_dataset(cls, dataset: str | Path, ev, scenes: str | Path | None = None) -> "RolloutRunner":
        """The runner every command uses for ``dataset``: its scene store (or ``scenes``), its
        reward normalization (``stats.json``) and chunk length (manifest dims), and the
        controller and protocol of the ``[evaluate]`` settings ``ev``."""
        import json

        from planner.control import ChunkTracker, MPCSettings
        from planner.robot.model import load_robot

        root = Path(dataset)
        manifest, stats = root / "manifest.json", root / "stats.json"
        dims = json.loads(manifest.read_text()).get("dims", {}) if manifest.is_file() else {}
        norm = json.loads(stats.read_text()).get("reward_normalization") if stats.is_file() else None
        robot = load_robot()
        tracker = ChunkTracker(robot, MPCSettings(rate_hz=ev.controller_rate_hz, horizon=ev.controller_horizon))
        return cls(scenes or root / "scenes", robot, replan_every=ev.replan_every, max_chunks=ev.max_chunks,
                   reward_norm=norm, horizon=int(dims.get("H", 50)), tracker=tracker)

    # ------------------------------------------------------------------ scenes
    def scene(self, sid: str):
        if sid not in self._scenes:
            from planner.quality import Checker

            if sid not in self.store:
                raise TrainingError(f"scene {sid!r} of the evaluation split is not in the scene store {self.scene_dir}")
            sc = self.store.load(sid)
            self._scenes[sid] = (sc, Checker(self.robot, sc.collision_world()))
        return self._scenes[sid]

    def observe(self, sid: str, q: np.ndarray, target_T: np.ndarray, goal_points: np.ndarray, seed: int) -> dict:
        """A policy batch (size 1) observed at ``q``: the same observation builder as the dataset."""
        from datagen.observations import ObservationBuilder
        from training.data.loader import make_batch

        if self._obs is None:
            self._obs = ObservationBuilder(self.robot)
        sc, _ = self.scene(sid)
        cols = self._obs.observe(sc, q, target_T, goal_points, np.random.default_rng(seed))
        return make_batch({k: np.asarray(v)[None] for k, v in cols.items()})

    # ------------------------------------------------------------------ one rollout
    def run(self, sid: str, chunk_world: np.ndarray, target_T: np.ndarray, goal_points: np.ndarray,
            replan: Replanner | None = None, seed: int = 0) -> RolloutResult:
        from planner.quality import evaluate_trajectory, path_collides

        sc, checker = self.scene(sid)
        lim = self.tracker.limits
        chunk = np.asarray(chunk_world, dtype=np.float64)
        executed, planned, cpu, tracks = [], [], 0.0, []
        n_chunks = self.max_chunks if replan is not None else 1
        m = None
        for c in range(n_chunks):
            planned.append(chunk)
            last = c == n_chunks - 1  # the last allowed chunk is executed to its end
            part = chunk[: self.replan_every + 1] if (self.replan_every and not last) else chunk
            ex = self.tracker.execute(part if c == 0 else np.vstack([executed[-1][-1:], part[1:]]))
            cpu += ex.cpu_s
            tracks.append(ex.tracking_errors())
            executed.append(ex.q if c == 0 else ex.q[1:])
            q_all = np.vstack(executed)
            m = evaluate_trajectory(self.robot, checker.world, q_all, goal_points, target_T, checker)
            if m.success or m.in_collision or m.self_collision or last:
                break
            q_now = q_all[-1]
            chunk = np.asarray(replan(self.observe(sid, q_now, target_T, goal_points, seed + c + 1), q_now), np.float64)
        q_all = np.vstack(executed)
        ref_jl = any(bool(np.any(p[:, 3:] < lim.q_lower - 1e-6) or np.any(p[:, 3:] > lim.q_upper + 1e-6)) for p in planned)
        smooth, reward = self._chunk_scale(sc, q_all, goal_points)
        tracking = {k: float(max(t[k] for t in tracks) if "_max_" in k else np.mean([t[k] for t in tracks])) for k in tracks[0]}
        return RolloutResult(bool(m.success), failure_reasons(m), m, q_all, planned, tracking,
                             float((len(q_all) - 1) * self.tracker.mpc.dt), cpu, ref_jl, smooth, reward, sid,
                             planned_collision=path_collides(checker, planned[0]))

    def _chunk_scale(self, sc, q_exec: np.ndarray, goal_points: np.ndarray) -> tuple[float, float]:
        """(smoothness, normalized reward) of the execution resampled to H waypoints."""
        from datagen.chunks import resample
        from datagen.rewards import raw_rewards
        from datagen.rewards_norm import normalized_total
        from planner.quality import smoothness

        q50 = resample(q_exec, horizon=self.horizon, start_q=q_exec[0]).q
        sm = smoothness(self.robot, q50)[0]
        if self.norm is None:
            return sm, float("nan")
        raw = raw_rewards(self.robot, sc.esdf, q50, goal_points).vector()
        return sm, float(normalized_total(raw[None], np.asarray(self.norm["mu"]), np.asarray(self.norm["sigma"]))[0])


def aggregate(results: list[RolloutResult]) -> dict[str, Any]:
    """Per-split figures: Table 1's rates (%) and means, plus tracking, duration, reward, failures."""
    if not results:
        raise TrainingError("the evaluation split gave no tasks")
    from planner.quality import sideways_m

    m = [r.metrics for r in results]
    mean = lambda xs: float(np.mean(xs))  # noqa: E731
    fails = Counter(f for r in results for f in r.failures)
    return {
        "tasks": len(results),
        "success": 100 * mean([r.success for r in results]),
        "collision": 100 * mean([x.in_collision or x.self_collision for x in m]),
        "joint_violation": 100 * mean([x.joint_limit_violated for x in m]),
        "smoothness": mean([r.smoothness for r in results]),
        "base_m": mean([x.base_path_length_m for x in m]),
        "arm_rad": mean([x.arm_path_length_rad for x in m]),
        "ref_joint_violation": 100 * mean([r.ref_joint_violation for r in results]),
        "planned_collision": 100 * mean([r.planned_collision for r in results]),
        "track_pos_mean_m": mean([r.tracking["track_pos_mean_m"] for r in results]),
        "track_pos_max_m": float(max(r.tracking["track_pos_max_m"] for r in results)),
        "track_joint_mean_rad": mean([r.tracking["track_joint_mean_rad"] for r in results]),
        "track_joint_max_rad": float(max(r.tracking["track_joint_max_rad"] for r in results)),
        "duration_s": mean([r.duration_s for r in results]),
        "controller_cpu_s": mean([r.controller_cpu_s for r in results]),
        "reward": mean([r.reward for r in results]),
        "ee_pos_error_m": float(np.median([x.ee_pos_error_m for x in m])),
        # waypoint jitter: std of the base step along the first planned chunk (arc-length data: ~0)
        "step_std_m": mean([float(np.linalg.norm(np.diff(r.planned[0][:, :2], axis=0), axis=1).std()) for r in results]),
        # sideways motion the first planned chunk asks of the base (expert chunks: ~2 mm)
        "sideways_m": mean([sideways_m(r.planned[0]) for r in results]),
        "failures": dict(sorted(fails.items())),
        "success_ci95": wilson_interval(sum(r.success for r in results), len(results)),
    }


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n, in percent (sound at k = 0 or k = n,
    where the normal approximation collapses to a point)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (100 * max(centre - half, 0.0), 100 * min(centre + half, 1.0))
