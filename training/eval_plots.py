"""Pictures of an evaluation: rates per method and split, and a few rollouts drawn from above."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_rates(results: list[dict[str, Any]], splits: tuple[str, ...], path: str | Path) -> Path:
    """Success and collision rates (%) per method, one group of bars per split."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=110, sharey=True)
    width = 0.8 / max(len(results), 1)
    x = np.arange(len(splits))
    for ax, key, title in ((axes[0], "success", "Success (%)"), (axes[1], "collision", "Collision (%)")):
        for i, r in enumerate(results):
            vals = [r["splits"].get(s, {}).get(key, np.nan) for s in splits]
            n = [r["splits"].get(s, {}).get("tasks", 0) for s in splits]
            bars = ax.bar(x + i * width - 0.4 + width / 2, vals, width, label=r["label"])
            for b, v, k in zip(bars, vals, n):
                if np.isfinite(v):
                    ax.text(b.get_x() + b.get_width() / 2, v + 1, f"{v:.0f}\n(n={k})", ha="center", fontsize=7)
        ax.set_xticks(x, splits)
        ax.set_title(title + " of executed rollouts")
        ax.set_ylim(0, 115)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_rollouts(runner, picks: list[tuple[str, str, Any]], path: str | Path, cols: int = 3) -> Path:
    """Top views of rollouts ``(method label, split, RolloutResult)``: the scene's pieces, the
    planned chunk's base path (dashed, waypoints dotted) and the executed base path."""
    from planner.render import _scene_boxes_xy
    from matplotlib.patches import Rectangle

    plt = _plt()
    n = max(len(picks), 1)
    cols = min(cols, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), dpi=110, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (label, split, r) in zip(axes.ravel(), picks):
        ax.axis("on")
        sc, _ = runner.scene(r.scene_id)
        for x0, y0, x1, y1, z0, z1 in _scene_boxes_xy(sc):
            if z0 <= 1.8:
                ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.55" if z1 > 1.5 else "0.82", lw=0))
        for k, p in enumerate(r.planned):
            ax.plot(p[:, 0], p[:, 1], "--", c="tab:orange", lw=1, label="planned chunk" if k == 0 else None)
            ax.plot(p[:, 0], p[:, 1], ".", c="tab:orange", ms=2)
        q = r.executed
        ax.plot(q[:, 0], q[:, 1], "-", c="tab:blue", lw=1.4, label="executed")
        ax.plot(*q[0, :2], "o", c="tab:green", ms=5)
        ax.plot(*q[-1, :2], "s", c="tab:red", ms=5)
        pad = 1.0
        lo, hi = np.minimum(q[:, :2].min(0), np.min([p[:, :2].min(0) for p in r.planned], axis=0)) - pad, \
            np.maximum(q[:, :2].max(0), np.max([p[:, :2].max(0) for p in r.planned], axis=0)) + pad
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        verdict = "success" if r.success else "fail: " + ",".join(r.failures)
        ax.set_title(f"{label} / {split} / {r.episode_id or r.scene_id}\n{verdict}; "
                     f"track max {100 * r.tracking['track_pos_max_m']:.1f} cm", fontsize=8)
        ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
