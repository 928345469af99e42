"""Planner benchmark (issues 4, 18): the expert planner vs its front end alone vs OMPL
planners for a differential-drive base, on the same tasks, with the same checker.

Run from the checkout root: ``PYTHONPATH=. python benchmarks/bench_planner.py --tasks 100 --scenes 5``
(``--planners a,b,c,d,e``, ``--feasibility-time 30`` for the independent feasibility
denominator). The pieces live in ``benchmarks/planner_bench/``:
what each planner is and how it is judged is in ``runner.py``'s docstring.

Prints one Markdown table with the planners side by side and writes it (with the command,
machine and load) to ``<out>.md`` and the per-task records to ``<out>.json``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # planner_bench, whatever the working directory
from planner_bench.report import load_average, machine, report_md, summarize  # noqa: E402
from planner_bench.runner import FEASIBILITY_METHODS, run_benchmark  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TITLE = "# Planner benchmark (issues 4, 18)\n\n"


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def _clean(o):
    """JSON-safe: non-finite floats become strings ("inf", "nan")."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (float, np.floating)) and not math.isfinite(o):
        return str(float(o))
    return o


def _unclean(o):
    if isinstance(o, dict):
        return {k: _unclean(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_unclean(v) for v in o]
    if o in ("inf", "-inf", "nan"):
        return float(o)
    return o


def _write(res: dict, md: str, out: Path) -> None:
    out = out.with_suffix("") if out.suffix in (".md", ".json") else out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(md)
    out.with_suffix(".json").write_text(json.dumps(_clean(res), indent=1, default=_json_default))
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}", file=sys.stderr)


def rerender(path: Path, out: Path) -> int:
    """Summary + Markdown again from the per-task records of a results JSON (no planning)."""
    try:
        res = json.loads(Path(path).read_text())
        res["records"] = _unclean(res["records"])
    except (OSError, ValueError, KeyError) as e:
        print(f"bench_planner: cannot read {path}: {e}", file=sys.stderr)
        return 2
    res["summary"] = summarize(res["records"], res["meta"]["planners"])
    md = TITLE + report_md(res, res["meta"]["command"], res["meta"]["machine"])
    print(md)
    _write(res, md, out)
    return 0


