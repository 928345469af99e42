"""Where one pretraining step's time goes, on a real dataset, and what the CPU choices cost.

    PYTHONPATH=. python benchmarks/bench_pretrain_step.py DATASET [--config cpu_small] [--steps 30]

For each variant (torch threads, bf16 autocast, DataLoader workers) it runs ``--steps`` optimizer
steps of the real loop's pieces on the dataset's ``il`` split and prints the median time of:
loading a batch, the encoder forward, the flow forward + loss, backward, the optimizer step,
and the whole step. The machine's load average is printed with it: the figures are only
comparable within one run.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from training.configs import load_config  # noqa: E402
from training.data_source import open_split  # noqa: E402
from training.models.flow_policy import FlowPolicy, logit_normal_time  # noqa: E402
from training.normalization import stats_from_json  # noqa: E402


def run_variant(args, cfg, threads: int, bf16: bool, workers: int) -> dict[str, float]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    ds, _ = open_split(args.dataset, "il", cfg.pretrain.batch_size, shuffle=True)
    stats = stats_from_json(args.dataset, "il")
    mean, std = (torch.zeros(9), torch.ones(9)) if stats is None else (torch.as_tensor(stats[0]), torch.as_tensor(stats[1]))
    policy = FlowPolicy(cfg.model, mean, std).train()
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.pretrain.lr, foreach=True)
    if workers:
        from torch.utils.data import DataLoader

        source = DataLoader(ds, batch_size=None, num_workers=workers, persistent_workers=True)
    else:
        source = ds
    parts: dict[str, list[float]] = {k: [] for k in ("load", "encode", "flow", "backward", "optim", "step")}
    it, epoch, done = iter(source), 0, 0
    while done < args.steps + 3:
        t0 = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            epoch += 1
            ds.set_epoch(epoch)
            it = iter(source)
            continue
        t1 = time.perf_counter()
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with ctx:
            feat = policy.encode(batch)
            t2 = time.perf_counter()
            a1 = policy.normalize(batch["action_local"].float())
            a0 = torch.randn_like(a1)
            t = logit_normal_time(a1.shape[0], cfg.pretrain.time_mu, cfg.pretrain.time_sigma)
            loss = policy.flow_loss(feat, a1, a0, t).float().mean()
        t3 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t4 = time.perf_counter()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        opt.step()
        t5 = time.perf_counter()
        done += 1
        if done > 3:  # warm-up steps are not counted
            for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t5 - t0)):
                parts[k].append(v)
    return {k: statistics.median(v) for k, v in parts.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--config", default="cpu_small")
    ap.add_argument("--steps", type=int, default=30)
    args = ap.parse_args()
    cfg = load_config(args.config)
    print(f"torch {torch.__version__}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start; "
          f"config {args.config}, batch {cfg.pretrain.batch_size}")
    variants = [(1, False, 0), (2, False, 0), (2, True, 0), (1, False, 1)]
    print("| threads | bf16 autocast | loader workers | load | encode | flow + loss | backward | optimizer | step (s) | steps/s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for threads, bf16, workers in variants:
        r = run_variant(args, cfg, threads, bf16, workers)
        print(f"| {threads} | {'yes' if bf16 else 'no'} | {workers} | " + " | ".join(f"{r[k]:.3f}" for k in
              ("load", "encode", "flow", "backward", "optim", "step")) + f" | {1 / r['step']:.2f} |", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
