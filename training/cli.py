"""``training``: flow-policy pretraining, latent-steering post-training and evaluation."""

from __future__ import annotations

from rlmm_core.cli import main_for

COMMANDS = {
    "pretrain": ("training.commands.pretrain", "pretrain the point-cloud flow policy on the il split"),
    "posttrain": ("training.commands.posttrain", "offline RL post-training (RLMM-Flow and baselines) on the rl split"),
    "evaluate": ("training.commands.evaluate", "evaluate policies on the seen and unseen splits"),
}


def main(argv=None) -> int:
    return main_for("training", "RLMM-Flow training on generated datasets", COMMANDS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
