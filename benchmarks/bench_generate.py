"""End-to-end ``datagen generate`` throughput: trajectories per hour and the time share of
each stage (scenes, tasks, planning, validation, observations, writing).

    PYTHONPATH=. python benchmarks/bench_generate.py --config tiny --workers 2
    PYTHONPATH=. python benchmarks/bench_generate.py --config paper --scale 0.02 --scenes 2
    PYTHONPATH=. python benchmarks/bench_generate.py --config paper --scenes 30 --scale 0.25  # representative, ~26 min

Stage seconds are worker CPU-seconds (tasks, planning, validation, observations, unit
staging) plus driver seconds (scenes, commits, shards, finalize); shares are of their sum.
Scenes differ: proc-0 and proc-2 (``--scenes 2``) yield 0.83 / 0.76 qualifying candidates
against 0.58 over the paper's 30 (BENCHMARKS.md, "The paper run itself"), so a 2-scene
rate overstates a paper run's by about 1.25-1.45x; the paper's 30 scenes at ``--scale 0.25``
(all 60 scenes, a quarter of each quota) is the representative figure.
The paper-scale estimate divides the paper's 19,800 trajectories by the measured rate
(scene generation of 60 scenes added at the measured seconds per scene).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PAPER_TRAJECTORIES = 9000 + 7500 + 1500 + 900 + 900
PAPER_SCENES = 60


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--scale", type=float, default=None)
    ap.add_argument("--scenes", type=int, default=None)
    ap.add_argument("--unseen-scenes", type=int, default=None)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--executor", default="pool", choices=["pool", "ray"])
    ap.add_argument("--out", type=Path, default=None, help="keep the dataset here (default: a temp dir, removed)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)

    from datagen.generate import generate, load_pipeline

    pipe = load_pipeline(args.config).with_overrides(scale=args.scale, scenes=args.scenes, unseen_scenes=args.unseen_scenes,
                                                     workers=args.workers, executor=args.executor)
    tmp = None
    out = args.out
    if out is None:
        tmp = Path(tempfile.mkdtemp(prefix="bench-generate-"))
        out = tmp / "ds"
    try:
        rep = generate(pipe, out, progress=True)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    n = sum(rep.rows.values())
    per_h = rep.trajectories_per_hour
    n_sc = pipe.generate.scenes + pipe.generate.n_unseen_scenes
    scene_s = rep.stage_s["scenes"] / max(n_sc, 1)
    paper_h = (PAPER_TRAJECTORIES / per_h + PAPER_SCENES * scene_s / 3600) if per_h else float("inf")
    fig = {"config": pipe.name, "scale": pipe.generate.scale, "workers": rep.workers, "executor": args.executor,
           "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
           "rows": rep.rows, "trajectories": n, "wall_s": round(rep.wall_s, 2), "trajectories_per_hour": round(per_h, 1),
           "candidates": rep.candidates, "high_quality_rate": round(rep.high / max(rep.converged, 1), 3),
           "stage_s": {k: round(v, 2) for k, v in rep.stage_s.items()},
           "stage_share": {k: round(v, 3) for k, v in rep.stage_shares().items()},
           "scene_s_each": round(scene_s, 2), "status": rep.status,
           "streams": {k: {kk: round(vv, 1) for kk, vv in v.items()} for k, v in rep.streams.items()}, "shortfalls": rep.shortfalls,
           "paper_scale_estimate_h": round(paper_h, 2),
           # load-insensitive-ish figure for a shared machine: stage seconds per stored row
           "stage_s_per_trajectory": round(sum(rep.stage_s.values()) / max(n, 1), 4),
           "load_average_end": [round(x, 2) for x in os.getloadavg()]}
    print(json.dumps(fig, indent=2))
    if args.json:
        args.json.write_text(json.dumps(fig, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
