"""The benchmark's figures and its Markdown report.

Why two denominators: "high quality over all sampled tasks" counts tasks no planner can
solve against the planner; "over independently feasible tasks" (an oracle other than the
expert found an Appendix-B path, ``runner.feasibility``) does not, and does not depend on the
planner being measured. Both are reported; the second only where feasibility was run.
"""

from __future__ import annotations

import math
import os
import platform
import subprocess
from collections import Counter

import numpy as np

METRICS = ("min_clearance_m", "smoothness", "base_path_length_m", "arm_path_length_rad", "max_curvature_per_m", "max_slip")


def _rate(xs: list, key: str) -> float:
    return float(np.mean([x[key] for x in xs])) if xs else math.nan


def summarize(records: list[dict], planners: str) -> dict:
    """Per-planner figures. Metric means are over the trajectories the planner returned;
    ``common_*`` over the tasks on which every planner in the run returned one; ``*_feasible``
    over the tasks independent feasibility found feasible (records with ``feasible``)."""
    from planner.quality import DEFECTS

    out = {}
    for p in planners:
        rows = [r for r in records if p in r]
        if not rows:
            continue
        rs = [r[p] for r in rows]
        times = np.array([x["time_s"] for x in rs])
        ret = [x for x in rs if x["returned"]]
        s: dict = {"tasks": len(rs), "time_median_s": float(np.median(times)), "time_p95_s": float(np.percentile(times, 95)),
                   "time_max_s": float(times.max()), "cpu_median_s": float(np.median([x["cpu_s"] for x in rs])),
                   "returned": len(ret), "success_rate": _rate(rs, "success"), "high_quality_rate": _rate(rs, "high_quality"),
                   "label_s_median": float(np.median([x["label_s"] for x in rs])),
                   "status_counts": dict(Counter(str(x["status"]) for x in rs).most_common())}  # fmt: skip
        judged = [(r, x) for r, x in zip(rows, rs) if "feasible" in r]
        feas = [x for r, x in judged if r["feasible"]]
        s["feasibility_judged"], s["feasible_tasks"] = len(judged), len(feas)
        s["success_rate_feasible"], s["high_quality_rate_feasible"] = _rate(feas, "success"), _rate(feas, "high_quality")
        s["dense_success_rate"] = _rate(rs, "dense_success")
        s["success_on_infeasible"] = int(sum(x["success"] for r, x in judged if not r["feasible"]))
        cf = [(r, x) for r, x in zip(rows, rs) if "cuspfree_feasible" in r]
        cff = [x for r, x in cf if r["cuspfree_feasible"]]
        s["cuspfree_judged"], s["cuspfree_tasks"] = len(cf), len(cff)
        s["high_quality_rate_cuspfree"] = _rate(cff, "high_quality")
        s["high_quality_without_cuspfree_path"] = int(sum(x["high_quality"] for r, x in cf if not r["cuspfree_feasible"]))
        if p in ("a", "r"):
            s["converged_rate"] = _rate(rs, "converged")
            s["frontend_median_s"] = float(np.median([x["frontend_s"] for x in rs]))
            s["backend_median_s"] = float(np.median([x["backend_s"] for x in rs]))
            s["backend_p95_s"] = float(np.percentile([x["backend_s"] for x in rs], 95))
            s["frontend_share"] = float(np.sum([x["frontend_s"] for x in rs]) / max(np.sum(times), 1e-12))
            s["iterations_median"] = float(np.median([x["iterations"] for x in rs]))
        if p == "r":
            s["repair_tried"] = int(sum(bool(x.get("repair")) for x in rs))
            s["repaired"] = int(sum(bool(x.get("repaired")) for x in rs))
            s["repaired_by"] = dict(Counter(x["repair"][-1]["step"] for x in rs if x.get("repaired")).most_common())
        if "plan_s" in rs[0]:
            s["plan_median_s"] = float(np.median([x["plan_s"] for x in rs]))
            s["simplify_median_s"] = float(np.median([x["simplify_s"] for x in rs]))
        for k in METRICS:
            v = [x["metrics"][k] for x in ret if math.isfinite(x["metrics"][k])]
            s[f"mean_{k}"] = float(np.mean(v)) if v else math.nan
        dc = Counter(d for x in ret for d in x["defects"])
        s["defects"] = {d: int(dc.get(d, 0)) for d in DEFECTS}
        s["no_trajectory"] = len(rs) - len(ret)
        out[p] = s
    common = [r for r in records if all(p in r and r[p]["returned"] for p in out)]
    for p, s in out.items():
        s["common_tasks"] = len(common)
        for k in ("min_clearance_m", "smoothness", "base_path_length_m", "arm_path_length_rad"):
            s[f"common_mean_{k}"] = float(np.mean([r[p]["metrics"][k] for r in common])) if common else math.nan
    return out


