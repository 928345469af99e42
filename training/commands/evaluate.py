"""``training evaluate``: executed rollouts of each policy (and the expert) on the evaluation splits."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAME = "evaluate"
HELP = "execute policies (and the dataset's expert chunks) on the seen / unseen / real splits and score them"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset directory")
    p.add_argument("checkpoints", nargs="*", help="flow.pt and / or post-training checkpoints (none: the expert only)")
    p.add_argument("--scenes", default=None, help="scene store directory (default: <dataset>/scenes)")
    p.add_argument("--config", default="cpu_small", help="[evaluate] settings: a TOML path or a name under pipelines/training/")
    p.add_argument("--out", required=True, help="writes results.md, results.csv, rollouts.csv and PNGs here")
    p.add_argument("--max-tasks", type=int, default=None, help="override evaluate.max_tasks (per split)")
    p.add_argument("--splits", nargs="+", default=None, help="override evaluate.splits (splits the dataset lacks are skipped)")
    p.add_argument("--max-chunks", type=int, default=None, help="override evaluate.max_chunks (1: the paper's one-chunk protocol)")
    p.add_argument("--replan-every", type=int, default=None, help="override evaluate.replan_every (segments executed before replanning)")
    p.add_argument("--no-expert", action="store_true", help="skip the expert row")


def _config(args):
    from training.configs import EvaluateConfig, load_config
    import dataclasses

    cfg = load_config(args.config).evaluate
    over = {k: v for k, v in (("max_tasks", args.max_tasks), ("max_chunks", args.max_chunks),
                              ("replan_every", args.replan_every)) if v is not None}
    if args.splits:
        over["splits"] = tuple(args.splits)
    if args.no_expert:
        over["expert"] = False
    return EvaluateConfig(**{**dataclasses.asdict(cfg), **over})


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from training.data_source import open_split
    from training.errors import TrainingError
    from training.eval_plots import plot_rates, plot_rollouts
    from training.evaluate import (EXEC_COLUMNS, comparison_table, default_to_world, evaluate_policy, executed_rollout_fn, expert_policy,
                                   load_policy, results_table, time_inference, write_results_csv, write_rollouts_csv)
    from training.rollout import RolloutRunner

    cfg = _config(args)
    if cfg.max_tasks < 0:
        raise TrainingError(f"--max-tasks must be >= 0, got {cfg.max_tasks}")
    root = Path(args.dataset)
    if not (root / "manifest.json").is_file():
        raise TrainingError(f"not a dataset directory (no manifest.json): {root}")
    manifest = json.loads((root / "manifest.json").read_text())
    splits = tuple(s for s in cfg.splits if s in manifest["splits"])
    missing = [s for s in cfg.splits if s not in manifest["splits"]]
    if missing:
        print(f"no {'/'.join(missing)} split in {root}: evaluating {'/'.join(splits) or 'nothing'}")
    if not splits:
        raise TrainingError(f"none of the evaluation splits {list(cfg.splits)} is in {root}")
    if not args.checkpoints and not cfg.expert:
        raise TrainingError("nothing to evaluate: give checkpoints or leave the expert row on")
    runner = RolloutRunner.for_dataset(root, cfg, args.scenes)
    tracker = runner.tracker
    policies = ([expert_policy()] if cfg.expert else []) + [load_policy(c, cfg.seed) for c in args.checkpoints]
    policies = distinct_names(policies, [None] * cfg.expert + list(args.checkpoints))
    sources = {s: open_split(root, s, cfg.batch_size, shuffle=False)[1] for s in splits}
    to_world = default_to_world()
    results, per_task = [], {}
    fn = executed_rollout_fn(runner)
    for pol in policies:
        torch.manual_seed(cfg.seed)
        first = next(iter(sources[splits[0]](0)))
        row = {"name": pol.name, "label": pol.label, "splits": {}, "time_s": time_inference(pol, first, cfg.timing_repeats)}
        for split, src in sources.items():
            with tqdm(desc=f"{pol.label} / {split}", unit="rollout", leave=False) as bar:
                def counted(*a, bar=bar):
                    bar.update(1)
                    return fn(*a)

                row["splits"][split], per_task[(pol.name, split)] = evaluate_policy(pol, src(0), counted, to_world, cfg.max_tasks)
            m = row["splits"][split]
            print(f"{pol.label} / {split}: {m['tasks']} tasks, success {m['success']:.1f} %, collision {m['collision']:.1f} %, "
                  f"failures {m['failures'] or 'none'}")
        results.append(row)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sim = tuple(s for s in splits if s != "real")
    table = results_table(results, sim) if sim else ""
    if "real" in splits:  # the paper's Table 2: tasks in real maps, reported on their own
        table = (table + "\n\n## Table 2 layout (real maps)\n\n" if table else "") + results_table(results, ("real",))
    exec_table = results_table(results, splits, EXEC_COLUMNS, time_col=False)
    compare = comparison_table(per_task, {r["name"]: r["label"] for r in results}, splits)
    if compare:
        table += ("\n\n## Success with 95 % intervals, and against Base Flow on the same tasks\n\n" + compare
                  + "\n\nSuccess intervals: Wilson score. Differences: paired bootstrap over the tasks (4,000 resamples); "
                  "an interval that contains 0 does not separate the two methods on this many tasks.")
    st = tracker.settings
    proto = (f"one chunk executed to its end" if cfg.max_chunks == 1 else
             f"up to {cfg.max_chunks} chunks, replanning " + (f"every {cfg.replan_every} segments" if cfg.replan_every else "when a chunk ends without success"))
    text = (f"# Evaluation of {root}\n\nExecuted rollouts ({proto}); MPC at {st.rate_hz:g} Hz, horizon {st.horizon} "
            f"({st.horizon / st.rate_hz:.1f} s). Success: Appendix B on the whole executed trajectory.\n\n"
            f"## Table 1 layout\n\n{table}\n\n## Execution\n\n{exec_table}\n\n## Failed rollouts, by criterion\n\n"
            + "\n".join(f"- {r['label']} / {s}: " + (", ".join(f"{k} {v}" for k, v in r["splits"][s]["failures"].items())
                                                      or "none") + f" of {r['splits'][s]['tasks']}"
                        for r in results for s in r["splits"])
            + "\n\nA rollout can fail on several criteria; `rollouts.csv` lists each task's.\n")
    (out / "results.md").write_text(text)
    write_results_csv(results, out / "results.csv")
    write_rollouts_csv(per_task, out / "rollouts.csv")
    pngs = [plot_rates(results, splits, out / "rates.png")]
    if cfg.draw_rollouts:
        picks = []
        for (name, split), rs in per_task.items():
            label = next(r["label"] for r in results if r["name"] == name)
            picks += [(label, split, r) for r in [x for x in rs if not x.success][:1] + [x for x in rs if x.success][:1]]
        pngs.append(plot_rollouts(runner, picks[: cfg.draw_rollouts], out / "rollouts.png"))
    print(table)
    print()
    print(exec_table)
    print(f"written: {out / 'results.md'}, {out / 'results.csv'}, {out / 'rollouts.csv'}, " + ", ".join(str(p) for p in pngs))
    return 0


def distinct_names(policies: list, paths: list) -> list:
    """Policies that share a name (``flow.pt`` and ``flow_best.pt``, two runs' ``awr.pt``): every one
    after the first gets the file's parent folder and stem in its name and label, so the table's rows
    and the rollouts' ``method`` column stay apart (the first Base Flow stays the reference)."""
    from dataclasses import replace

    seen: set[str] = set()
    out = []
    for pol, path in zip(policies, paths):
        first = pol.name not in seen
        seen.add(pol.name)
        if not first and path is not None:
            tag = f"{Path(path).parent.name}/{Path(path).stem}"
            pol = replace(pol, name=f"{pol.name}:{tag}", label=f"{pol.label} ({tag})")
        out.append(pol)
    return out

