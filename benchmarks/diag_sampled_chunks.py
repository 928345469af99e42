"""Where a flow checkpoint's sampled chunks end, before any execution.

For each split given: the median and largest final end-effector error of (a) the one-step
clean-chunk prediction at the flow times of ``--times`` (by default 0, 0.5, 0.9 and 0.95, where the
last of the sampler's 20 Euler steps asks the network, and where a data head's sample ends) and
(b) chunks sampled with the policy's Euler sampler,
the share of sampled chunks within Appendix B's 4 cm, their sideways base motion
(``planner.quality.sideways_m``), and the expert's chunks for reference. Quick (one batch per split,
no rollouts), so it is what the issue-20 probes report as "planned EE"; the executed figures are
``training evaluate``'s.

    PYTHONPATH=. python benchmarks/diag_sampled_chunks.py RUN/flow.pt DATASET --splits il seen
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("dataset")
    ap.add_argument("--splits", nargs="+", default=["il", "seen"])
    ap.add_argument("--max-rows", type=int, default=256, help="rows per split (first rows of its shards)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--times", type=float, nargs="+", default=[0.0, 0.5, 0.9, 0.95],
                    help="flow times of the one-step clean-chunk predictions, each in [0, 1)")
    args = ap.parse_args(argv)
    if any(not 0.0 <= t < 1.0 for t in args.times):
        ap.error(f"--times must lie in [0, 1), got {args.times}")

    from planner.quality import sideways_m
    from planner.robot.kinematics import tool_pose
    from planner.robot.model import load_robot
    from training.checkpoint import flow_policy_from, load_checkpoint
    from training.data.loader import ShardDataset

    robot = load_robot()
    policy = flow_policy_from(load_checkpoint(args.checkpoint)).eval()
    for split in args.splits:
        b = next(iter(ShardDataset(args.dataset, split, batch_size=args.max_rows)))
        goal = b["obs_goal"]

        def ee(a_local: torch.Tensor) -> np.ndarray:
            return np.linalg.norm(tool_pose(robot, a_local[:, -1].double().numpy())[:, :3, 3] - goal[:, :3].double().numpy(), axis=1)

        with torch.no_grad():
            feat = policy.encode(b)
            a1 = policy.target(b)
            a0 = torch.randn(a1.shape, generator=torch.Generator().manual_seed(args.seed))
            one_step = []
            for t in args.times:
                tt = torch.full((a1.shape[0],), t)
                _, a1_hat = policy.predict(feat, (1 - t) * a0 + t * a1, tt)
                e_t = ee(policy.to_local(a1_hat, goal))
                one_step.append(f"t={t:g}: {np.median(e_t):.3f} (max {e_t.max():.3f}) m")
            sampled = policy.sample_local(b, generator=torch.Generator().manual_seed(args.seed))
        e, e_exp = ee(sampled), ee(b["action_local"])
        side = [sideways_m(c) for c in sampled.double().numpy()]
        side_exp = [sideways_m(c) for c in b["action_local"].double().numpy()]
        print(f"{split} ({len(e)} rows): one-step clean chunk, final EE median {', '.join(one_step)} | sampled: "
              f"final EE median {np.median(e):.3f} (max {e.max():.3f}) m, < 4 cm {100 * np.mean(e < 0.04):.0f} %, sideways median "
              f"{np.median(side):.2f} m | expert: {np.median(e_exp):.4f} m, sideways {np.median(side_exp):.3f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
