"""``datagen generate``: make a dataset end to end (``datagen.generate``).

``datagen generate --scenes 30 --suboptimal-ratio 0.2`` (the ``paper`` pipeline, the
default) gives the paper's sizes: il 9,000; rl 7,500 high quality + 1,500 suboptimal;
seen 900; unseen 900 in 30 disjoint scenes. Killed at any moment, the same command
finishes the dataset (nothing lost, nothing duplicated).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAME = "generate"
HELP = "generate a dataset: scenes, tasks, expert plans, rows, shards"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="paper", help="pipeline TOML: a path or a name under pipelines/ (tiny, paper; default paper)")
    p.add_argument("--out", type=Path, default=None, help="dataset directory (default: datasets/<config name>)")
    p.add_argument("--scenes", type=int, default=None, help="training scenes (and, unless --unseen-scenes, unseen scenes)")
    p.add_argument("--unseen-scenes", type=int, default=None, help="disjoint scenes for the unseen split")
    p.add_argument("--suboptimal-ratio", type=float, default=None, help="suboptimal rl trajectories per high-quality one (paper: 0.2)")
    p.add_argument("--scale", type=float, default=None, help="multiply every per-scene count (1: the paper's 300/250/30/30)")
    p.add_argument("--seed", type=int, default=None, help="run seed (scene and task seeds derive from it)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (0: all cores)")
    p.add_argument("--executor", choices=["pool", "ray"], default=None, help="local process pool (default) or Ray")
    p.add_argument("--ray-address", default=None, help="join this Ray cluster (e.g. auto); default: a local Ray instance")
    p.add_argument("--task-timeout", type=float, default=None, help="per-task budget in seconds (past it a task is run again with 2x, 4x; then recorded as timeout)")
    p.add_argument("--work-dir", type=Path, default=None, help="run state directory (default: <out>.work beside the dataset)")
    p.add_argument("--keep-work", action="store_true", help="keep the work directory after the dataset is finished")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--report", type=Path, default=None, help="write the run report (JSON) here")
    p.add_argument("--real", nargs="+", default=None, metavar="FILE",
                   help="imported real maps (meshes or point clouds) for the real evaluation split, "
                        "10 tasks per map by default (replaces the pipeline's [real] files)")


def run(args: argparse.Namespace) -> int:
    from datagen.errors import DatagenError
    from datagen.generate import generate, load_pipeline

    for name in ("scenes", "unseen_scenes", "workers"):
        v = getattr(args, name)
        if v is not None and v < 0:
            raise DatagenError(f"--{name.replace('_', '-')} must be >= 0, got {v}")
    pipe = load_pipeline(args.config).with_overrides(
        scenes=args.scenes, unseen_scenes=args.unseen_scenes, suboptimal_ratio=args.suboptimal_ratio, scale=args.scale,
        seed=args.seed, workers=args.workers, executor=args.executor, task_timeout_s=args.task_timeout).with_real(args.real)
    pipe.real.sources()  # a missing map: one line now, not after the procedural scenes
    out = args.out or Path("datasets") / pipe.name
    n_real = len(pipe.real.files)
    totals = pipe.generate.totals(n_real)
    print(f"generate {pipe.name}: {pipe.generate.scenes} train + {pipe.generate.n_unseen_scenes} unseen scenes"
          + (f" + {n_real} real maps" if n_real else "") + "; "
          f"il {totals['il']}, rl {totals['rl_high']} high + {totals['rl_sub']} suboptimal, seen {totals['seen']}, "
          f"unseen {totals['unseen']}" + (f", real {totals['real']}" if n_real else "") + f" -> {out}")
    rep = generate(pipe, out, work_dir=args.work_dir, ray_address=args.ray_address, progress=not args.no_progress,
                   keep_work=args.keep_work)
    if args.report:
        args.report.write_text(json.dumps(rep.to_dict(), indent=2, sort_keys=True) + "\n")
    if rep.already_complete:
        print(f"{out}: already complete ({', '.join(f'{k} {v}' for k, v in rep.rows.items())} rows)")
        return 0
    print(f"{out}: " + ", ".join(f"{k} {v}" for k, v in rep.rows.items()) + f" rows in {rep.wall_s:.0f} s "
          f"({rep.trajectories_per_hour:,.0f} trajectories/h, {rep.workers} workers); {rep.candidates} candidates, "
          f"high-quality rate {rep.high / max(rep.converged, 1):.0%}; units run {rep.units_run}, reused {rep.units_reused}")
    print("stage shares: " + ", ".join(f"{k} {v:.0%}" for k, v in rep.stage_shares().items()))
    if rep.streams:  # where the candidates went: qualifying ones beyond a quota were computed for nothing
        print("candidates per stream (qualifying, worker CPU-s): " + ", ".join(
            f"{k} {int(v['candidates'])} ({int(v['qualifying'])}, {v['cpu_s']:.0f} s)" for k, v in rep.streams.items()))
    if rep.status:
        print("planner status: " + ", ".join(f"{k} {v}" for k, v in sorted(rep.status.items())))
    if rep.timeouts or rep.worker_hangs or rep.units_rerun:
        print(f"timeouts: {rep.timeouts} task attempts ran past their budget and were run again with a larger one, "
              f"{rep.timeouts_final} recorded as timeout; {rep.worker_hangs} stuck workers ended, {rep.units_rerun} "
              "units re-run")
    for s in rep.shortfalls:
        print(f"warning: shortfall: {s}")
    return 0
