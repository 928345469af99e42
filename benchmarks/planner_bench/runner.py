"""Running the benchmark: every planner on the same tasks, every trajectory judged the same way.

Planners (one letter each on the command line):

* ``a``: the expert, ``planner.plan(scene, task, "converged")`` (front end + IPOPT);
* ``b``: its front end alone (the hybrid A* + IK-blend guess used as the trajectory);
* ``c``: OMPL RRT-Connect + ``simplifySolution`` in Reeds-Shepp x R^6 (``peers.py``);
* ``d``, ``e``: OMPL BIT* (path-length objective) at a short and a long budget.

Why one judge for all: each planner's trajectory becomes what the dataset would store,
the 50-waypoint arc-length chunk (``datagen.chunks.resample`` at float32, as
``datagen.generate.rows.make_chunk``), and is labelled on it by ``planner.quality.label``;
"converged" is the expert's IPOPT convergence, a peer's exact solution, the front end's
having found a path.

Feasibility is decided independently of the expert (``feasibility``): a task is feasible
when an oracle (``FEASIBILITY_METHODS``: drive-then-reach RRT-Connect, or BIT* in the
9-D compound space) or one of the OMPL peers of the run finds a path that meets Appendix B.
Without it, "feasible" would be "some planner in the run succeeded", which, with the expert
the only planner that succeeds often, is the expert's own success.

Solve time is per trajectory, single-threaded, wall clock (CPU time recorded too); task
sampling, scene building, NLP building and labelling are reported apart.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .peers import DecoupledPeer, OMPLPeer, ompl_available
from .tasks import load_or_sample_tasks, progress_bar, source_hash

DENSE_PER_SEGMENT = 10  # plan.dense() default, as the generator's dense_per_segment
PEERS = ("c", "d", "e")
EXPERTS = ("a", "r")  # the expert as the generator runs it, and with its repair ladder
PLANNERS = "arbcde"
#: what a cached feasibility verdict depends on besides the task set
FEASIBILITY_SOURCES = ("benchmarks/planner_bench/peers.py", "planner/quality.py", "datagen/chunks.py")


def planner_names(bit_times: tuple[float, float] = (1.0, 10.0)) -> dict[str, str]:
    return {"a": "expert planner (A* + IPOPT)", "r": "expert + repair ladder", "b": "front end alone", "c": "OMPL RRT-Connect + simplify (RS x R6)",
            "d": f"OMPL BIT* {bit_times[0]:g} s (RS x R6)", "e": f"OMPL BIT* {bit_times[1]:g} s (RS x R6)"}  # fmt: skip


@dataclass
class Context:
    robot: object
    planner: object
    peers: dict = field(default_factory=dict)  # letter -> OMPLPeer


def metrics_dict(m) -> dict:
    return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in m.as_dict().items()}


def judge(robot, world, checker, task, dense_q: np.ndarray | None, solved: bool) -> dict:
    """The dataset's 50-waypoint chunk of ``dense_q`` (the start held still when there is no
    trajectory), labelled: success (Appendix B), high quality, defects, metrics, label time."""
    from datagen.chunks import H_DEFAULT, MIN_BASE_PATH_M, resample
    from planner.quality import evaluate_trajectory, label

    if dense_q is None:
        stored = np.repeat(np.asarray(task.start_q, float)[None], H_DEFAULT, axis=0)
    else:
        stored = resample(dense_q, H_DEFAULT, task.start_q, MIN_BASE_PATH_M).q.astype(np.float32).astype(np.float64)
    t0 = time.perf_counter()
    lab = label(robot, world, stored, task, bool(solved and dense_q is not None), checker)
    t_lab = time.perf_counter() - t0
    # diagnostic: the dense path before the chunk (a cusp inside one chunk segment reads as
    # a curvature / slip defect of the chunk, which is what a controller would be given)
    dense = evaluate_trajectory(robot, world, dense_q, task.target_goal_points, task.target_T, checker) if dense_q is not None else None
    return {"returned": dense_q is not None, "success": bool(lab.metrics.success), "high_quality": lab.quality == "high",
            "defects": list(lab.defects), "metrics": metrics_dict(lab.metrics), "label_s": t_lab,
            "dense_success": bool(dense is not None and dense.success), "dense_defects": list(dense.defects) if dense else []}  # fmt: skip


def run_peer(peer: OMPLPeer, robot, scene, world, checker, task) -> dict:
    try:
        r = peer.solve(scene, world, checker, task)
    except Exception as e:  # noqa: BLE001 - recorded as that task's status, like plan() does
        r = {"status": f"error:{type(e).__name__}: {e}", "exact": False, "plan_s": 0.0, "simplify_s": 0.0, "time_s": 0.0,
             "cpu_s": 0.0, "path": None, "states_raw": 0, "states_out": 0, "state_checks": 0, "motion_checks": 0}  # fmt: skip
    path = r.pop("path")
    return {**r, **judge(robot, world, checker, task, path, r["exact"])}


def run_expert(ctx: Context, scene, world, checker, task, repair: bool) -> dict:
    """The expert's record; ``repair``: with the repair ladder, whose ``accept`` is the label
    this benchmark gives (the chunk's defects), its checks counted in the time."""
    robot, planner = ctx.robot, ctx.planner

    def accept(plan) -> list[str]:
        return judge(robot, world, checker, task, plan.dense(DENSE_PER_SEGMENT), plan.success)["defects"]

    c0 = time.process_time()
    plan = planner.plan(scene, task, "converged", accept=accept if repair else None)
    cpu = time.process_time() - c0
    returned = plan.guess is not None and not plan.status.startswith("error")
    dense = plan.dense(DENSE_PER_SEGMENT) if returned else None
    rec = {"time_s": plan.frontend_time_s + plan.solve_time_s + plan.check_time_s, "frontend_s": plan.frontend_time_s,
           "backend_s": plan.solve_time_s, "check_s": plan.check_time_s, "cpu_s": cpu, "status": plan.status,
           "converged": bool(plan.success), "iterations": plan.iterations, "astar_expansions": plan.info.get("astar_expansions"),
           "astar_reason": plan.info.get("astar_reason"), "astar_cusps": plan.info.get("astar_cusps"),
           "astar_first_reason": plan.info.get("astar_first_reason"), "astar_first_cusps": plan.info.get("astar_first_cusps"),
           "constraint_violation": float(plan.constraint_violation),
           **judge(robot, world, checker, task, dense, plan.success)}  # fmt: skip
    if repair:
        rec["repair"] = plan.info.get("repair", [])
        rec["repaired"] = bool(plan.info.get("repaired", False))
    return rec


def run_task(ctx: Context, scene, world, checker, task, planners: str) -> dict:
    from planner.expert import dense_trajectory

    robot, planner = ctx.robot, ctx.planner
    rec = {"task_id": task.task_id, "scene_id": task.scene_id, "seed": task.seed, "region": task.region,
           "start_goal_distance_m": float(np.linalg.norm(task.start_q[:2] - task.target_T[:2, 3]))}  # fmt: skip
    for p in EXPERTS:
        if p in planners:
            rec[p] = run_expert(ctx, scene, world, checker, task, repair=p == "r")
    if "b" in planners:
        rng = np.random.default_rng(task.seed)
        c0, t0 = time.process_time(), time.perf_counter()
        try:
            guess, _, reason, info = planner.front_end(scene, task, rng)
        except Exception as e:  # noqa: BLE001 - recorded, like plan() does
            guess, reason, info = None, f"error:{type(e).__name__}", {}
        t_front, cpu = time.perf_counter() - t0, time.process_time() - c0
        dense = dense_trajectory(guess, DENSE_PER_SEGMENT) if guess is not None else None
        rec["b"] = {"time_s": t_front, "cpu_s": cpu, "status": reason, "astar_expansions": info.get("astar_expansions"),
                    **judge(robot, world, checker, task, dense, guess is not None)}  # fmt: skip
    for p in PEERS:
        if p in planners and p in ctx.peers:
            rec[p] = run_peer(ctx.peers[p], robot, scene, world, checker, task)
    return rec


def scenes_of(robot, tasks):
    """(scene, world, checker, tasks) per scene in task order, each scene rebuilt from its seed."""
    from datagen.scenes import generate
    from planner.quality import Checker

    groups: dict[str, list] = {}
    for t in tasks:
        groups.setdefault(t.scene_id, []).append(t)
    for sid, group in groups.items():
        scene = generate(int(sid.split("-")[-1]))
        assert scene.id == sid, (scene.id, sid)
        world = scene.collision_world()
        yield scene, world, Checker(robot, world), group


def feasibility_subset(tasks: list, n: int) -> list:
    """``n`` tasks spread evenly over the task list (every scene represented), in order."""
    if n >= len(tasks):
        return list(tasks)
    idx = np.unique(np.linspace(0, len(tasks) - 1, n).round().astype(int))
    return [tasks[i] for i in idx]


def feasibility_key(n_tasks: int, n_scenes: int, seed: int) -> str:
    """Names a task set's cached feasibility verdicts (with the sources they depend on)."""
    return f"n{n_tasks}_m{n_scenes}_s{seed}_{source_hash(FEASIBILITY_SOURCES)}"


#: independent feasibility oracles (``--feasibility-methods``): name -> peer factory(robot, budget s, seed)
FEASIBILITY_METHODS = {
    "decoupled": lambda robot, t, seed: DecoupledPeer(robot, t, seed=seed),
    "bitstar": lambda robot, t, seed: OMPLPeer(robot, "bitstar", t, seed=seed),
}
#: every oracle by name: the selectable ones and the cusp-free drive-then-reach
ORACLES = {**FEASIBILITY_METHODS, "cusp-free": lambda robot, t, seed: DecoupledPeer(robot, t, seed=seed, forward_only=True)}

_WORKER: dict = {}  # per oracle-pool process: the robot and the oracles it has built


def _judge_group(peer, robot, tasks: list):
    """Yield each task's oracle record (the peer record plus ``feasible``), scene by scene."""
    for scene, world, checker, group in scenes_of(robot, tasks):
        for task in group:
            r = run_peer(peer, robot, scene, world, checker, task)
            yield {"task_id": task.task_id, "feasible": bool(r["dense_success"]), **r}


def _oracle_worker(job: tuple) -> list[dict]:
    """One scene's tasks in a pool process: ``job = ((oracle name, budget s, seed), tasks)``."""
    spec, tasks = job
    if "robot" not in _WORKER:
        from planner.robot import load_robot

        _WORKER["robot"] = load_robot()
    robot = _WORKER["robot"]
    if spec not in _WORKER:
        _WORKER[spec] = ORACLES[spec[0]](robot, spec[1], spec[2])
    return list(_judge_group(_WORKER[spec], robot, tasks))


def _verdicts(name: str, time_s: float, seed: int, robot, tasks: list, cache: Path | None, progress: bool, workers: int = 1) -> dict:
    """``{task_id: record}`` of the oracle ``name`` (``ORACLES``) on ``tasks``: the peer record
    plus ``feasible`` (its dense path meets Appendix B), read from the JSONL ``cache`` where
    known, else planned and appended to it at once (a stopped run resumes where it was).
    ``workers`` > 1: scenes are judged in that many spawned processes (an oracle takes
    about 5 s per task, so 150 tasks take half an hour on one core)."""
    import json

    done: dict = {}
    if cache is not None and cache.exists():
        for line in cache.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[r["task_id"]] = r
    todo = [t for t in tasks if t.task_id not in done]
    groups: dict[str, list] = {}
    for t in todo:
        groups.setdefault(t.scene_id, []).append(t)
    bar = progress_bar(len(todo), f"feasibility ({name}{f', {workers} workers' if workers > 1 else ''})", progress)

    def keep(r: dict) -> None:
        done[r["task_id"]] = r
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            with open(cache, "a") as f:
                f.write(json.dumps(_jsonable(r)) + "\n")
        bar.update(1)

    try:
        if workers > 1 and len(groups) > 1:
            from concurrent.futures import as_completed

            from datagen.generate.executors import spawn_pool

            with spawn_pool(min(workers, len(groups))) as pool:
                futs = [pool.submit(_oracle_worker, ((name, float(time_s), int(seed)), g)) for g in groups.values()]
                for fut in as_completed(futs):
                    for r in fut.result():
                        keep(r)
        else:
            for r in _judge_group(ORACLES[name](robot, time_s, seed), robot, todo):
                keep(r)
    finally:
        bar.close()
    return {t.task_id: done[t.task_id] for t in tasks if t.task_id in done}


def feasibility(robot, tasks: list, time_s: float, seed: int, cache_dir: Path | None, key: str, progress: bool = True,
                methods: tuple[str, ...] = ("decoupled",), cuspfree: bool = False, workers: int = 1) -> dict:  # fmt: skip
    """Independent feasibility: each oracle of ``methods`` (``FEASIBILITY_METHODS``) with a
    budget of ``time_s`` per task (per stage for ``decoupled``); ``{task_id: record}`` with
    ``feasible`` (some oracle's path meets Appendix B), ``proven_by`` and each oracle's record
    under its name. An oracle skips the tasks an earlier one has proven.

    ``cuspfree``: also run the drive-then-reach oracle with a forward-only (Dubins) drive on
    every task: ``cuspfree_feasible`` says a path without a cusp exists, the tasks on which
    a high-quality plan is possible at all (a cusp is a ``non_smooth`` kink of the chunk).

    A path is judged as a path (``dense_success``: Appendix B on the dense configurations the
    oracle returned), not as the dataset's 50-waypoint chunk: the question is whether the
    task can be done, and the chunk's resampling is the expert's format. Verdicts are cached
    under ``cache_dir`` per oracle (``key`` names the task set); ``workers``: processes per
    oracle (``_verdicts``)."""
    unknown = [m for m in methods if m not in FEASIBILITY_METHODS]
    if unknown:
        raise ValueError(f"feasibility methods must be among {sorted(FEASIBILITY_METHODS)}, got {unknown}")

    def cache(tag: str) -> Path | None:
        return cache_dir / f"feasibility_{key}_{tag}{time_s:g}s.jsonl" if cache_dir is not None else None

    out: dict = {t.task_id: {"task_id": t.task_id, "feasible": False} for t in tasks}
    for m in methods:
        todo = [t for t in tasks if not out[t.task_id]["feasible"]]
        for tid, r in _verdicts(m, time_s, seed, robot, todo, cache(m), progress, workers).items():
            out[tid][m] = r
            out[tid]["feasible"] |= bool(r["feasible"])
    for r in out.values():
        r["proven_by"] = [m for m in methods if m in r and r[m]["feasible"]]
    if cuspfree:
        for tid, r in _verdicts("cusp-free", time_s, seed, robot, tasks, cache("dubins"), progress, workers).items():
            out[tid]["cuspfree"] = r
            out[tid]["cuspfree_feasible"] = bool(r["feasible"])
            out[tid]["feasible"] |= bool(r["feasible"])
    return out


def _jsonable(o):
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    return o


def run_benchmark(n_tasks: int = 100, n_scenes: int = 5, seed: int = 0, planners: str = "abc", cache_dir: Path | None = None,
                  ompl_time_s: float = 2.0, ompl_simplify_s: float = 1.0, bit_times: tuple[float, float] = (1.0, 10.0),
                  peer_tasks: int | None = None, feasibility_time_s: float = 0.0, feasibility_tasks: int | None = None,
                  progress: bool = True, sample_workers: int = 1, pin_cpu: int | None = None,
                  planner_options: dict | None = None, feasibility_methods: tuple[str, ...] = ("decoupled",),
                  cuspfree: bool = False, feasibility_workers: int = 1) -> dict:  # fmt: skip
    """The benchmark's core: sample / load tasks, solve them with ``planners`` (a subset of
    "arbcde"), label everything; with ``feasibility_time_s > 0`` decide feasibility with the oracles
    ``feasibility_methods`` on ``feasibility_tasks`` of them (all by default). ``peer_tasks``: the OMPL peers run on
    that evenly spread subset only (all by default). ``planner_options``: top-level
    ``PlannerConfig`` overrides for the expert (the task set is sampled with the defaults, so
    runs with different options plan the same tasks). Returns ``{"records", "summary", "meta"}``."""
    from planner.config import REPAIR_STEPS
    from planner.expert import ExpertPlanner
    from planner.robot import load_robot

    from .report import summarize

    planners = "".join(p for p in PLANNERS if p in planners)
    meta: dict = {"n_tasks_requested": n_tasks, "n_scenes": n_scenes, "seed": seed, "planners": planners,
                  "names": planner_names(bit_times), "bit_times_s": list(bit_times)}  # fmt: skip
    t0 = time.perf_counter()
    robot = load_robot()
    planner = ExpertPlanner(robot)
    meta["nlp_build_s"] = time.perf_counter() - t0
    meta["planner_options"] = dict(planner_options or {})
    ctx = Context(robot, planner)
    want_ompl = bool(set(planners) & set(PEERS)) or feasibility_time_s > 0
    if want_ompl:
        ok, ver = ompl_available()
        meta["ompl"], meta["ompl_error"] = (ver, None) if ok else (None, ver)
        if ok:
            specs = {"c": ("rrtconnect", ompl_time_s), "d": ("bitstar", bit_times[0]), "e": ("bitstar", bit_times[1])}
            for p in PEERS:
                if p in planners:
                    ctx.peers[p] = OMPLPeer(robot, specs[p][0], specs[p][1], ompl_simplify_s, seed=seed)
            meta["peers"] = {p: ctx.peers[p].description for p in ctx.peers}
    t0 = time.perf_counter()
    ts, cached = load_or_sample_tasks(planner, n_tasks, n_scenes, seed, cache_dir, progress, sample_workers)
    meta["task_set"] = {"cached": cached, "load_or_sample_s": time.perf_counter() - t0, "n_tasks": len(ts["tasks"]),
                        "sampling_s_per_task_median": float(np.median(ts["sampling_s"])) if ts["sampling_s"] else None,
                        "sampling_s_total": float(np.sum(ts["sampling_s"])), "failed_draws": ts["failed_draws"],
                        "rejections": ts["rejections"], "ik_s": ts["ik_s"], "ik_calls": ts["ik_calls"],
                        "scene_build_s": ts["scene_build_s"], "per_scene": ts["per_scene"],
                        "sample_workers": ts.get("workers", 1)}  # fmt: skip
    tasks = ts["tasks"]
    options = dict(planner_options or {})
    if "r" in planners and not options.get("repair", {}).get("attempts"):  # (r): the whole ladder unless told
        options["repair"] = {**options.get("repair", {}), "attempts": len(REPAIR_STEPS)}
    if options:  # the expert under test plans with the overrides; the tasks stay the defaults'
        from planner.config import PlannerConfig

        ctx.planner = ExpertPlanner(robot, PlannerConfig.from_dict({**planner.cfg.to_dict(), **options}))
    meta["repair"] = ctx.planner.cfg.repair.to_dict() if "r" in planners else None
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if pin_cpu is not None and hasattr(os, "sched_setaffinity"):  # planning on one core (after any sampling pool)
        os.sched_setaffinity(0, {pin_cpu})
    meta["pinned_cpu"] = pin_cpu
    peer_ids = {t.task_id for t in feasibility_subset(tasks, peer_tasks or len(tasks))}
    meta["peer_tasks"] = len(peer_ids)
    records = []
    bar = progress_bar(len(tasks), "planning", progress)
    for scene, world, checker, group in scenes_of(robot, tasks):
        for task in group:
            todo = planners if task.task_id in peer_ids else planners.replace("c", "").replace("d", "").replace("e", "")
            records.append(run_task(ctx, scene, world, checker, task, todo))
            bar.update(1)
            if progress and "a" in records[-1]:
                bar.set_postfix_str(f"a {records[-1]['a']['time_s']:.2f}s {records[-1]['a']['status'][:18]}")
    bar.close()
    if feasibility_time_s > 0 and meta.get("ompl"):
        sub = feasibility_subset(tasks, feasibility_tasks or len(tasks))
        if feasibility_workers > 1 and cpus is not None:  # the oracle pool's processes inherit the cores it may use
            os.sched_setaffinity(0, cpus)
        t0 = time.perf_counter()
        feas = feasibility(robot, sub, feasibility_time_s, seed, cache_dir, feasibility_key(n_tasks, n_scenes, seed), progress,
                           feasibility_methods, cuspfree, feasibility_workers)  # fmt: skip
        meta["feasibility"] = {"time_s": feasibility_time_s, "tasks": len(sub), "wall_s": time.perf_counter() - t0,
                               "workers": feasibility_workers,
                               "methods": list(feasibility_methods),
                               "peers": {m: FEASIBILITY_METHODS[m](robot, feasibility_time_s, seed).description for m in feasibility_methods},
                               "proven_by": {m: sum(m in f["proven_by"] for f in feas.values()) for m in feasibility_methods}}  # fmt: skip
        if cuspfree:
            meta["feasibility"]["cuspfree_peer"] = ORACLES["cusp-free"](robot, feasibility_time_s, seed).description
        for r in records:  # feasible: an oracle or an OMPL peer of this run found a path that meets Appendix B (never the expert)
            if r["task_id"] in feas:
                r["feasible"] = bool(feas[r["task_id"]]["feasible"]) or any(r[p]["dense_success"] for p in PEERS if p in r)
                r["feasibility"] = feas[r["task_id"]]
                if "cuspfree_feasible" in feas[r["task_id"]]:
                    r["cuspfree_feasible"] = feas[r["task_id"]]["cuspfree_feasible"]
    return {"records": records, "summary": summarize(records, planners), "meta": meta}
