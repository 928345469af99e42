"""Where a generation worker's time goes: a worker's candidate loop (make_task -> plan ->
50-waypoint chunk -> label) over a few procedural scenes, timed per stage and under cProfile.

    PYTHONPATH=. taskset -c 0 python benchmarks/profile_worker.py --scenes 3 --draws 12

Why a separate script: ``bench_generate.py`` gives the stage shares of a real run but not
which functions inside a stage cost the time; this prints both for the same loop.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def parse_draw_args(doc: str, argv, scenes: int, **extra) -> argparse.Namespace:
    """``--scenes`` / ``--draws`` (and ``extra``: name -> (type, default, help)) of the
    probes that draw tasks over procedural scenes (this one and ``profile_tasks.py``)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=scenes, help="procedural scenes generate(0..N-1)")
    ap.add_argument("--draws", type=int, default=12, help="make_task draws per scene")
    for name, (typ, default, text) in extra.items():
        if typ is bool:  # a switch
            ap.add_argument(f"--{name}", action="store_true", help=text)
        else:
            ap.add_argument(f"--{name}", type=typ, default=default, help=text)
    args = ap.parse_args(argv)
    if args.scenes < 1 or args.draws < 1:
        ap.error("--scenes and --draws must be >= 1")
    return args


def warm_planner(n_scenes: int):
    """(robot, expert planner, scenes 0..n-1), the planner's libraries loaded by one draw."""
    import numpy as np

    from datagen.scenes import generate
    from planner.expert import ExpertPlanner
    from planner.robot import load_robot

    robot = load_robot()
    planner = ExpertPlanner(robot)
    scenes = [generate(s) for s in range(n_scenes)]
    planner.make_task(scenes[0], np.random.default_rng(99), "warm", 0)  # libraries loaded, caches warm
    return robot, planner, scenes


def main(argv=None) -> int:
    args = parse_draw_args(__doc__, argv, scenes=3, top=(int, 25, "rows of each profile listing"))
    import numpy as np

    from datagen.generate.rows import make_chunk
    from planner.quality import Checker, label
    from planner.tasks import Rejections

    robot, planner, scenes = warm_planner(args.scenes)
    checkers = {sc.id: Checker(robot, sc.collision_world()) for sc in scenes}
    T: Counter = Counter()
    n = high = 0
    prof = cProfile.Profile()
    prof.enable()
    for si, sc in enumerate(scenes):
        rng = np.random.default_rng(si)
        for k in range(args.draws):
            t0 = time.perf_counter()
            task = planner.make_task(sc, rng, f"t{k}", k, Rejections())
            T["tasks"] += time.perf_counter() - t0
            if task is None:
                continue
            t0 = time.perf_counter()
            plan = planner.plan(sc, task, "converged", rng)
            T["planning"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            _, stored = make_chunk(plan, task, 50, 10, 0.05)
            T["chunk"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            lab = label(robot, sc.collision_world(), stored, task, plan.success, checker=checkers[sc.id])
            T["validation"] += time.perf_counter() - t0
            n += 1
            high += lab.quality == "high"
    prof.disable()
    tot = sum(T.values()) or 1.0
    print(f"{n} trajectories, {high} high quality; load average {os.getloadavg()[0]:.2f}; per trajectory: "
          + ", ".join(f"{k} {v / max(n, 1):.3f} s ({100 * v / tot:.0f} %)" for k, v in T.items()))
    st = pstats.Stats(prof)
    st.sort_stats("tottime").print_stats(args.top)
    st.sort_stats("cumulative").print_stats(args.top)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
