"""Evaluate policies with the paper's protocol: executed rollouts on the seen / unseen / real splits.

For each task row: the policy samples a start-relative chunk from the observation, it is put
in the world frame from ``start_q`` (``training.data.transforms``), the tracking controller
executes it and the executed trajectory is scored (``training.rollout``: one chunk executed
to its end by default, optional replanning). Nothing here re-implements a metric: the rates
and means are of ``planner.quality.evaluate_trajectory`` on the executed trajectory. Rates
are percentages of rollouts (Appendix B: one violation per rollout counts once); smoothness,
base length and arm length are means over rollouts; inference time is the mean wall-clock of
producing one chunk for one observation (encode + 20 Euler steps, + the steering network
for latent methods), after the input is available, batch size 1.

The ``expert`` row executes the dataset's own chunks (``action``) through the same
controller: the protocol's upper bound, and the check that the controller is right.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rlmm_core.geometry import base_transform, matrix_from_quat_wxyz
from training.checkpoint import config_of, flow_policy_from, load_checkpoint
from training.errors import TrainingError
from training.posttrain import method_label

#: (row of numpy arrays for one task, world chunk [H, 9], replanner or None) -> training.rollout.RolloutResult
RolloutFn = Callable[[dict[str, Any], np.ndarray, Any], Any]
ToWorld = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (start_q [B,9], local [B,H,9]) -> world

#: The paper's Table 1 columns (key, header).
COLUMNS = [("success", "Succ. (%)"), ("collision", "Coll. (%)"), ("joint_violation", "Joint Viol. (%)"),
           ("smoothness", "Smooth."), ("base_m", "Base (m)"), ("arm_rad", "Arm (rad)")]
#: Execution columns reported beside them (key, header).
EXEC_COLUMNS = [("track_pos_mean_m", "Track pos. mean (m)"), ("track_pos_max_m", "Track pos. max (m)"),
                ("track_joint_mean_rad", "Track joint mean (rad)"), ("track_joint_max_rad", "Track joint max (rad)"),
                ("duration_s", "Exec. time (s)"), ("ref_joint_violation", "Planned joint viol. (%)"),
                ("planned_collision", "Planned coll. (%)"),
                ("reward", "Exec. reward"), ("controller_cpu_s", "Controller CPU (s)"),
                ("ee_pos_error_m", "Final EE error, median (m)"), ("step_std_m", "Planned step std (m)"),
                ("sideways_m", "Planned sideways (m)")]
RATES = ("success", "collision", "joint_violation", "ref_joint_violation", "planned_collision")


@dataclass
class Policy:
    """A loaded policy: ``act_local(batch)`` -> start-relative chunk [B, 50, 9], or, for the
    expert, ``world_chunks(batch)`` -> the dataset's world chunks [B, 50, 9]."""

    name: str
    label: str
    act_local: Callable[[dict[str, torch.Tensor]], torch.Tensor] | None
    world_chunks: Callable[[dict[str, torch.Tensor]], torch.Tensor] | None = None

    @property
    def can_replan(self) -> bool:
        return self.act_local is not None


def expert_policy() -> Policy:
    """The dataset's own chunks (``action``, world frame) as a policy (no replanning)."""
    return Policy("expert", "Expert (dataset)", None, lambda b: b["action"])


def load_policy(path: str | Path, seed: int = 0) -> Policy:
    """A flow checkpoint ("Base Flow") or a post-training checkpoint, rebuilt from the file."""
    blob = load_checkpoint(path)
    gen = torch.Generator().manual_seed(seed)
    if blob["kind"] == "flow":
        flow = flow_policy_from(blob).eval()
        return Policy("base_flow", "Base Flow", lambda b: flow.sample_local(b, generator=gen))
    from training.posttrain.loop import build_method

    name = blob["method"]
    method = build_method(name, config_of(blob), blob)
    for k, m in method.modules().items():
        m.load_state_dict(blob["modules"][k])
        m.eval()
    method.gen.manual_seed(seed)
    t = blob["state"].get("step")
    if t is None or int(t) >= method.cfg.posttrain.total_updates:
        return method_policy(method, name)
    pol = method_policy(method, name, int(t))  # a best checkpoint acts as at its update (its CTF stage)
    return replace(pol, name=f"{name}@{int(t)}", label=f"{pol.label} @ {int(t)}")


def method_policy(method, name: str, t: int | None = None) -> Policy:
    """A post-training method's policy at update ``t`` (None: after training), for checkpoints
    and for the evaluation curves."""

    @torch.no_grad()
    def act(batch: dict[str, torch.Tensor]) -> torch.Tensor:
        a = method.flow.to_local(method.policy_action(batch, t=t), batch["obs_goal"]).float().to(batch["obs_state"].device)
        a[:, 0, :3] = 0.0
        a[:, 0, 3:] = batch["obs_state"].float()
        return a

    return Policy(name, method_label(name), act)


