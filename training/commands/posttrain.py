"""``training posttrain``: Algorithm 1 (and variants) or an action-space baseline on ``rl``."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "posttrain"
HELP = "offline RL post-training (RLMM-Flow and baselines) on the rl split"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from training.posttrain import METHODS

    p.add_argument("dataset", help="dataset directory")
    p.add_argument("--flow", required=True, help="pretrained flow checkpoint (flow.pt)")
    p.add_argument("--method", nargs="+", default=["rlmm_flow"], choices=sorted(METHODS) + ["all"],
                   help="method(s) to run; 'all' runs the six of the paper's table")
    p.add_argument("--config", default="cpu_small", help="run configuration: a TOML path or a name under pipelines/training/ (cpu_small, cpu_hour, paper)")
    p.add_argument("--out", required=True, help="run directory: <out>/<method>.pt, eval curve CSV/PNG")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--total-updates", type=int, default=None, help="override posttrain.total_updates")
    p.add_argument("--scenes", default=None, help="scene store for the executed evaluation curves (default: <dataset>/scenes)")
    p.add_argument("--device", default=None, help="override runtime.device: auto (CUDA when present), cpu, cuda, cuda:N")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    import torch

    from training.configs import load_config
    from training.data_source import open_split
    from training.posttrain import METHODS
    from training.posttrain.curve import executed_eval_hook, plot_curves, q_reward_hook
    from training.posttrain.loop import posttrain
    from training.runtime import Runtime

    cfg = load_config(args.config)
    if args.total_updates is not None:  # keep N_pre and t_cf at the config's fractions of T (20 % / 50 %)
        pc0 = cfg.posttrain
        frac = args.total_updates / pc0.total_updates
        pc0.warmup_updates, pc0.t_cf = round(pc0.warmup_updates * frac), round(pc0.t_cf * frac)
        pc0.eval_every = max(1, min(pc0.eval_every, args.total_updates // 2))
        pc0.total_updates = args.total_updates
        pc0.__post_init__()
        print(f"T = {pc0.total_updates}, N_pre = {pc0.warmup_updates}, t_cf = {pc0.t_cf}, eval every {pc0.eval_every}")
    if args.device is not None:
        cfg.runtime.device = args.device
        cfg.runtime.__post_init__()
    rt = Runtime(cfg.runtime)
    pc = cfg.posttrain
    methods = list(METHODS) if "all" in args.method else args.method
    rl, _ = open_split(args.dataset, "rl", pc.batch_size, shuffle=True, seed=pc.seed)

    def batches(epoch: int):
        return rt.batches(rl, epoch)

    _, seen = open_split(args.dataset, "seen", pc.batch_size, shuffle=False)
    held_out = [b for _, b in zip(range(pc.eval_batches), seen(0))]  # fixed held-out seen batches
    scenes = Path(args.scenes) if args.scenes else Path(args.dataset) / "scenes"
    if scenes.is_dir():
        from training.rollout import RolloutRunner

        runner = RolloutRunner.for_dataset(args.dataset, cfg.evaluate, scenes)
        hook = executed_eval_hook(runner, held_out)
        print(f"evaluation curves: executed rollouts of {sum(len(b['obs_state']) for b in held_out)} seen tasks every {pc.eval_every} updates")
    else:
        hook = q_reward_hook(held_out)
        print(f"no scene store at {scenes}: the evaluation curve is the critic's own estimate (nothing is executed)")
    curves = {}
    for name in methods:
        torch.manual_seed(pc.seed)
        out = posttrain(name, cfg, args.flow, batches, args.out, eval_hook=hook, resume=args.resume, runtime=rt,
                        scene_dir=scenes if scenes.is_dir() else None, progress=not args.no_progress, meta={"dataset": str(Path(args.dataset).resolve())})
        curves[name] = out["curve"]
        print(f"{name}: checkpoint {out['checkpoint']}, eval curve {out['curve']}")
    # every method of this run on one plot; not "curves.png", which is pretrain's when both share --out
    png = plot_curves(curves, Path(args.out) / "eval_curves.png", "Post-training: executed evaluation per method")
    print(f"evaluation curves: {png}")
    return 0
