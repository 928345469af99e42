"""``training evaluate``: the paper's metrics for each policy on the seen / unseen splits."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "evaluate"
HELP = "evaluate policies on the seen and unseen splits"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset directory")
    p.add_argument("checkpoints", nargs="+", help="flow.pt and / or post-training checkpoints")
    p.add_argument("--scenes", default=None, help="scene store directory (default: <dataset>/scenes)")
    p.add_argument("--config", default="cpu_small", help="[evaluate] settings: a TOML path or a name under pipelines/training/")
    p.add_argument("--out", required=True, help="writes results.md and results.csv here")
    p.add_argument("--max-tasks", type=int, default=None, help="override evaluate.max_tasks")


def run(args: argparse.Namespace) -> int:
    import torch

    from training.configs import load_config
    from training.data_source import open_split, with_scene_ids
    from training.evaluate import (default_to_world, evaluate_policy, load_policy, planner_metric_fn, results_table, time_inference,
                                   write_results_csv)

    cfg = load_config(args.config).evaluate
    max_tasks = cfg.max_tasks if args.max_tasks is None else args.max_tasks
    metric_fn = planner_metric_fn(args.scenes or Path(args.dataset) / "scenes")
    policies = [load_policy(c, cfg.seed) for c in args.checkpoints]
    sources = {}
    for split in cfg.splits:
        ds, b = open_split(args.dataset, split, cfg.batch_size, shuffle=False)
        sources[split] = with_scene_ids(ds, b)
    results = []
    for pol in policies:
        torch.manual_seed(cfg.seed)
        first = next(iter(sources[cfg.splits[0]](0)))
        row = {"name": pol.name, "label": pol.label, "splits": {}, "time_s": time_inference(pol, first, cfg.timing_repeats)}
        for split, src in sources.items():
            row["splits"][split] = evaluate_policy(pol, src(0), metric_fn,
                                                   default_to_world(), max_tasks)
        results.append(row)
    table = results_table(results, tuple(cfg.splits))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(table + "\n")
    write_results_csv(results, out / "results.csv")
    print(table)
    print(f"written: {out / 'results.md'}, {out / 'results.csv'}")
    return 0
