"""The benchmark's task set: sampled with ``ExpertPlanner.make_task`` over procedural
scenes ``generate(0..M-1)``, deterministic per seed, cached on disk.

Why a cache keyed by sources: sampling 100 tasks takes about 15 s and every planner in
a run (and every later rerun of a slow peer) must see the very same tasks; a change to
any source the tasks depend on invalidates the cache instead of silently reusing stale
tasks.
"""

from __future__ import annotations

import hashlib
import pickle
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
#: sources the task set depends on: a change to any of them invalidates the cache
TASK_SOURCES = (
    "planner/tasks.py", "planner/expert.py", "planner/config.py", "planner/frontend/ik.py",
    "planner/frontend/hybrid_astar.py", "planner/world/collision.py", "planner/world/esdf.py",
    "planner/world/floor.py", "planner/robot/model.py", "planner/robot/kinematics.py",
    "planner/robots/z1_tracer.toml", "planner/robots/z1_tracer_spheres.json",
)  # fmt: skip

# ====================================================================== task set
def source_hash(extra: tuple[str, ...] = ()) -> str:
    """Hash of the task set's sources (and ``extra`` files, paths relative to the checkout)."""
    h = hashlib.sha1()
    for rel in (*TASK_SOURCES, *extra):
        p = REPO / rel
        h.update(rel.encode())
        h.update(p.read_bytes() if p.exists() else b"-")
    for p in sorted((REPO / "datagen" / "scenes").glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def tasks_per_scene(n_tasks: int, n_scenes: int) -> list[int]:
    return [n_tasks // n_scenes + (i < n_tasks % n_scenes) for i in range(n_scenes)]


def sample_scene_tasks(planner, scene_seed: int, n: int, seed: int) -> dict:
    """``n`` tasks in ``generate(scene_seed)``, deterministic per (``seed``, ``scene_seed``)
    whatever else is sampled (each scene has its own generator)."""
    from datagen.scenes import generate
    from planner.tasks import Rejections

    t0 = time.perf_counter()
    scene = generate(scene_seed)
    scene_s = time.perf_counter() - t0
    rej = Rejections()
    ik_time = [0.0, 0]
    orig_solve = planner.ik.solve

    def timed_solve(*a, **k):  # the IK share of task sampling (instance attribute, file untouched)
        t = time.perf_counter()
        try:
            return orig_solve(*a, **k)
        finally:
            ik_time[0] += time.perf_counter() - t
            ik_time[1] += 1

    planner.ik.solve = timed_solve
    tasks, samp_s, failed, draws = [], [], 0, 0
    rng = np.random.default_rng([seed, scene_seed])
    try:
        while len(tasks) < n and draws < 4 * n + 4:
            draws += 1
            tseed = seed * 1_000_000 + scene_seed * 1000 + draws
            t0 = time.perf_counter()
            task = planner.make_task(scene, rng, f"{scene.id}-t{draws:03d}", tseed, rej)
            dt = time.perf_counter() - t0
            if task is None:
                failed += 1
                continue
            tasks.append(task)
            samp_s.append(dt)
    finally:
        planner.ik.solve = orig_solve
    return {"tasks": tasks, "rejections": rej.as_dict(), "failed_draws": failed, "scene_build_s": scene_s, "sampling_s": samp_s,
            "ik_s": ik_time[0], "ik_calls": ik_time[1], "per_scene": {"scene": scene.id, "tasks": len(tasks), "draws": draws}}  # fmt: skip


_WORKER_PLANNER = None


def _sample_worker(job: tuple[int, int, int]) -> dict:
    global _WORKER_PLANNER
    if _WORKER_PLANNER is None:
        from planner.expert import ExpertPlanner
        from planner.robot import load_robot

        _WORKER_PLANNER = ExpertPlanner(load_robot())
    return sample_scene_tasks(_WORKER_PLANNER, *job)


def sample_task_set(planner, n_tasks: int, n_scenes: int, seed: int, progress: bool = True, workers: int = 1) -> dict:
    """Tasks over scenes ``generate(0..n_scenes-1)``, deterministic per ``seed`` (and
    independent of ``workers``: processes that sample scenes in parallel; sampling is not
    part of any solve time).

    Returns ``{"tasks": [Task], "rejections": {reason: n}, "failed_draws": n, "scene_build_s": [..],
    "sampling_s": [per kept task], "ik_s": IK time inside sampling (summed over workers), ...}``."""
    jobs = [(si, n, seed) for si, n in enumerate(tasks_per_scene(n_tasks, n_scenes)) if n > 0]
    bar = progress_bar(sum(j[1] for j in jobs), f"sampling tasks ({workers} worker{'s' if workers > 1 else ''})", progress)
    parts = []
    try:
        if workers > 1 and len(jobs) > 1:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
                for part in pool.imap(_sample_worker, jobs):
                    parts.append(part)
                    bar.update(len(part["tasks"]))
        else:
            for job in jobs:
                parts.append(sample_scene_tasks(planner, *job))
                bar.update(len(parts[-1]["tasks"]))
    finally:
        bar.close()
    rej: Counter = Counter()
    for part in parts:
        rej.update(part["rejections"])
    return {"tasks": [t for part in parts for t in part["tasks"]], "rejections": dict(sorted(rej.items())),
            "failed_draws": sum(p["failed_draws"] for p in parts), "scene_build_s": [p["scene_build_s"] for p in parts],
            "sampling_s": [x for p in parts for x in p["sampling_s"]], "ik_s": sum(p["ik_s"] for p in parts),
            "ik_calls": sum(p["ik_calls"] for p in parts), "per_scene": [p["per_scene"] for p in parts], "workers": workers}  # fmt: skip


def load_or_sample_tasks(planner, n_tasks: int, n_scenes: int, seed: int, cache_dir: Path | None, progress: bool = True,
                         workers: int = 1) -> tuple[dict, bool]:  # fmt: skip
    """The task set from the cache (keyed by the args and the sources it depends on) or sampled."""
    key = f"tasks_n{n_tasks}_m{n_scenes}_s{seed}_{source_hash()}.pkl"
    path = cache_dir / key if cache_dir is not None else None
    if path is not None and path.exists():
        with open(path, "rb") as f:
            return pickle.load(f), True
    ts = sample_task_set(planner, n_tasks, n_scenes, seed, progress, workers)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as f:
            pickle.dump(ts, f)
        tmp.replace(path)
    ts["cache_file"] = str(path) if path else None
    return ts, False


def progress_bar(total: int, desc: str, enabled: bool):
    """A tqdm bar on stderr (a no-op object when disabled or tqdm is missing)."""
    try:
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, disable=not enabled, file=sys.stderr, dynamic_ncols=True)
    except ImportError:  # pragma: no cover

        class _N:
            def update(self, n=1): ...
            def set_postfix_str(self, s): ...
            def close(self): ...

        return _N()
