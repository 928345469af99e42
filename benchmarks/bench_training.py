"""Training benchmarks on the CPU: steps per second and inference time per action chunk.

    PYTHONPATH=. python benchmarks/bench_training.py [--threads 1] [--steps 10]

Synthetic batches of the exact training-batch shape (N = 2816 = 512 robot + 256 target + 2048
scene points); model sizes from pipelines/training/{cpu_small,paper}.toml. Measures:
  * pretrain optimizer steps / s (cpu_small, batch 16);
  * RLMM-Flow post-training updates / s (stage 2: Q^A + Q^W + pi^W, two 20-step decodes);
  * inference time per chunk, batch 1: Base Flow (encode + 20 Euler steps) and RLMM-Flow
    (+ steering network), for both configurations.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.training.conftest import make_batch  # noqa: E402
from training.configs import load_config  # noqa: E402
from training.models.flow_policy import FlowPolicy, logit_normal_time  # noqa: E402
from training.posttrain.rlmm_flow import LatentSteeringMethod  # noqa: E402

N_POINTS = (512, 256, 2048)


def timed(fn, repeats: int) -> list[float]:
    fn()  # warm-up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, N = {sum(N_POINTS)} points")
    for name in ("cpu_small", "paper"):
        cfg = load_config(name)
        flow = FlowPolicy(cfg.model, torch.zeros(9), torch.ones(9))
        n_par = sum(p.numel() for p in flow.parameters()) / 1e6
        one = make_batch(1, N_POINTS, seed=1)
        with torch.no_grad():
            t_flow = timed(lambda: flow.sample_local(one), args.repeats)
        method = LatentSteeringMethod(cfg, flow, warmup=True, ctf=True, shared_latent=False)
        t_rlmm = timed(lambda: method.policy_action(one), args.repeats)
        print(f"[{name}] flow {n_par:.2f} M params | inference per chunk (batch 1): "
              f"Base Flow median {statistics.median(t_flow):.4f} s, RLMM-Flow median {statistics.median(t_rlmm):.4f} s")
        if name != "cpu_small":
            continue
        B = cfg.pretrain.batch_size
        flow = FlowPolicy(cfg.model, torch.zeros(9), torch.ones(9))  # the one above was frozen by the method
        batch = make_batch(B, N_POINTS, seed=2)
        opt = torch.optim.Adam(flow.parameters(), lr=cfg.pretrain.lr, foreach=True)

        def pre_step():
            feat = flow.encode(batch)
            a1 = flow.normalize(batch["action_local"])
            loss = flow.flow_loss(feat, a1, torch.randn_like(a1), logit_normal_time(B, -1.2, 1.2)).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

        t_pre = timed(pre_step, args.steps)
        print(f"[{name}] pretrain batch {B}: {1 / statistics.median(t_pre):.2f} steps/s (median {statistics.median(t_pre):.3f} s/step)")
        rl = make_batch(cfg.posttrain.batch_size, N_POINTS, seed=3)
        method = LatentSteeringMethod(cfg, FlowPolicy(cfg.model, torch.zeros(9), torch.ones(9)),
                                      warmup=True, ctf=True, shared_latent=False)
        t_warm = timed(lambda: method.update(rl, 1), args.steps)
        t_rl = timed(lambda: method.update(rl, cfg.posttrain.total_updates), args.steps)
        print(f"[{name}] posttrain batch {cfg.posttrain.batch_size}: warm-up {1 / statistics.median(t_warm):.2f} upd/s, "
              f"stage 2 {1 / statistics.median(t_rl):.2f} upd/s")


if __name__ == "__main__":
    main()
