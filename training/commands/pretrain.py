"""``training pretrain``: rectified-flow pretraining of the flow policy on the ``il`` split."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "pretrain"
HELP = "pretrain the point-cloud flow policy on the il split"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset directory (manifest.json, stats.json, shards)")
    p.add_argument("--config", default="cpu_small", help="run configuration: a TOML path or a name under pipelines/training/ (cpu_small, paper)")
    p.add_argument("--out", required=True, help="run directory; the checkpoint is <out>/flow.pt")
    p.add_argument("--resume", action="store_true", help="continue from <out>/flow.pt")
    p.add_argument("--max-steps", type=int, default=None, help="override pretrain.max_steps")
    p.add_argument("--no-progress", action="store_true", help="log lines instead of a progress bar")


def run(args: argparse.Namespace) -> int:
    import torch

    from training.configs import load_config
    from training.data_source import open_split
    from training.normalization import stats_from_json, streaming_stats
    from training.pretrain import pretrain

    cfg = load_config(args.config)
    if args.max_steps is not None:
        cfg.pretrain.max_steps = args.max_steps
    torch.manual_seed(cfg.pretrain.seed)
    _, batches = open_split(args.dataset, "il", cfg.pretrain.batch_size, shuffle=True, seed=cfg.pretrain.seed)
    stats, source = None, None
    if not args.resume:
        stats = stats_from_json(args.dataset, "il")
        source = "stats.json"
        if stats is None:
            stats, source = streaming_stats(batches(0)), "streaming pass over il at pretrain start"
        print(f"action_local statistics from {source}: std {[round(float(s), 4) for s in stats[1]]}")
    out = pretrain(cfg, batches, args.out, action_stats=stats, stats_source=source or "", resume=args.resume,
                   meta={"dataset": str(Path(args.dataset).resolve()), "config_file": args.config},
                   progress=not args.no_progress)
    losses = out["losses"]
    if losses:
        k = max(1, len(losses) // 10)
        print(f"step {out['step']}: loss first {sum(losses[:k]) / k:.2f} -> last {sum(losses[-k:]) / k:.2f}")
    print(f"checkpoint: {out['checkpoint']}")
    return 0
