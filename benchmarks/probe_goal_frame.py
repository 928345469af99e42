"""How predictable is the end of a chunk from the goal, per policy frame and training-set size?

A probe for issue 20, not a policy: an MLP from the goal observation and arm state (no scene) to
the chunk's *last* waypoint, trained on ``il`` and scored on held-out ``seen`` / ``unseen`` tasks by
the end-effector error of that waypoint (forward kinematics of the robot file against the target,
the quantity Appendix B's 4 cm tolerance judges). It isolates how hard the goal -> end-pose map is
to learn in each frame of ``model.action_frame`` (training/models/goal_frame.py), and how the error
falls with more rows. Prints one line per frame and size:

    PYTHONPATH=. taskset -c 1 python benchmarks/probe_goal_frame.py DATASET --sizes 180,360,720
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from planner.robot.kinematics import tool_pose
from planner.robot.model import load_robot
from training.data.loader import ShardDataset
from training.models.goal_frame import GoalFrame

COLUMNS = ["obs_state", "obs_goal_pos", "obs_goal_quat_wxyz", "obs_goal_points", "action"]


def load(ds: str, split: str) -> dict[str, torch.Tensor]:
    return next(iter(ShardDataset(ds, split, columns=COLUMNS, batch_size=1_000_000)))


def final_row(b: dict[str, torch.Tensor], frame: str) -> np.ndarray:
    """The last waypoint in the frame, its heading wrapped to (-pi, pi] in both frames (the probe
    regresses one pose, and the two turn directions to one heading are the same end pose)."""
    a = b["action_local"].double()
    if frame == "goal":
        a = GoalFrame(b["obs_goal"]).chunk_in(a)
    out = a[:, -1].numpy().copy()
    out[:, 2] = np.angle(np.exp(1j * out[:, 2]))
    return out


def to_local(pred: np.ndarray, b: dict[str, torch.Tensor], frame: str) -> np.ndarray:
    a = torch.tensor(pred)[:, None]
    if frame == "goal":
        a = GoalFrame(b["obs_goal"]).chunk_out(a)
    return a[:, 0].numpy()


def ee_error(robot, q_local: np.ndarray, b: dict[str, torch.Tensor]) -> np.ndarray:
    """Tool position of the start-frame configuration against the target (robot frame = start frame)."""
    return np.linalg.norm(tool_pose(robot, q_local)[:, :3, 3] - b["obs_goal"][:, :3].double().numpy(), axis=1)


def fit(x: torch.Tensor, y: torch.Tensor, steps: int, seed: int):
    torch.manual_seed(seed)
    mx, sx = x.mean(0), x.std(0).clamp_min(1e-3)
    my, sy = y.mean(0), y.std(0).clamp_min(1e-3)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.GELU(), torch.nn.Linear(256, 256),
                              torch.nn.GELU(), torch.nn.Linear(256, y.shape[1]))
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)
    snapshots = []
    for i in range(1, steps + 1):
        idx = torch.randint(0, len(x), (32,))
        loss = (net((x[idx] - mx) / sx) - (y[idx] - my) / sy).square().sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i % 500 == 0:
            snapshots.append({k: v.clone() for k, v in net.state_dict().items()})

    def predict(xx: torch.Tensor, snap: dict) -> np.ndarray:
        net.load_state_dict(snap)
        with torch.no_grad():
            return (net((xx - mx) / sx) * sy + my).double().numpy()

    return predict, snapshots


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--sizes", default="180,360,720", help="il rows to train on (the first N)")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    robot = load_robot()
    il = load(args.dataset, "il")
    held = {s: load(args.dataset, s) for s in ("seen", "unseen")}
    print(f"{args.dataset}: il {len(il['obs_state'])}, seen {len(held['seen']['obs_state'])}, unseen {len(held['unseen']['obs_state'])}")
    for frame in ("start", "goal"):
        y_all = final_row(il, frame)
        print(f"[{frame} frame] spread of the final base pose over il: std x {y_all[:, 0].std():.3f} m, "
              f"y {y_all[:, 1].std():.3f} m, theta {y_all[:, 2].std():.3f} rad")
        for n in (int(s) for s in args.sizes.split(",")):
            t0 = time.perf_counter()
            x = torch.cat([il["obs_goal"], il["obs_state"]], -1).float()[:n]
            predict, snaps = fit(x, torch.tensor(y_all[:n]).float(), args.steps, args.seed)
            # the snapshot with the lowest seen median (an oracle stop: the probe's best case)
            best = {}
            for snap in snaps:
                for split, b in held.items():
                    xx = torch.cat([b["obs_goal"], b["obs_state"]], -1).float()
                    e = ee_error(robot, to_local(predict(xx, snap), b, frame), b)
                    r = (float(np.median(e)), float((e < 0.04).mean()), float((e < 0.10).mean()))
                    if split not in best or r[0] < best[split][0]:
                        best[split] = r
            figs = "; ".join(f"{s}: median {m:.3f} m, < 4 cm {a:.0%}, < 10 cm {c:.0%}" for s, (m, a, c) in best.items())
            print(f"  {n:5d} il rows: final end-effector error {figs} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