def fmt(v, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec)


def pct(v) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{100 * v:.1f} %"


def table(summary: dict, planners: str, names: dict[str, str]) -> str:
    from planner.quality import DEFECTS

    cols = [p for p in planners if p in summary]
    lines = ["| | " + " | ".join(f"({p}) {names[p]}" for p in cols) + " |", "|---" * (len(cols) + 1) + "|"]

    def row(name, fn):
        lines.append(f"| {name} | " + " | ".join(fn(summary[p], p) for p in cols) + " |")

    def split(s, p):
        if p in ("a", "r"):
            return f"{s['frontend_median_s']:.3f} / {s['backend_median_s']:.3f}"
        if "plan_median_s" in s:
            return f"plan {s['plan_median_s']:.3f} / simplify {s['simplify_median_s']:.3f}"
        return "(all front end)"

    row("tasks", lambda s, p: str(s["tasks"]))
    row("median time / trajectory (s)", lambda s, p: fmt(s["time_median_s"], ".3f"))
    row("p95 time / trajectory (s)", lambda s, p: fmt(s["time_p95_s"], ".3f"))
    row("max time (s)", lambda s, p: fmt(s["time_max_s"], ".3f"))
    row("median CPU time (s)", lambda s, p: fmt(s["cpu_median_s"], ".3f"))
    row("  of which: front end / back end, median (s)", split)
    row("trajectory returned", lambda s, p: f"{s['returned']} / {s['tasks']}")
    row("success (Appendix B criterion), all tasks", lambda s, p: pct(s["success_rate"]))
    row("  success of the dense path, before the 50-waypoint chunk", lambda s, p: pct(s["dense_success_rate"]))
    row("**high quality** (solved + no defect), all tasks", lambda s, p: pct(s["high_quality_rate"]))
    row("independently feasible tasks (of those judged)", lambda s, p: f"{s['feasible_tasks']} of {s['feasibility_judged']}")
    row("success on independently feasible tasks", lambda s, p: pct(s["success_rate_feasible"]))
    row("**high quality** on independently feasible tasks", lambda s, p: pct(s["high_quality_rate_feasible"]))
    row("successes on tasks judged infeasible", lambda s, p: str(s["success_on_infeasible"]))
    if any(s.get("cuspfree_judged") for s in summary.values()):
        row("tasks with an independent cusp-free path (one drive direction)", lambda s, p: f"{s['cuspfree_tasks']} of {s['cuspfree_judged']}")
        row("**high quality** on tasks with a cusp-free path", lambda s, p: pct(s["high_quality_rate_cuspfree"]))
        row("high quality on tasks without one (a path the oracle missed)", lambda s, p: str(s["high_quality_without_cuspfree_path"]))
    row("converged (IPOPT)", lambda s, p: pct(s["converged_rate"]) if p in ("a", "r") else "n/a")
    if "r" in cols:
        row("repair ladder: plans rejected / repaired", lambda s, p: f"{s['repair_tried']} / {s['repaired']}" if p == "r" else "n/a")
    row("mean exact clearance (m) †", lambda s, p: fmt(s["mean_min_clearance_m"], ".4f"))
    row("mean smoothness (m², lower = smoother) †", lambda s, p: fmt(s["mean_smoothness"], ".2e"))
    row("mean base path length (m) †", lambda s, p: fmt(s["mean_base_path_length_m"], ".2f"))
    row("mean arm path length (rad) †", lambda s, p: fmt(s["mean_arm_path_length_rad"], ".2f"))
    row("mean max curvature (1/m) †", lambda s, p: fmt(s["mean_max_curvature_per_m"], ".2f"))
    row("mean max slip ratio †", lambda s, p: fmt(s["mean_max_slip"], ".3f"))
    for d in DEFECTS:
        row(f"defect: {d} †", lambda s, p, d=d: str(s["defects"][d]))
    n_common = summary[cols[0]]["common_tasks"]
    row(f"on the {n_common} tasks every planner returned a trajectory: clearance (m)", lambda s, p: fmt(s["common_mean_min_clearance_m"], ".4f"))
    row("  … smoothness (m²)", lambda s, p: fmt(s["common_mean_smoothness"], ".2e"))
    row("  … base / arm path length (m / rad)",
        lambda s, p: f"{fmt(s['common_mean_base_path_length_m'], '.2f')} / {fmt(s['common_mean_arm_path_length_rad'], '.2f')}")  # fmt: skip
    return "\n".join(lines) + "\n\n† over the trajectories each planner returned. Every trajectory is labelled on its 50-waypoint chunk, as stored."


