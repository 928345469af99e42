"""``datagen stats``: what is in a dataset, computed from its rows (not its manifest), so it
also describes a dataset whose manifest is missing or stale."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa

from datagen.dataset.layout import MANIFEST_PATH, SPLITS
from datagen.dataset.reader import load_manifest, open_parquet, read_table, shard_files
from datagen.dataset.schema import metric_columns
from datagen.errors import DatagenError
from datagen.rewards_norm import REWARD_KEYS

METRICS = tuple(metric_columns(numeric_only=True))  # the flag in_collision is counted, not distributed
REWARDS = [f"reward_{k}_raw" for k in REWARD_KEYS] + ["reward"]
_OLD_JL = "joint_limit_violation"  # the column's name before format 1.3.0
_COLUMNS = ["split", "scene_id", "quality", "defects", "success", "in_collision", "planner_status", "planner_mode",
            "planner_relaxation", "planner_iterations", "planner_solve_time_s", *METRICS, *REWARDS]


def _dist(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {"count": 0}
    p = np.quantile(x, [0.5, 0.9, 0.99])
    return {"count": int(x.size), "mean": float(x.mean()), "std": float(x.std()), "min": float(x.min()),
            "p50": float(p[0]), "p90": float(p[1]), "p99": float(p[2]), "max": float(x.max())}


def load_rows(root: Path) -> pa.Table:
    """The summary columns of every shard (small: no tensors)."""
    root = Path(root)
    if not root.is_dir():
        raise DatagenError(f"{root} is not a dataset directory")
    if (root / MANIFEST_PATH).exists():  # none: an unfinished dataset, described from its shards
        load_manifest(root)  # but a damaged one is an error, not "finished"
    shards = shard_files(root)
    if not shards:
        raise DatagenError(f"{root} is not a dataset: no shards under data/<split>/")
    tables = []
    for p in (p for ps in shards.values() for p in ps):
        names = set(open_parquet(p).schema_arrow.names)
        t = read_table(p, [c for c in _COLUMNS if c in names] + ([_OLD_JL] if _OLD_JL in names else []))
        if _OLD_JL in names and "joint_limit_violation_rad" not in names:  # written before 1.3.0 (same values, rad)
            t = t.append_column("joint_limit_violation_rad", t.column(_OLD_JL))
        if "planner_relaxation" not in names:  # written before the column existed
            t = t.append_column("planner_relaxation", pa.array(["unknown"] * t.num_rows))
        tables.append(t.select(_COLUMNS))
    return pa.concat_tables(tables)


def summarize(root: Path) -> dict:
    """Counts by split, quality and defect; reward, planner and metric distributions."""
    t = load_rows(root)
    cols = {c: t.column(c).to_numpy(zero_copy_only=False) if c != "defects" else t.column(c).to_pylist() for c in _COLUMNS}
    out = {"dataset": str(root), "finished": (Path(root) / MANIFEST_PATH).exists(), "rows": t.num_rows, "splits": {},
           "warnings": []}
    for split in SPLITS:
        sel = cols["split"] == split
        if not sel.any():
            continue
        defects = Counter(d for ds, s in zip(cols["defects"], sel) if s for d in ds)
        out["splits"][split] = {
            "rows": int(sel.sum()),
            "quality": dict(sorted(Counter(cols["quality"][sel].tolist()).items())),
            "defects": dict(sorted(defects.items())),
            "success_rate": float(cols["success"][sel].mean()),
            "collision_rate": float(cols["in_collision"][sel].mean()),
            "suboptimal_defects": _suboptimal_defects(cols, sel),
            "planner": {"status": dict(Counter(cols["planner_status"][sel].tolist()).most_common()),
                        "mode": dict(sorted(Counter(cols["planner_mode"][sel].tolist()).items())),
                        "relaxation": dict(sorted(Counter(cols["planner_relaxation"][sel & (cols["quality"] == "suboptimal")]
                                                          .tolist()).items())),
                        "iterations": _dist(cols["planner_iterations"][sel]),
                        "solve_time_s": _dist(cols["planner_solve_time_s"][sel])},
            "rewards": {c: _dist(cols[c][sel]) for c in REWARDS},
            "metrics": {c: _dist(cols[c][sel]) for c in METRICS},
            "scenes": dict(sorted(Counter(cols["scene_id"][sel].tolist()).items())),
        }
    rl = out["splits"].get("rl")
    if rl:  # a constant component teaches the critic nothing (its normalized value is 0 everywhere)
        for c in REWARDS[:-1]:
            if not rl["rewards"][c]["std"] > 0:
                out["warnings"].append(f"{c} is constant over the rl split (sigma 0): the critic learns nothing from it")
    return out


def _suboptimal_defects(cols: dict, sel: np.ndarray) -> dict:
    """Per defect: suboptimal rows that show it, and their share of the split's suboptimal
    rows (a row with several defects counts once for each); ``none``: rows with no defect."""
    rows = [ds for ds, s, q in zip(cols["defects"], sel, cols["quality"]) if s and q == "suboptimal"]
    n = len(rows)
    counts = Counter(d for ds in rows for d in ds)
    counts["none"] = sum(1 for ds in rows if not ds)
    return {"rows": n, "counts": dict(sorted(counts.items())),
            "share": {k: v / n for k, v in sorted(counts.items())} if n else {}}


def format_summary(s: dict) -> str:
    """The human-readable report."""
    lines = [f"{s['dataset']}: {s['rows']} rows{'' if s['finished'] else ' (unfinished: no manifest.json)'}"]
    for split, e in s["splits"].items():
        q = ", ".join(f"{k} {v}" for k, v in e["quality"].items())
        d = ", ".join(f"{k} {v}" for k, v in e["defects"].items()) or "none"
        st = e["planner"]["solve_time_s"]
        it = e["planner"]["iterations"]
        sd = e["suboptimal_defects"]
        lines += [f"\n[{split}] {e['rows']} rows in {len(e['scenes'])} scenes: {q}; defects: {d}"]
        if sd["rows"]:
            lines.append(f"  suboptimal rows by defect ({sd['rows']}): "
                         + ", ".join(f"{k} {v} ({sd['share'][k]:.0%})" for k, v in sd["counts"].items()))
            lines.append("  suboptimal rows by relaxation: " + ", ".join(f"{k} {v}" for k, v in e["planner"]["relaxation"].items()))
        lines += [
                  f"  success {e['success_rate']:.1%}, collision {e['collision_rate']:.1%}",
                  f"  planner status: " + ", ".join(f"{k} {v}" for k, v in e["planner"]["status"].items()),
                  f"  solve time s: p50 {st['p50']:.3g}, p90 {st['p90']:.3g}, p99 {st['p99']:.3g}, max {st['max']:.3g}",
                  f"  iterations: p50 {it['p50']:.0f}, p90 {it['p90']:.0f}, max {it['max']:.0f}",
                  "  " + "component".ljust(22) + "mean".rjust(11) + "std".rjust(11) + "min".rjust(11) + "max".rjust(11)]
        for k, v in {**e["rewards"], **e["metrics"]}.items():
            lines.append("  " + k.ljust(22) + "".join(f"{v[x]:11.4g}" for x in ("mean", "std", "min", "max")))
    lines += [f"\nwarning: {w}" for w in s.get("warnings", [])]
    return "\n".join(lines)


def plot_reward_coverage(t: pa.Table, out_dir: Path, plt) -> list[Path]:
    """Value coverage: per split, one figure per raw reward component and the normalized
    total, its distribution by quality (left) and by defect (right; a row with several
    defects is in each of their histograms). A component the critic cannot learn from
    shows as one spike; a defect whose rows sit where the high-quality ones do is a
    contrast the reward does not see. -> ``rewards_<split>_<column>.png``."""
    split = t.column("split").to_numpy(zero_copy_only=False)
    quality = t.column("quality").to_numpy(zero_copy_only=False)
    defects = t.column("defects").to_pylist()
    written = []
    for s in SPLITS:
        sel = split == s
        if not sel.any():
            continue
        ds = [d for d, k in zip(defects, sel) if k]
        kinds = sorted({d for row in ds for d in row})
        q = quality[sel]
        for c in REWARDS:
            x = t.column(c).to_numpy(zero_copy_only=False).astype(np.float64)[sel]
            lo, hi = float(x.min()), float(x.max())
            bins = np.linspace(lo, hi if hi > lo else lo + 1e-12, 41)
            fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
            for name in ("high", "suboptimal"):
                if (q == name).any():
                    a.hist(x[q == name], bins=bins, alpha=0.55, label=f"{name} ({int((q == name).sum())})")
            a.set_title(f"{s}: {c} by quality (sigma {x.std():.3g})"), a.set_xlabel(c), a.set_ylabel("rows"), a.legend()
            if (q == "high").any():
                b.hist(x[q == "high"], bins=bins, histtype="step", color="k", label="high (no defect)")
            for d in kinds:
                m = np.array([d in row for row in ds])
                b.hist(x[m], bins=bins, histtype="step", linewidth=1.5, label=f"{d} ({int(m.sum())})")
            b.set_title(f"{s}: {c} by defect"), b.set_xlabel(c), b.legend(fontsize=7)
            for ax in (a, b):  # log counts: a few defect rows stay visible beside the high-quality spike
                ax.set_yscale("log")
            fig.tight_layout()
            path = out_dir / f"rewards_{s}_{c}.png"
            fig.savefig(path, dpi=80)
            plt.close(fig)
            written.append(path)
    return written


def plot_summary(root: Path, out_dir: Path) -> list[Path]:
    """PNG histograms (solve time, iterations, rewards, metrics), the reward coverage by
    quality and defect per split (``plot_reward_coverage``) and a per-scene bar chart."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = load_rows(root)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    split = t.column("split").to_numpy(zero_copy_only=False)
    written = []
    for c in ["planner_solve_time_s", "planner_iterations", *REWARDS, *METRICS]:
        x = t.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
        fig, ax = plt.subplots(figsize=(6, 4))
        for s in SPLITS:
            if (split == s).any():
                ax.hist(x[split == s], bins=40, alpha=0.5, label=s)
        ax.set_xlabel(c), ax.set_ylabel("rows"), ax.legend()
        fig.tight_layout()
        fig.savefig(out_dir / f"hist_{c}.png", dpi=80)
        plt.close(fig)
        written.append(out_dir / f"hist_{c}.png")
    written += plot_reward_coverage(t, out_dir, plt)
    scenes = t.column("scene_id").to_numpy(zero_copy_only=False)
    quality = t.column("quality").to_numpy(zero_copy_only=False)
    ids = sorted(set(scenes.tolist()))
    fig, ax = plt.subplots(figsize=(max(6, 0.3 * len(ids)), 4))
    bottom = np.zeros(len(ids))
    for q in ("high", "suboptimal"):
        h = np.array([np.sum((scenes == i) & (quality == q)) for i in ids])
        ax.bar(ids, h, bottom=bottom, label=q)
        bottom += h
    ax.set_ylabel("rows"), ax.legend(), ax.tick_params(axis="x", rotation=90)
    fig.tight_layout()
    fig.savefig(out_dir / "scenes.png", dpi=80)
    plt.close(fig)
    return written + [out_dir / "scenes.png"]
