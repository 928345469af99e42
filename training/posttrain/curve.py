"""Evaluation curves during post-training: CSV log and PNG plot.

The paper records evaluation reward every 5,000 updates on the held-out seen split. A hook is
a callable ``(method, t) -> float | dict``. ``executed_eval_hook`` is the real protocol: the
current policy's chunks for a fixed subset of seen tasks are executed by the tracking
controller and scored (``training.rollout``), giving the success rate and the normalized
Appendix A reward of the executed chunks, comparable across methods; the critic's own
estimate (``q_reward_hook``: mean Q^A of the policy's action) is logged beside them as
``critic_q``, and labelled as what it is. Without a scene store only the critic's estimate
can be computed, and the plot says so.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

EvalHook = Callable[[object, int], "float | dict[str, float]"]


def q_reward_hook(batches: Sequence[dict[str, torch.Tensor]]) -> EvalHook:
    """Mean over ``batches`` (held-out seen split) of mean Q^A(s, policy action)."""
    fixed = list(batches)

    def hook(method, t: int) -> float:
        if not fixed:
            return float("nan")
        return sum(method.eval_q(b, t) for b in fixed) / len(fixed)

    return hook


def executed_eval_hook(runner, batches: Sequence[dict[str, torch.Tensor]]) -> EvalHook:
    """Executed rollouts of the policy at update t on the fixed ``batches`` of seen tasks:
    ``{"eval_reward": mean normalized reward of the executed chunks, "success": %, "collision": %,
    "critic_q": the critic's estimate}``."""
    fixed = list(batches)
    q_hook = q_reward_hook(fixed)

    def hook(method, t: int) -> dict[str, float]:
        from training.evaluate import default_to_world, evaluate_policy, executed_rollout_fn, method_policy

        agg, _ = evaluate_policy(method_policy(method, "current", t), fixed, executed_rollout_fn(runner), default_to_world())
        return {"eval_reward": agg["reward"], "success": agg["success"], "collision": agg["collision"],
                "critic_q": q_hook(method, t)}

    return hook


class RewardCurve:
    """Rows (step, eval_reward, extra logs) appended to ``csv_path`` as they come (resumable)."""

    def __init__(self, csv_path: str | Path):
        self.path = Path(csv_path)
        self.rows: list[dict[str, float]] = []
        if self.path.is_file():
            with self.path.open() as fh:
                self.rows = [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(fh)]

    def record(self, step: int, eval_reward: float, **extra: float) -> None:
        self.rows = [r for r in self.rows if r["step"] < step]  # a resumed run rewrites its future
        self.rows.append({"step": float(step), "eval_reward": float(eval_reward), **{k: float(v) for k, v in extra.items()}})
        keys = ["step", "eval_reward"] + sorted({k for r in self.rows for k in r} - {"step", "eval_reward"})
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            for r in self.rows:
                w.writerow({k: (int(r[k]) if k == "step" else r.get(k, "")) for k in keys})


def plot_curves(csv_paths: dict[str, str | Path], png_path: str | Path, title: str = "Evaluation") -> Path:
    """One line per method (label -> CSV written by ``RewardCurve``) into a PNG: executed
    success and reward when the curves have them, and the critic's estimate beside them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {label: RewardCurve(path).rows for label, path in csv_paths.items()}
    executed = any("success" in r for rows in curves.values() for r in rows)
    panels = ([("success", "success of executed chunks (%)"), ("eval_reward", "normalized reward of executed chunks"),
               ("critic_q", "critic's estimate: mean $Q^A$ (not comparable across methods)")] if executed
              else [("eval_reward", "critic's estimate: mean $Q^A$ on seen (no scene store: nothing executed)")])
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), dpi=110, squeeze=False)
    for ax, (key, ylabel) in zip(axes[0], panels):
        for label, rows in curves.items():
            pts = [(r["step"], r[key]) for r in rows if key in r]
            if pts:
                ax.plot(*zip(*pts), marker="o", ms=3, label=label)
        ax.set_xlabel("update")
        ax.set_ylabel(ylabel, fontsize=8)
        ax.grid(alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path)
    plt.close(fig)
    return png_path
