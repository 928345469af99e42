"""The expert's front end alone (whole-body IK goal given, lattice searches, guess) on the
planner benchmark's task set: its time per outcome and a fingerprint of every guess.

    PYTHONPATH=. OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_frontend.py --seed 0

Why a separate script: ``bench_planner.py`` times the front end inside whole plans, beside the
back end and the labels; a change meant to make the search faster without changing it (the
footprint test's groups, BENCHMARKS.md, issue 18, sixteenth session) needs the front end's
own time and proof that every guess stayed the same. Run it on two checkouts: equal
fingerprints mean equal guesses and durations, bit for bit.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--tasks", type=int, default=150, help="tasks of the benchmark's task set")
    ap.add_argument("--scenes", type=int, default=30, help="procedural scenes generate(0..M-1)")
    ap.add_argument("--seed", type=int, default=0, help="task-sampling seed")
    ap.add_argument("--cache-dir", type=Path, default=ROOT / ".cache" / "bench_planner", help="the planner benchmark's task cache")
    args = ap.parse_args(argv)
    if args.tasks < 1 or args.scenes < 1:
        ap.error("--tasks and --scenes must be >= 1")
    import numpy as np

    from planner.expert import ExpertPlanner
    from planner.robot import load_robot
    from planner_bench.runner import scenes_of
    from planner_bench.tasks import load_or_sample_tasks

    robot = load_robot()
    planner = ExpertPlanner(robot)
    ts, cached = load_or_sample_tasks(planner, args.tasks, args.scenes, args.seed, args.cache_dir, progress=True)
    print(f"{len(ts['tasks'])} tasks ({'cached' if cached else 'sampled'}); timing the front end", flush=True)
    digest = hashlib.sha1()
    per_reason: dict[str, list[float]] = defaultdict(list)
    for scene, _world, _checker, group in scenes_of(robot, ts["tasks"]):
        for t in group:  # front_end sets the scene itself
            t0 = time.perf_counter()
            guess, duration, reason, info = planner.front_end(scene, t, np.random.default_rng(t.seed))
            per_reason[info.get("astar_reason", reason)].append(time.perf_counter() - t0)
            digest.update(np.ascontiguousarray(guess if guess is not None else np.zeros(1)).tobytes())
            digest.update(repr(float(duration)).encode())
    times = [s for v in per_reason.values() for s in v]
    print(f"front end: {sum(times):.2f} s over {len(times)} tasks, median {np.median(times) * 1e3:.1f} ms; "
          f"fingerprint {digest.hexdigest()[:12]}")  # fmt: skip
    print("| lattice outcome | tasks | time (s) | mean (ms) |\n| --- | --- | --- | --- |")
    for k, v in sorted(per_reason.items(), key=lambda kv: -sum(kv[1])):
        print(f"| {k} | {len(v)} | {sum(v):.2f} | {1e3 * sum(v) / len(v):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
