"""What the generated code's optimization level costs at solve time: the same cached tasks
planned alternately by the planner compiled with the default ``CFLAGS`` (-O1) and by one
compiled at another level into a separate cache.

    PYTHONPATH=. taskset -c 1 python benchmarks/bench_native_opt.py --level -O0 --tasks 16

Why alternately: on a shared machine the load drifts; planning each task with both builds
back to back exposes them to the same load. Tasks come from a ``bench_planner.py`` task
cache (``--task-cache``), so no sampling is timed.
"""

from __future__ import annotations

import argparse
import pickle
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", default="-O0", choices=["-O0", "-Og", "-O2", "-Os"], help="the level compared with -O1")
    ap.add_argument("--tasks", type=int, default=16)
    ap.add_argument("--task-cache", type=Path, default=Path(".cache/bench_planner"), help="a bench_planner.py --cache-dir")
    args = ap.parse_args(argv)
    pkls = sorted(args.task_cache.glob("tasks_*.pkl"))
    if not pkls:
        ap.error(f"no task set in {args.task_cache}: run benchmarks/bench_planner.py first")
    import os

    import numpy as np

    from datagen.scenes import generate
    from planner.backend import native
    from planner.expert import ExpertPlanner
    from planner.robot import load_robot

    with open(pkls[0], "rb") as f:
        tasks = pickle.load(f)["tasks"][: args.tasks]
    robot = load_robot()
    ref = ExpertPlanner(robot)
    os.environ["RLMM_CACHE_DIR"] = tempfile.mkdtemp(prefix="rlmm-opt-")
    native.CFLAGS = tuple(args.level if f == "-O1" else f for f in native.CFLAGS)
    t0 = time.perf_counter()
    other = ExpertPlanner(robot)
    other.nlp.problem.wait()
    other.ik.problem.wait()
    print(f"{args.level} build: {time.perf_counter() - t0:.1f} s (cache {os.environ['RLMM_CACHE_DIR']})")
    times = {"-O1": [], args.level: []}
    same = 0
    for task in tasks:
        scene = generate(int(task.scene_id.split("-")[-1]))
        a = ref.plan(scene, task, "converged")
        b = other.plan(scene, task, "converged")
        times["-O1"].append(a.solve_time_s)
        times[args.level].append(b.solve_time_s)
        same += a.iterations == b.iterations
    for k, v in times.items():
        print(f"{k}: back end median {np.median(v):.3f} s, mean {np.mean(v):.3f} s")
    ratio = np.median(times[args.level]) / np.median(times["-O1"])
    print(f"{args.level} / -O1 medians: {ratio:.2f}; same IPOPT iterations on {same} of {len(tasks)}; load {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
