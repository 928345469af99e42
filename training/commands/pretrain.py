"""``training pretrain``: rectified-flow pretraining of the flow policy on the ``il`` split."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

NAME = "pretrain"
HELP = "pretrain the point-cloud flow policy on the il split"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset directory (manifest.json, stats.json, shards)")
    p.add_argument("--config", default="cpu_small", help="run configuration: a TOML path or a name under pipelines/training/ (cpu_small, cpu_hour, paper)")
    p.add_argument("--out", required=True, help="run directory; the checkpoint is <out>/flow.pt")
    p.add_argument("--resume", action="store_true", help="continue from <out>/flow.pt")
    p.add_argument("--max-steps", type=int, default=None, help="override pretrain.max_steps")
    p.add_argument("--eval-every", type=int, default=None,
                   help="override pretrain.eval_every: validation loss and executed success on seen every N steps (0: off)")
    p.add_argument("--scenes", default=None, help="scene store for the executed success (default: <dataset>/scenes)")
    p.add_argument("--device", default=None, help="override runtime.device: auto (CUDA when present), cpu, cuda, cuda:N")
    p.add_argument("--no-progress", action="store_true", help="log lines instead of a progress bar")


def run(args: argparse.Namespace) -> int:
    import torch

    from training.configs import load_config
    from training.data_source import open_split
    from training.normalization import stats_from_json, streaming_stats
    from training.pretrain import pretrain
    from training.runtime import Runtime

    cfg = load_config(args.config)
    if args.max_steps is not None:
        cfg.pretrain.max_steps = args.max_steps
    if args.eval_every is not None:
        cfg.pretrain.eval_every = args.eval_every
        cfg.pretrain.__post_init__()
    if args.device is not None:
        cfg.runtime.device = args.device
        cfg.runtime.__post_init__()
    rt = Runtime(cfg.runtime)
    torch.manual_seed(cfg.pretrain.seed)
    ds, _ = open_split(args.dataset, "il", cfg.pretrain.batch_size, shuffle=True, seed=cfg.pretrain.seed)
    # the networks' H and G are the dataset's (its manifest dims), not constants of the code
    cfg.model = dataclasses.replace(cfg.model, horizon=int(ds.dims["H"]), goal_points=int(ds.dims["G"]))

    def batches(epoch: int):
        return rt.batches(ds, epoch)

    stats, source = None, None
    if not args.resume:
        frame, per = cfg.model.action_frame, cfg.model.normalization
        # stats.json holds the start frame's per channel; any other needs one pass over il
        stats = stats_from_json(args.dataset, "il") if (frame, per) == ("start", "channel") else None
        source = "stats.json"
        if stats is None:
            stats = streaming_stats(batches(0), frame, per)
            source = f"streaming pass over il at pretrain start, {frame} frame, per {per}"
        std = stats[1] if stats[1].ndim == 1 else stats[1][-1]  # per waypoint: the last waypoint's
        print(f"action statistics from {source}: std{'' if stats[1].ndim == 1 else ' of the last waypoint'} {[round(float(s), 4) for s in std]}")
    hook = _eval_hook(args, cfg) if cfg.pretrain.eval_every else None
    out = pretrain(cfg, batches, args.out, action_stats=stats, stats_source=source or "", resume=args.resume,
                   meta={"dataset": str(Path(args.dataset).resolve()), "config_file": args.config},
                   progress=not args.no_progress, eval_hook=hook, runtime=rt,
                   scene_dir=Path(args.scenes) if args.scenes else Path(args.dataset) / "scenes")
    losses = out["losses"]
    if losses:
        k = max(1, len(losses) // 10)
        print(f"step {out['step']}: loss first {sum(losses[:k]) / k:.2f} -> last {sum(losses[-k:]) / k:.2f}")
    print(f"checkpoint: {out['checkpoint']}")
    if out["curve"]:
        print(f"learning curves: {Path(args.out) / 'curves.png'} ({out['curve']}); best checkpoint {Path(args.out) / 'flow_best.pt'}")
    return 0


def _eval_hook(args, cfg):
    """Validation flow loss on the first ``eval_batches`` seen batches, and the executed success
    of the policy's chunks on the same tasks (``training.rollout``), at every evaluation."""
    import json

    import torch

    from training.data_source import open_split
    from training.errors import TrainingError
    from training.evaluate import Policy, default_to_world, evaluate_policy, executed_rollout_fn
    from training.pretrain import validation_loss_hook
    from training.rollout import RolloutRunner

    manifest = json.loads((Path(args.dataset) / "manifest.json").read_text())
    if "seen" not in manifest["splits"]:
        raise TrainingError(f"pretrain.eval_every needs a seen split in {args.dataset} (has {sorted(manifest['splits'])})")
    pc, ev = cfg.pretrain, cfg.evaluate
    _, seen = open_split(args.dataset, "seen", ev.batch_size, shuffle=False)
    fixed = [b for _, b in zip(range(pc.eval_batches), seen(0))]
    val = validation_loss_hook(fixed, cfg)
    scenes = Path(args.scenes) if args.scenes else Path(args.dataset) / "scenes"
    if not scenes.is_dir():
        print(f"no scene store at {scenes}: curves.png has the validation loss only (nothing is executed)")
        return val
    runner = RolloutRunner.for_dataset(args.dataset, ev, scenes)
    n = sum(len(b["obs_state"]) for b in fixed)
    print(f"every {pc.eval_every} steps: validation loss and executed success on {n} seen tasks")

    def hook(policy, step):
        gen = torch.Generator().manual_seed(ev.seed)  # the same noise at every evaluation
        pol = Policy("base_flow", "Base Flow", lambda b: policy.sample_local(b, generator=gen))
        agg, _ = evaluate_policy(pol, fixed, executed_rollout_fn(runner), default_to_world())
        return {**val(policy, step), "success": agg["success"], "collision": agg["collision"], "base_m": agg["base_m"]}

    return hook