def _floats(text: str, n: int, name: str, ap) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != n or not all(x > 0 for x in v):
        ap.error(f"{name}: {n} positive numbers separated by commas (got {text!r})")
    return v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--tasks", type=int, default=100, help="number of tasks (spread evenly over the scenes)")
    ap.add_argument("--scenes", type=int, default=5, help="procedural scenes generate(0..M-1)")
    ap.add_argument("--seed", type=int, default=0, help="task-sampling seed")
    ap.add_argument("--planners", default="a,b,c", help="comma-separated subset of a (expert), r (expert + repair "
                    "ladder: re-plans a plan the chunk's label rejects), b (front end), c (OMPL RRT-Connect), d, e (OMPL BIT* at the two --bit-times)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "planner", help="writes <out>.md and <out>.json (a .md/.json suffix is dropped)")
    ap.add_argument("--cache-dir", type=Path, default=REPO / ".cache" / "bench_planner", help="task-set and feasibility cache")
    ap.add_argument("--no-cache", action="store_true", help="always resample the task set and rerun feasibility")
    ap.add_argument("--ompl-time", type=float, default=2.0, help="RRT-Connect time limit per task (s)")
    ap.add_argument("--ompl-simplify", type=float, default=1.0, help="simplifySolution time limit (s)")
    ap.add_argument("--bit-times", default="1,10", help="BIT* budgets (s) of planners d and e")
    ap.add_argument("--peer-tasks", type=int, default=None, help="run the OMPL peers on this many tasks (spread evenly; default all)")
    ap.add_argument("--feasibility-time", type=float, default=0.0,
                    help="budget (s) per task of each independent feasibility oracle, per stage for decoupled (0: off)")
    ap.add_argument("--feasibility-methods", default="decoupled",
                    help="comma-separated oracles, run in this order (each skips tasks an earlier one proved): decoupled "
                    "(RRT-Connect: drive with the arm held, then reach with the base standing), bitstar (BIT* in Reeds-Shepp x R^6)")  # fmt: skip
    ap.add_argument("--feasibility-tasks", type=int, default=None, help="decide feasibility on this many tasks (spread evenly; default all)")
    ap.add_argument("--feasibility-cuspfree", action="store_true",
                    help="also run the drive-then-reach oracle with a forward-only (Dubins) drive on every judged task: "
                    "high quality over the tasks where a path without a cusp exists")
    ap.add_argument("--feasibility-workers", type=int, default=1,
                    help="processes for the feasibility oracles (scenes in parallel; about 5 s per task and oracle on one core), "
                    "on all the cores this process may use, --cpu notwithstanding")
    ap.add_argument("--cpu", type=int, default=None, help="pin the process to this CPU (default: the last CPU of the affinity set; -1: don't pin)")
    ap.add_argument("--sample-workers", type=int, default=1, help="processes for task sampling only (planning is always one process)")
    ap.add_argument("--rerender", type=Path, default=None, metavar="JSON", help="recompute the summary and Markdown from a results JSON's records")
    ap.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                    help="override a top-level [planner] setting of the expert, e.g. astar_cuspfree_expansions=3000 (repeatable)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        planner_options = _planner_options(args.planner_option)
    except Exception as e:  # noqa: BLE001 - a bad KEY=VALUE is the user's, one line
        ap.error(f"--planner-option: {e}")
    planners = "".join(p.strip() for p in args.planners.split(",") if p.strip())
    if set(planners) - set("arbcde") or not planners:
        ap.error(f"--planners: use a comma-separated subset of a,r,b,c,d,e (got {args.planners!r})")
    if args.tasks < 1 or args.scenes < 1:
        ap.error("--tasks and --scenes must be >= 1")
    for name in ("peer_tasks", "feasibility_tasks"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.feasibility_workers < 1:
        ap.error("--feasibility-workers must be >= 1")
    if args.feasibility_cuspfree and args.feasibility_time <= 0:
        ap.error("--feasibility-cuspfree needs a --feasibility-time budget (> 0)")
    if args.feasibility_time < 0 or args.ompl_time <= 0 or args.ompl_simplify < 0:
        ap.error("--feasibility-time, --ompl-time and --ompl-simplify must be positive (--feasibility-time 0: off)")
    bit_times = _floats(args.bit_times, 2, "--bit-times", ap)
    methods = tuple(m.strip() for m in args.feasibility_methods.split(",") if m.strip())
    if not methods or set(methods) - set(FEASIBILITY_METHODS) or len(set(methods)) < len(methods):
        ap.error(f"--feasibility-methods: use a comma-separated subset of {','.join(FEASIBILITY_METHODS)} (got {args.feasibility_methods!r})")
    if args.rerender is not None:
        return rerender(args.rerender, args.out)
    pinned = None
    if args.cpu != -1 and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        if args.cpu is not None and args.cpu not in cpus:
            ap.error(f"--cpu {args.cpu}: not in this process's CPUs {cpus}")
        pinned = args.cpu if args.cpu is not None else cpus[-1]
    import warnings

    warnings.filterwarnings("ignore")
    res = run_benchmark(args.tasks, args.scenes, args.seed, planners, None if args.no_cache else args.cache_dir,
                        args.ompl_time, args.ompl_simplify, bit_times, args.peer_tasks, args.feasibility_time,
                        args.feasibility_tasks, not args.no_progress, args.sample_workers, pinned, planner_options, methods,
                        args.feasibility_cuspfree, args.feasibility_workers)  # fmt: skip
    command = "PYTHONPATH=. python benchmarks/bench_planner.py " + " ".join(sys.argv[1:] if argv is None else argv)
    mach = machine()
    res["meta"].update(command=command, machine=mach, git_head=_git_head(), load_end=load_average())
    md = TITLE + report_md(res, command, mach)
    print(md)
    _write(res, md, args.out)
    return 0


def _planner_options(items: list[str]) -> dict:
    """``["key=value", ...]`` -> {key: value} for ``PlannerConfig``, each value parsed as TOML and
    the whole checked by building the config (unknown keys and bad values are one-line errors)."""
    import tomllib

    from planner.config import PlannerConfig

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"expected KEY=VALUE, got {item!r}")
        out[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
    if out:
        PlannerConfig.from_dict({**PlannerConfig().to_dict(), **out})
    return out


def _git_head() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


if __name__ == "__main__":
    rc = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # OMPL's nanobind bindings print spurious "leaked instance" reports at interpreter
    # shutdown; everything is written, so skip the teardown.
    os._exit(rc)
