"""``planner plan``: sample one task in one scene, plan it, label it, draw it.

It sits in ``datagen`` because it loads scenes (``datagen.scenes``); the ``planner`` CLI
lists it by module name, so the planner package itself never imports upward."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from datagen.errors import DatagenError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default="proc-0", help="scene id: proc-<seed> (generated on the fly) or an id in --store")
    p.add_argument("--store", type=Path, default=None, help="scene store directory (datagen scenes --out DIR)")
    p.add_argument("--seed", type=int, default=0, help="task seed")
    p.add_argument("--mode", choices=("converged", "relaxed"), default="converged")
    p.add_argument("--png", type=Path, default=Path("plan.png"), help="where to write the picture")
    p.add_argument("--json", action="store_true", help="print the labels and metrics as JSON")


def load_scene(scene_id: str, store: Path | None):
    """A scene by id: from a store, or generated from a ``proc-<seed>`` id."""
    if store is not None:
        from datagen.scenes.store import SceneStore

        if not store.is_dir():
            raise DatagenError(f"scene store {store} is not a directory")
        st = SceneStore(store)
        if scene_id not in st:
            raise DatagenError(f"scene {scene_id!r} not in {store} (has {len(st.ids())}: {', '.join(st.ids()[:5])}...)")
        return st.load(scene_id)
    if scene_id.startswith("proc-") and scene_id[5:].isdigit():
        from datagen.scenes import generate

        return generate(int(scene_id[5:]))
    raise DatagenError(f"scene id {scene_id!r}: use proc-<seed>, or give --store for other ids")


def run(args) -> int:
    from planner.expert import ExpertPlanner
    from planner.quality import label
    from planner.render import draw_plan
    from planner.robot import load_robot
    from planner.tasks import Rejections

    scene = load_scene(args.scene, args.store)
    robot = load_robot()
    t0 = time.perf_counter()
    planner = ExpertPlanner(robot)
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    rej = Rejections()
    t1 = time.perf_counter()
    task = planner.make_task(scene, rng, f"{scene.id}-{args.seed}", args.seed, rej)
    t_task = time.perf_counter() - t1
    if task is None:
        raise DatagenError(f"no feasible task found in {scene.id} with seed {args.seed} (rejections: {rej.as_dict()})")
    plan = planner.plan(scene, task, args.mode, rng)
    lab = label(robot, scene.collision_world(), plan.dense(), task, plan.success)
    m = lab.metrics
    out = {
        "scene": scene.id, "task": task.task_id, "mode": plan.mode, "status": plan.status,
        "iterations": plan.iterations, "solve_time_s": round(plan.solve_time_s, 3),
        "frontend_time_s": round(plan.frontend_time_s, 3), "task_sampling_s": round(t_task, 3),
        "nlp_build_s": round(t_build, 3), "quality": lab.quality, "defects": lab.defects,
        "metrics": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.as_dict().items() if k != "defects"},
        "task_rejections": rej.as_dict(),
    }  # fmt: skip
    draw_plan(robot, scene, task, plan, args.png, title=f"{scene.id} seed {args.seed}: {lab.quality} {lab.defects or ''}")
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{scene.id} task {task.task_id} ({task.region}): {plan.mode} -> {plan.status}, {plan.iterations} iterations, "
              f"{plan.solve_time_s:.2f} s solve + {plan.frontend_time_s:.2f} s front end")  # fmt: skip
        print(f"  label: {lab.quality}" + (f" (defects: {', '.join(lab.defects)})" if lab.defects else ""))
        print(f"  ee error {m.ee_pos_error_m * 100:.1f} cm / {np.degrees(m.ee_rot_error_rad):.1f} deg; clearance {m.min_clearance_m * 100:.1f} cm; "
              f"base {m.base_path_length_m:.2f} m, arm {m.arm_path_length_rad:.2f} rad; smoothness {m.smoothness:.2e}")  # fmt: skip
        print(f"  wrote {args.png}")
    return 0
