"""What one worker process does: run work units (sample, plan, label, build rows).

A worker keeps, for its lifetime, the robot, one ``ExpertPlanner`` (its NLPs take ~2 s to
build), the observation builder and the scenes it has seen. A unit's result is returned
as bytes (a Parquet table of its qualifying rows, with the per-candidate records in the
file metadata) so the driver commits it: the same code serves a local process pool and
Ray workers on other machines, which need no shared filesystem (a scene missing from
the local store is regenerated from its seed, which gives the same scene).

Per-task budgets (``planner/budget.py``; no signals): each candidate runs under a
budget of ``task_timeout_s`` that the planner checks between its stages and IPOPT bounds
with its own time limits. What decides rows are the deterministic caps (iterations,
expansions, attempts); a candidate that runs past its budget (a loaded machine) is run
again at once with twice the budget, up to ``TIMEOUT_RETRIES`` times, so load costs time
and not rows. Only a candidate that exceeds every budget is recorded as ``timeout``; the
run report counts both. A worker stuck inside native code (no stage seam reached) is
ended from outside by the executor's watchdog, which reads the candidate marker ``mark``
writes (``executors.py``).
"""

from __future__ import annotations

import io
import json
import os
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from datagen.generate.config import Pipeline
from datagen.generate.rows import build_row, is_meaningful, make_chunk, metrics_dict, relaxation_of
from datagen.generate.units import Unit, candidate_seed, seed_int, task_id
from planner import budget

UNIT_META_KEY = b"datagen_generate_unit"


#: a candidate past its budget is run again with 2x, then 4x the budget before it is
#: recorded as ``timeout`` (the deterministic caps bound a candidate's work, so a larger
#: budget on a loaded machine reaches the same result)
TIMEOUT_RETRIES = 2


class WorkerContext:
    """Per-process state; built once per (pipeline, scene store) and reused for every unit."""

    def __init__(self, pipeline: Pipeline, scene_store: str | None) -> None:
        t0 = time.perf_counter()
        from datagen.observations import ObservationBuilder
        from planner.robot import load_robot

        self.pipeline, self.cfg = pipeline, pipeline.generate
        self.robot = load_robot()
        self.planner = import_path(self.cfg.planner)(self.robot, pipeline.planner_config(), pipeline.task_config())
        nlp = getattr(self.planner, "nlp", None)
        if getattr(nlp, "backend", None) == "python" and pipeline.planner_config().backend == "auto":
            from datagen.errors import DatagenError

            # the interpreted back end solves differently (other rows): never mix the two
            raise DatagenError("the planner's compiled back end could not be built on this worker (the C compiler "
                               "failed, see the warning above); fix the compiler, or set backend = \"python\" in the "
                               "pipeline's [planner] table")
        self.label = import_path(self.cfg.labeller)
        box = np.asarray(self.cfg.workspace_box).reshape(2, 3)
        self.obs = ObservationBuilder(self.robot, workspace_box=box, pool_points=self.cfg.scene_pool_points)
        self.scene_store = scene_store
        self._scenes: dict[str, Any] = {}
        self._checkers: dict[str, Any] = {}
        self.setup_s = time.perf_counter() - t0

    def scene(self, ref) -> Any:
        sc = self._scenes.get(ref.scene_id)
        if sc is None:
            from datagen.scenes.store import SceneStore

            store = SceneStore(self.scene_store) if self.scene_store else None
            if store is not None and ref.scene_id in store:
                sc = store.load(ref.scene_id)
            elif ref.kind == "real":  # an imported map has no seed to regenerate it from
                from datagen.errors import DatagenError

                raise DatagenError(f"real scene {ref.scene_id!r} is not in the scene store {self.scene_store}")
            else:
                from datagen.scenes.procedural import generate

                sc = generate(ref.seed, self.pipeline.scene_config())
            if len(self._scenes) >= 4:  # units of one scene are queued together: a few suffice
                self._scenes.pop(next(iter(self._scenes)))
                self._checkers.clear()
            self._scenes[ref.scene_id] = sc
        return sc

    def checker(self, scene) -> Any:
        """The labeller's exact-geometry checker of a scene (fcl world), built once."""
        c = self._checkers.get(scene.id)
        if c is None:
            from planner.quality import Checker

            c = self._checkers[scene.id] = Checker(self.robot, scene.collision_world())
        return c


_CTX: WorkerContext | None = None
_CTX_KEY: str | None = None