def machine() -> str:
    model = platform.processor() or "unknown"
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines():
            if line.startswith("Model name"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    aff = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{model}, {os.cpu_count()} cores ({aff} in this process's affinity), {platform.machine()}, python {platform.python_version()}"


def load_average() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg()) + " (1 / 5 / 15 min)"
    except OSError:  # pragma: no cover
        return "unknown"


def report_md(result: dict, command: str, mach: str) -> str:
    meta, summ = result["meta"], result["summary"]
    ts = meta["task_set"]
    md = [f"Command: `{command}`", "", f"Machine: {mach}; one process, single-threaded (OMP/MKL/OPENBLAS threads = 1)"
          + (f", pinned to CPU {meta['pinned_cpu']}" if meta.get("pinned_cpu") is not None else "")
          + (f"; load average at the end {meta['load_end']}" if meta.get("load_end") else "") + ".", ""]  # fmt: skip
    md.append(table(summ, meta["planners"], meta["names"]))
    md += [""]
    if meta.get("peers"):
        md.append(f"OMPL {meta['ompl']} (pip `ompl`), peers on {meta['peer_tasks']} of the {ts['n_tasks']} tasks (spread evenly): "
                  + "; ".join(f"({p}) {d}" for p, d in meta["peers"].items())
                  + ". State space: ReedsSheppStateSpace (turning radius 1/κ_max, forward and reverse) × the 6 arm joints "
                  "(RealVectorStateSpace in their limits), start = task.start_q, goal = task.goal_q; validity = joint limits + the "
                  "labeller's fcl world, robot hulls and self-collision pairs; motions checked so no robot point moves more than "
                  "1.5 cm between checks (`benchmarks/planner_bench/peers.py`).")  # fmt: skip
    elif set(meta["planners"]) & set("cde"):
        md.append(f"OMPL could not be imported ({meta.get('ompl_error')}); the OMPL peers did not run.")
    if meta.get("feasibility"):
        f = meta["feasibility"]
        oracles = f.get("peers") or {"bitstar": f.get("peer")}  # results written before the drive-then-reach oracle
        proven = f.get("proven_by", {})
        md.append(f"\nIndependent feasibility on {f['tasks']} tasks (spread evenly), {f['wall_s']:.0f} s wall this run (verdicts cached "
                  "per task), by " + "; then ".join(f"{m} ({d}{', proved ' + str(proven[m]) if m in proven else ''})" for m, d in oracles.items())
                  + ". A task is feasible when an oracle's path, or a path of one of the run's OMPL peers, meets Appendix B (judged on "
                  "the dense path). The expert's own success does not enter it.")  # fmt: skip
        if f.get("cuspfree_peer"):
            md.append(f"Cusp-free paths: {f['cuspfree_peer']}, on every judged task. A cusp (a change of drive direction) is a kink of "
                      "the stored chunk (`non_smooth`), so these are the tasks on which a high-quality plan is possible as far as an "
                      "independent planner can tell.")  # fmt: skip
    md += ["", "Not part of the solve time:", ""]
    md.append(f"- task set: {ts['n_tasks']} tasks over {meta['n_scenes']} procedural scenes (seeds 0..{meta['n_scenes'] - 1}), task seed {meta['seed']}; "
              f"{'loaded from the cache' if ts['cached'] else 'sampled'} in {ts['load_or_sample_s']:.1f} s ({ts['sample_workers']} sampling process(es)). Sampling: "
              f"{ts['sampling_s_total']:.1f} s total for the kept tasks, median {fmt(ts['sampling_s_per_task_median'], '.2f')} s per kept task; "
              f"IK {ts['ik_s']:.1f} s over {ts['ik_calls']} `ik.solve` calls; {ts['failed_draws']} `make_task` calls returned None.")  # fmt: skip
    md.append(f"- task rejections (per attempt, by reason): {ts['rejections']}")
    md.append(f"- scene build (generate + ESDF + floor): median {np.median(ts['scene_build_s']):.2f} s; robot + ExpertPlanner (NLP) build {meta['nlp_build_s']:.1f} s")
    if meta.get("planner_options"):
        md.append("- expert planner options (over the defaults): " + ", ".join(f"`{k} = {v}`" for k, v in meta["planner_options"].items()))
    lab = ", ".join(f"({p}) {summ[p]['label_s_median']:.3f} s" for p in meta["planners"] if p in summ)
    md.append(f"- labelling (`label` on the 50-waypoint chunk, exact fcl with distances), median per trajectory: {lab}")
    if "a" in summ:
        a = summ["a"]
        md.append(f"- (a) time split: front end {100 * a['frontend_share']:.1f} % of the total, back end (IPOPT) the rest; back end median "
                  f"{a['backend_median_s']:.3f} s, p95 {a['backend_p95_s']:.3f} s; median {a['iterations_median']:.0f} IPOPT iterations")  # fmt: skip
    if "r" in summ:
        r = summ["r"]
        md.append(f"- (r) the repair ladder ({', '.join(f'{k} = {v}' for k, v in (meta.get('repair') or {}).items())}): "
                  f"{r['repair_tried']} plans rejected by the chunk's label, {r['repaired']} repaired, by the step: {r['repaired_by']}; "
                  "its first plan is (a)'s, and its time includes every re-plan and label check")  # fmt: skip
    for p in meta["planners"]:
        if p in summ:
            md.append(f"- ({p}) statuses: {summ[p]['status_counts']}")
    by = frontend_breakdown(result["records"])
    if by:
        md += ["", "(a) by what the front end's hybrid A* returned (a cusp, a change of drive direction, is a kink of the "
               "stored chunk: `non_smooth`):", "", "| front end | tasks | high quality | median time (s) | top defects |",
               "| --- | --- | --- | --- | --- |"]  # fmt: skip
        for k, v in by.items():
            md.append(f"| {k} | {v['tasks']} | {v['high_quality']} ({100 * v['high_quality'] / v['tasks']:.0f} %) | "
                      f"{v['median_time_s']:.3f} | {v['defects']} |")
    return "\n".join(md) + "\n"


def frontend_breakdown(records: list[dict]) -> dict:
    """The expert's records grouped by the front end's outcome (lattice path without / with cusps,
    a cusp-free retry, a last resort, the grid fallback): tasks, high quality, median time,
    defect counts."""
    groups: dict[str, list] = {}
    for r in records:
        a = r.get("a")
        if not a or a.get("astar_reason") is None:
            continue
        reason = a["astar_reason"]
        retry_after = "a cusp" if a.get("astar_first_reason") == "ok" else "the budget"
        first = "a cusp" if a.get("astar_first_reason") == "ok" else a.get("astar_first_reason")
        key = {"ok": "lattice path, no cusp" if not a.get("astar_cusps") else "lattice path with cusp(s)",
               "ok_cuspfree": f"cusp-free retry after {retry_after}", "budget_grid_fallback": "budget spent: grid fallback",
               # the last resorts (planner.config.LAST_RESORTS), after what the first search returned
               "ok_tight_cuspfree": f"last resort: cusp-free on the tight box, after {first}",
               "ok_tight": f"last resort: tight box, may reverse, after {first}",
               "ok_long": f"last resort: long search, may reverse, after {first}"}.get(reason, reason)
        groups.setdefault(key, []).append(a)
    out = {}
    for k, rows in groups.items():
        defects: dict[str, int] = {}
        for a in rows:
            for d in a["defects"]:
                defects[d] = defects.get(d, 0) + 1
        out[k] = {"tasks": len(rows), "high_quality": sum(bool(a["high_quality"]) for a in rows),
                  "median_time_s": float(np.median([a["time_s"] for a in rows])),
                  "defects": ", ".join(f"{d} {n}" for d, n in sorted(defects.items(), key=lambda t: -t[1])[:3]) or "-"}
    return out
