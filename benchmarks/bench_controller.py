"""Controller benchmark: CPU time per executed chunk and tracking error of the MPC.

    PYTHONPATH=. python benchmarks/bench_controller.py DATASET [--split seen unseen] [--max 200]
        [--rate 10] [--horizon 10] [--json benchmarks/results/controller.json]

Executes the dataset's own chunks (``action``) with ``planner.control.ChunkTracker`` and
prints, over those chunks: CPU seconds per executed chunk (``time.process_time`` of the
whole execution: timing, every QP, the plant), per control step, the executed and reference
durations, and the tracking error. Run it on one pinned core (``taskset -c 0``) for the
per-core figure; scoring (fcl) is not part of it (``training evaluate`` does that).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--split", nargs="+", default=["seen", "unseen"])
    ap.add_argument("--max", type=int, default=200, help="chunks per split at most")
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import pyarrow.dataset as pads

    from planner.control import ChunkTracker, MPCSettings
    from planner.robot.model import load_robot

    tracker = ChunkTracker(load_robot(), MPCSettings(rate_hz=args.rate, horizon=args.horizon))
    cpu, steps, dur, ref, pos_max, pos_mean, joint_max = [], [], [], [], [], [], []
    wall0 = time.perf_counter()
    for split in args.split:
        t = pads.dataset(Path(args.dataset) / "data" / split, format="parquet").to_table(columns=["action"])
        acts = np.asarray(t.column("action").to_pylist(), dtype=np.float64)[: args.max]
        for a in acts:
            ex = tracker.execute(a.reshape(-1, 9))
            e = ex.tracking_errors()
            cpu.append(ex.cpu_s)
            steps.append(len(ex.t) - 1)
            dur.append(ex.duration_s)
            ref.append(ex.reference_duration_s)
            pos_max.append(e["track_pos_max_m"])
            pos_mean.append(e["track_pos_mean_m"])
            joint_max.append(e["track_joint_max_rad"])
    wall = time.perf_counter() - wall0
    cpu, steps = np.array(cpu), np.array(steps)
    res = {
        "chunks": len(cpu), "rate_hz": args.rate, "horizon": args.horizon,
        "cpu_per_chunk_s": {"median": float(np.median(cpu)), "p95": float(np.quantile(cpu, 0.95)), "mean": float(cpu.mean()),
                            "max": float(cpu.max())},
        "cpu_per_step_ms": float(1000 * cpu.sum() / steps.sum()),
        "executed_duration_s": {"median": float(np.median(dur)), "max": float(np.max(dur))},
        "reference_duration_s": {"median": float(np.median(ref))},
        "track_pos_max_m": {"median": float(np.median(pos_max)), "max": float(np.max(pos_max))},
        "track_pos_mean_m": float(np.mean(pos_mean)), "track_joint_max_rad": float(np.max(joint_max)),
        "wall_s": wall, "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_avg_1m": os.getloadavg()[0],
    }
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
