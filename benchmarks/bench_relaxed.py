"""Relaxed-mode plans on the planner benchmark's tasks: how many the generator would keep as
suboptimal (``rl_sub``) rows, how many pass every check (and are kept out), and their
defects by relaxation.

    PYTHONPATH=. OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_relaxed.py --tasks 150 --scenes 30 [--seed 1]
        [--planner-option 'relaxed={curvature_change_scale=1.0}']

Why: the ``rl_sub`` stream keeps a relaxed plan only when its label has a defect and it is
still meaningful motion toward the target (the worker's rule, ``datagen.generate.rows``,
with the paper pipeline's thresholds). A planner change that makes relaxed plans better
costs that stream candidates, and the generator's throughput does not show it apart from
the rest. One relaxed solve per task, with its relaxation drawn from a stream of the task's
own (crc32 of its id), so two runs compare plan for plan. Tasks come from the
``bench_planner.py`` cache (the same key), sampled when missing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import zlib
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--tasks", type=int, default=150, help="number of tasks (spread evenly over the scenes)")
    ap.add_argument("--scenes", type=int, default=30, help="procedural scenes generate(0..M-1)")
    ap.add_argument("--seed", type=int, default=0, help="task-sampling seed")
    ap.add_argument("--cache-dir", type=Path, default=REPO / ".cache" / "bench_planner", help="bench_planner.py's task cache")
    ap.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                    help="override a top-level [planner] setting, e.g. 'relaxed={curvature_change_scale=1.0}' (repeatable)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    if args.tasks < 1 or args.scenes < 1:
        ap.error("--tasks and --scenes must be >= 1")
    from bench_planner import _planner_options

    try:
        options = _planner_options(args.planner_option)
    except Exception as e:  # noqa: BLE001 - a bad KEY=VALUE is the user's, one line
        ap.error(f"--planner-option: {e}")
    import warnings

    import numpy as np

    warnings.filterwarnings("ignore")
    from datagen.generate import load_pipeline
    from datagen.generate.rows import is_meaningful
    from planner.config import PlannerConfig
    from planner.expert import ExpertPlanner
    from planner.robot import load_robot
    from planner_bench.runner import DENSE_PER_SEGMENT, judge, scenes_of
    from planner_bench.tasks import load_or_sample_tasks

    gen = load_pipeline("paper").generate
    robot = load_robot()
    planner = ExpertPlanner(robot, PlannerConfig.from_dict({**PlannerConfig().to_dict(), **options}))
    ts, _ = load_or_sample_tasks(planner, args.tasks, args.scenes, args.seed, args.cache_dir, progress=False)
    by, defects = Counter(), Counter()
    t_plan = 0.0
    for scene, world, checker, group in scenes_of(robot, ts["tasks"]):
        for task in group:
            rng = np.random.default_rng(zlib.crc32(task.task_id.encode()))
            t0 = time.perf_counter()
            plan = planner.plan(scene, task, "relaxed", rng)
            t_plan += time.perf_counter() - t0
            j = judge(robot, world, checker, task, plan.dense(DENSE_PER_SEGMENT) if plan.guess is not None else None, plan.success)
            keep = bool(j["defects"]) and is_meaningful(plan, j["metrics"], gen.suboptimal_max_goal_error_m, gen.suboptimal_min_motion_m)
            verdict = "kept" if keep else ("passes every check" if not j["defects"] else "not meaningful")
            by[(plan.info.get("relaxation", "none"), verdict)] += 1
            defects.update(j["defects"])
    n = sum(by.values())
    totals = Counter()
    for (_, verdict), c in by.items():
        totals[verdict] += c
    res = {"tasks": n, "seed": args.seed, "options": options, **{k: totals[k] for k in ("kept", "passes every check", "not meaningful")},
           "plan_s": round(t_plan, 1), "by_relaxation": {f"{r}: {v}": c for (r, v), c in sorted(by.items())},
           "defects": dict(defects.most_common())}  # fmt: skip
    print(f"{n} relaxed plans (seed {args.seed}{', ' + json.dumps(options) if options else ''}): {totals['kept']} kept as rl_sub rows, "
          f"{totals['passes every check']} pass every check, {totals['not meaningful']} not meaningful; {t_plan:.1f} s of planning")  # fmt: skip
    relaxations = sorted({r for r, _ in by})
    print("| relaxation | kept | passes every check | not meaningful |\n| --- | --- | --- | --- |")
    for r in relaxations:
        print(f"| {r} | {by[(r, 'kept')]} | {by[(r, 'passes every check')]} | {by[(r, 'not meaningful')]} |")
    print("defects:", ", ".join(f"{k} {v}" for k, v in defects.most_common()))
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