def pose_matrix(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """[4, 4] from a position [3] and a wxyz quaternion [4]."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = matrix_from_quat_wxyz(quat_wxyz), np.asarray(pos, np.float64)
    return T


def target_pose_world(start_q: np.ndarray, obs_goal: np.ndarray) -> np.ndarray:
    """World target tool pose [4, 4] from an observation's goal (robot frame at start_q), for
    batches without the stored target: T_world = T_base(x, y, theta) @ T_goal(pos, quat_wxyz)."""
    obs_goal = np.asarray(obs_goal, np.float64)
    return base_transform(np.asarray(start_q, np.float64)) @ pose_matrix(obs_goal[:3], obs_goal[3:7])


def executed_rollout_fn(runner) -> RolloutFn:
    """Rollouts through ``training.rollout.RolloutRunner`` (the real protocol)."""

    def fn(row: dict[str, Any], q_world: np.ndarray, replan) -> Any:
        target_T = pose_matrix(row["target_pos"], row["target_quat_wxyz"])  # the world target as stored
        res = runner.run(str(row["scene_id"]), q_world, target_T, np.asarray(row["target_goal_points"], np.float64), replan)
        res.episode_id = str(row.get("episode_id", ""))
        return res

    return fn


def default_to_world() -> ToWorld:
    """(start_q [B, 9], local chunk [B, H, 9]) -> world chunk, by ``training.data.transforms``."""
    from training.data.transforms import action_to_world

    return lambda start_q, local: action_to_world(local, start_q[:, :3])


def _rows(batch: dict[str, Any]) -> list[dict[str, Any]]:
    B = len(batch["obs_state"])
    out = []
    for i in range(B):
        out.append({k: (v[i].numpy() if isinstance(v, torch.Tensor) else v[i]) for k, v in batch.items()
                    if isinstance(v, (torch.Tensor, list, tuple)) and len(v) == B})
    return out


def _replanner(policy: Policy, to_world: ToWorld):
    if not policy.can_replan:
        return None

    def replan(batch: dict[str, torch.Tensor], q_now: np.ndarray) -> np.ndarray:
        start = torch.as_tensor(q_now, dtype=torch.float64)[None]
        return to_world(start, policy.act_local(batch).double())[0].numpy()

    return replan


def evaluate_policy(policy: Policy, batches: Iterable[dict[str, Any]], rollout_fn: RolloutFn, to_world: ToWorld,
                    max_tasks: int = 0) -> tuple[dict[str, Any], list[Any]]:
    """(aggregate figures, per-task rollout results) of ``policy`` over the tasks in ``batches``."""
    from training.rollout import aggregate

    results: list[Any] = []
    replan = _replanner(policy, to_world)
    for batch in batches:
        if policy.world_chunks is not None:
            q_world = policy.world_chunks(batch).double().numpy()
        else:
            q_world = to_world(batch["start_q"].double(), policy.act_local(batch).double()).numpy()
        for row, q in zip(_rows(batch), q_world):
            results.append(rollout_fn(row, q, replan))
            if max_tasks and len(results) >= max_tasks:
                return aggregate(results), results
    return aggregate(results), results


def paired_success_difference(a: list[bool], b: list[bool], n_boot: int = 4000, seed: int = 0) -> tuple[float, float, float]:
    """Success of ``a`` minus ``b`` on the same tasks (percentage points) with a 95 % paired
    bootstrap interval over tasks: the comparison the paper's ordering is a claim about."""
    x = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if len(x) == 0:
        return (float("nan"),) * 3
    rng = np.random.default_rng(seed)
    boots = x[rng.integers(0, len(x), size=(n_boot, len(x)))].mean(axis=1)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return 100 * float(x.mean()), 100 * float(lo), 100 * float(hi)


def comparison_table(per_task: dict[tuple[str, str], list[Any]], labels: dict[str, str], splits: tuple[str, ...],
                     reference: str = "base_flow") -> str:
    """Markdown: per method and split, success with its 95 % Wilson interval and the paired
    difference to ``reference`` on the same tasks (bootstrap 95 % interval). Empty without a reference."""
    from training.rollout import wilson_interval

    methods = list(dict.fromkeys(m for m, _ in per_task))
    if reference not in methods:
        return ""
    lines = ["| Method | split | tasks | Succ. (%) [95 % CI] | vs " + labels.get(reference, reference) + " (points) [95 % CI] |",
             "|---|---|---|---|---|"]
    for m in methods:
        for s in splits:
            rs, ref = per_task.get((m, s)), per_task.get((reference, s))
            if not rs:
                continue
            k, n = sum(r.success for r in rs), len(rs)
            lo, hi = wilson_interval(k, n)
            diff = "-"
            if m != reference and ref and [r.episode_id for r in ref] == [r.episode_id for r in rs]:
                d, dlo, dhi = paired_success_difference([r.success for r in rs], [r.success for r in ref])
                diff = f"{d:+.0f} [{dlo:+.0f}, {dhi:+.0f}]"
            lines.append(f"| {labels.get(m, m)} | {s} | {n} | {100 * k / n:.0f} [{lo:.0f}, {hi:.0f}] | {diff} |")
    return "\n".join(lines)


def time_inference(policy: Policy, batch: dict[str, torch.Tensor], repeats: int) -> float:
    """Mean seconds per chunk for one observation (row 0 of ``batch``), after one warm-up call;
    NaN for the expert (its chunks are read, not produced)."""
    if policy.act_local is None:
        return float("nan")
    one = {k: v[:1] for k, v in batch.items() if isinstance(v, torch.Tensor)}
    policy.act_local(one)
    times = []
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        policy.act_local(one)
        times.append(time.perf_counter() - t0)
    return float(np.mean(times))


def _cell(key: str, v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if key in RATES:
        return f"{v:.0f}"
    if key == "smoothness":  # expert chunks ~1e-4 m^2, jittery ones ~0.1: significant digits
        return f"{v:.3g}"
    if key == "duration_s":
        return f"{v:.1f}"
    return f"{v:.3f}" if key.startswith("track") or key.endswith("_s") or key in ("ee_pos_error_m", "step_std_m", "sideways_m") else f"{v:.2f}"


def results_table(results: list[dict[str, Any]], splits: tuple[str, ...], columns=COLUMNS, time_col: bool = True) -> str:
    """Markdown table in the layout of the paper's Table 1 (Table 2 for ``real``): per split the
    six metrics, then time. ``columns=EXEC_COLUMNS, time_col=False`` gives the execution table."""
    head = ["Method"] + [f"{s} {label}" for s in splits for _, label in columns] + (["Time (s)"] if time_col else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cells = [r["label"]]
        for s in splits:
            m = r["splits"].get(s)
            cells += [_cell(key, None if m is None else m.get(key)) for key, _ in columns]
        if time_col:
            cells.append(_cell("time_s", r["time_s"]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_results_csv(results: list[dict[str, Any]], path: str | Path) -> Path:
    """One row per (method, split): every metric at full precision, plus tasks, failures and time."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metric_keys = [k for k, _ in COLUMNS] + [k for k, _ in EXEC_COLUMNS]
    keys = ["method", "label", "split", "tasks"] + metric_keys + ["success_ci95_lo", "success_ci95_hi", "failures", "time_s"]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in results:
            for split, m in r["splits"].items():
                fails = m.get("failures", {})
                w.writerow({"method": r["name"], "label": r["label"], "split": split, "time_s": r["time_s"],
                            "failures": ";".join(f"{k}:{v}" for k, v in fails.items()),
                            "success_ci95_lo": m.get("success_ci95", ("", ""))[0], "success_ci95_hi": m.get("success_ci95", ("", ""))[1],
                            **{k: m.get(k, "") for k in ["tasks"] + metric_keys}})
    return path


def write_rollouts_csv(per_task: dict[tuple[str, str], list[Any]], path: str | Path) -> Path:
    """One row per rollout: which method, split, episode and scene; success and the criteria that failed."""
    path = Path(path)
    keys = ["method", "split", "episode_id", "scene_id", "success", "failures", "ee_pos_error_m", "ee_rot_error_rad",
            "min_clearance_m", "max_curvature_per_m", "track_pos_max_m", "duration_s", "chunks"]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for (method, split), rs in per_task.items():
            for r in rs:
                m = r.metrics
                w.writerow({"method": method, "split": split, "episode_id": r.episode_id, "scene_id": r.scene_id,
                            "success": int(r.success), "failures": ";".join(r.failures),
                            "ee_pos_error_m": f"{m.ee_pos_error_m:.5f}", "ee_rot_error_rad": f"{m.ee_rot_error_rad:.5f}",
                            "min_clearance_m": f"{m.min_clearance_m:.5f}", "max_curvature_per_m": f"{m.max_curvature_per_m:.4f}",
                            "track_pos_max_m": f"{r.tracking['track_pos_max_m']:.5f}", "duration_s": f"{r.duration_s:.2f}",
                            "chunks": len(r.planned)})
    return path