def context(pipeline: Pipeline, scene_store: str | None) -> WorkerContext:
    global _CTX, _CTX_KEY
    key = json.dumps([pipeline.identity(), scene_store], sort_keys=True)
    if _CTX is None or _CTX_KEY != key:
        _CTX, _CTX_KEY = WorkerContext(pipeline, scene_store), key
    return _CTX


def import_path(spec: str) -> Any:
    """``"module:attribute"`` -> the attribute (a one-line error when it is not there)."""
    import importlib

    from datagen.errors import DatagenError

    mod, _, attr = spec.partition(":")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as e:
        raise DatagenError(f"cannot import {spec!r}: {e}") from None


def repair_attempts(planner) -> int:
    """The planner's repair-ladder attempts (``[planner.repair]``), 0 for a planner without one,
    which is then called without ``accept``."""
    return int(getattr(getattr(getattr(planner, "cfg", None), "repair", None), "attempts", 0) or 0)


def run_candidate(ctx: WorkerContext, unit: Unit, i: int, timings: Counter) -> tuple[dict, dict | None]:
    """(record, row or None) for candidate ``i`` of ``unit``."""
    from planner.tasks import Rejections

    cfg = ctx.cfg
    ss = candidate_seed(cfg.seed, unit.stream, unit.scene.index, i)
    task_ss, plan_ss, obs_ss = ss.spawn(3)
    seed = seed_int(ss)
    tid = task_id(unit.stream, unit.scene.scene_id, i)
    rec: dict[str, Any] = {"i": i, "task_id": tid, "status": "no_task", "qualifies": False}
    scene = ctx.scene(unit.scene)
    rej = Rejections()
    t0 = time.perf_counter()
    task = ctx.planner.make_task(scene, np.random.default_rng(task_ss), tid, seed, rej)
    timings["tasks"] += time.perf_counter() - t0
    if task is None:
        rec["rejections"] = rej.as_dict()
        return rec, None
    checked: dict = {}  # id(plan) -> (plan, chunk, stored, label): the repair ladder's checks, reused below

    def chunk_and_label(plan):
        t0 = time.perf_counter()
        chunk, stored = make_chunk(plan, task, cfg.horizon, cfg.dense_per_segment, cfg.min_base_path_m)
        timings["observations"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        # the label is computed on the chunk as stored: what a reader checks is what was labelled
        lab = ctx.label(ctx.robot, scene.collision_world(), stored, task, bool(plan.success), checker=ctx.checker(scene))
        timings["validation"] += time.perf_counter() - t0
        checked[id(plan)] = (plan, chunk, stored, lab)
        return chunk, stored, lab

    def accept(plan) -> list[str]:  # the planner's repair ladder (planner.repair) asks before it re-plans
        return list(chunk_and_label(plan)[2].defects)

    kw = {"accept": accept} if repair_attempts(ctx.planner) and unit.mode == "converged" else {}
    t0 = time.perf_counter()
    plan = ctx.planner.plan(scene, task, unit.mode, np.random.default_rng(plan_ss), **kw)
    timings["planning"] += time.perf_counter() - t0 - getattr(plan, "check_time_s", 0.0)
    if str(plan.status) in budget.TIME_LIMIT_STATUSES:  # IPOPT's own time limit: load, not the task
        raise budget.DeadlineExceeded("back_end", budget.remaining() or 0.0)
    budget.check("labelling")
    hit = checked.get(id(plan))
    chunk, stored, lab = hit[1:] if hit is not None and hit[0] is plan else chunk_and_label(plan)
    m = metrics_dict(lab.metrics)
    rec.update(status=str(plan.status), mode=unit.mode, quality=str(lab.quality), defects=sorted(map(str, lab.defects)),
               iterations=int(plan.iterations), solve_time_s=float(plan.solve_time_s))
    if "repair" in plan.info:  # the steps the ladder tried, and whether one was accepted
        rec.update(repair=[str(s["step"]) for s in plan.info["repair"]], repaired=bool(plan.info["repaired"]))
    if unit.mode == "relaxed":
        rec["relaxation"] = relaxation_of(plan)
    if unit.stream == "rl_sub":
        # a relaxed plan that passes every check is kept out: "suboptimal" by solver status
        # alone, it would teach the critic a contrast that is not there (docs/DECISIONS.md)
        ok = (lab.quality == "suboptimal" and bool(lab.defects)
              and is_meaningful(plan, m, cfg.suboptimal_max_goal_error_m, cfg.suboptimal_min_motion_m))
    else:
        ok = lab.quality == "high" and plan.mode == "converged"
    rec["qualifies"] = bool(ok)
    if not ok:
        return rec, None
    row = build_row(ctx.robot, scene, task, plan, lab, chunk, stored, split=unit.split, episode_id=f"{tid}/{unit.mode}",
                    obs=ctx.obs, obs_rng=np.random.default_rng(obs_ss), timings=timings)
    return rec, row


def run_unit(pipeline: Pipeline, scene_store: str | None, unit: Unit, skip: tuple[int, ...] = (),
             mark: Callable[[int, float], None] | None = None) -> dict[str, Any]:
    """Run every candidate of ``unit``; returns ``{"uid", "data": parquet bytes, "summary"}``.

    ``skip``: candidates recorded as ``timeout`` without running (they hung a worker twice).
    ``mark(i, budget_s)``: told before each attempt at a candidate, for the executor's
    watchdog (which candidate this worker is in, and since when)."""
    from datagen.dataset.schema import row_schema, rows_to_table

    t_start = time.perf_counter()
    ctx = context(pipeline, scene_store)
    cfg = ctx.cfg
    timings: Counter = Counter()
    # One-time setup (the scene, its fcl world, the robot's fcl hulls: ~2 s here, 25 s on a
    # loaded machine) runs before the per-task budgets: inside them it timed out the
    # first candidates of a fresh worker under load, so rows depended on machine load.
    t0 = time.perf_counter()
    ctx.checker(ctx.scene(unit.scene))
    timings["scenes"] += time.perf_counter() - t0
    records, rows, kept = [], [], []
    n_timeouts = 0  # budget firings (each one retried with a larger budget)
    for i in range(unit.start, unit.start + unit.count):
        tid = task_id(unit.stream, unit.scene.scene_id, i)
        if i in skip:
            records.append({"i": i, "task_id": tid, "status": "timeout", "qualifies": False, "hard_timeout": True})
            continue
        for attempt in range(TIMEOUT_RETRIES + 1):
            budget_s = cfg.task_timeout_s * 2**attempt
            if mark is not None:
                mark(i, budget_s)
            try:
                with budget.deadline(budget_s):
                    rec, row = run_candidate(ctx, unit, i, timings)
                break
            except budget.DeadlineExceeded as e:
                n_timeouts += 1
                rec, row = {"i": i, "task_id": tid, "status": "timeout", "qualifies": False, "stage": e.stage,
                            "budget_s": budget_s}, None
            except Exception as e:  # noqa: BLE001 - one bad candidate must not stop a dataset run
                rec, row = {"i": i, "task_id": tid, "status": f"error:{type(e).__name__}", "qualifies": False,
                            "error": traceback.format_exc(limit=4)[-2000:]}, None
                break
        if attempt:
            rec["attempts"] = attempt + 1
        records.append(rec)
        if row is not None:
            rows.append(row)
            kept.append(i)
            if unit.need is not None and len(kept) >= unit.need:
                break  # the stream's quota is met here: later candidates could never be selected
    t0 = time.perf_counter()
    dims = dict(row_schema().default_dims(), H=cfg.horizon)
    table = rows_to_table(rows, dims) if rows else row_schema().arrow_schema(dims).empty_table()
    meta = {"uid": unit.uid, "stream": unit.stream, "scene_id": unit.scene.scene_id, "batch": unit.batch,
            "kept": kept, "records": records}
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), UNIT_META_KEY: json.dumps(meta).encode()})
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd", compression_level=1)
    timings["staging"] += time.perf_counter() - t0
    summary = {"candidates": len(records), "kept": len(kept),
               "converged": sum(1 for r in records if r.get("mode") == "converged"),
               "high": sum(1 for r in records if r.get("quality") == "high" and r.get("mode") == "converged"),
               "status": dict(Counter(r["status"].split(":")[0] for r in records)),
               "timeouts": n_timeouts, "timeouts_final": sum(1 for r in records if r["status"] == "timeout"),
               "timings": dict(timings), "wall_s": time.perf_counter() - t_start, "setup_s": ctx.setup_s, "pid": os.getpid()}
    return {"uid": unit.uid, "data": buf.getvalue(), "summary": summary}


def read_unit_meta(path: Path) -> dict:
    """The per-candidate records of a committed unit file (reads the footer only)."""
    md = pq.read_schema(path).metadata or {}
    return json.loads(md[UNIT_META_KEY])


def read_unit_table(path: Path) -> pa.Table:
    return pq.read_table(path)
