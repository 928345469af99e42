"""``planner plan``: sample one task in one scene, plan it, label it, draw it.

It plans and labels as ``datagen generate`` does with the same pipeline (``--config``): the
pipeline's planner and labeller with its planner, task and scene settings, the repair ladder where ``[planner.repair]`` turns
it on, and the label of the 50-waypoint chunk as stored, so a row the generator rejected can be
looked at on its own. The dense path's defects are printed beside it where they differ.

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
    p.add_argument("--config", default="paper", help="pipeline TOML whose planner, task and scene settings to use: "
                                                     "a path or a name under pipelines/ (tiny, paper; default paper)")
    p.add_argument("--mode", choices=("converged", "relaxed"), default="converged")
    p.add_argument("--png", type=Path, default=Path("plan.png"), help="where to write the picture")
    p.add_argument("--json", action="store_true", help="print the labels and metrics as JSON")


def load_scene(scene_id: str, store: Path | None, scene_cfg=None):
    """A scene by id: from a store, or generated from a ``proc-<seed>`` id (with ``scene_cfg``,
    the pipeline's ``[scenes]`` settings, as the generator makes it)."""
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

        return generate(int(scene_id[5:]), scene_cfg)
    raise DatagenError(f"scene id {scene_id!r}: use proc-<seed>, or give --store for other ids")


def run(args) -> int:
    from datagen.generate.config import load_pipeline
    from datagen.generate.rows import make_chunk
    from datagen.generate.worker import import_path, repair_attempts
    from planner.quality import Checker
    from planner.render import draw_plan
    from planner.robot import load_robot
    from planner.tasks import Rejections

    pipe = load_pipeline(args.config)  # a bad name or table is one line, before any work
    g = pipe.generate
    scene = load_scene(args.scene, args.store, pipe.scene_config())
    robot = load_robot()
    t0 = time.perf_counter()
    planner = import_path(g.planner)(robot, pipe.planner_config(), pipe.task_config())  # the generator's planner and labeller
    label = import_path(g.labeller)
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    rej = Rejections()
    t1 = time.perf_counter()
    task = planner.make_task(scene, rng, f"{scene.id}-{args.seed}", args.seed, rej)
    t_task = time.perf_counter() - t1
    if task is None:
        raise DatagenError(f"no feasible task found in {scene.id} with seed {args.seed} (rejections: {rej.as_dict()})")
    world = scene.collision_world()
    checker = Checker(robot, world)

    def chunk_label(plan):  # what the generator labels: the chunk as stored
        stored = make_chunk(plan, task, g.horizon, g.dense_per_segment, g.min_base_path_m)[1]
        return label(robot, world, stored, task, bool(plan.success), checker=checker)

    kw = {"accept": lambda pl: list(chunk_label(pl).defects)} if repair_attempts(planner) and args.mode == "converged" else {}
    plan = planner.plan(scene, task, args.mode, rng, **kw)
    lab = chunk_label(plan)
    dense = label(robot, world, plan.dense(g.dense_per_segment), task, plan.success, checker=checker)
    m = lab.metrics
    out = {
        "scene": scene.id, "task": task.task_id, "mode": plan.mode, "status": plan.status,
        "iterations": plan.iterations, "solve_time_s": round(plan.solve_time_s, 3),
        "frontend_time_s": round(plan.frontend_time_s, 3), "task_sampling_s": round(t_task, 3),
        "nlp_build_s": round(t_build, 3), "quality": lab.quality, "defects": lab.defects,
        "metrics": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.as_dict().items() if k != "defects"},
        "dense_defects": dense.defects, "repair": [str(r["step"]) for r in plan.info.get("repair", [])],
        "config": pipe.name, "task_rejections": rej.as_dict(),
    }  # fmt: skip
    draw_plan(robot, scene, task, plan, args.png, title=f"{scene.id} seed {args.seed}: {lab.quality} {lab.defects or ''}")
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{scene.id} task {task.task_id} ({task.region}): {plan.mode} -> {plan.status}, {plan.iterations} iterations, "
              f"{plan.solve_time_s:.2f} s solve + {plan.frontend_time_s:.2f} s front end")  # fmt: skip
        print(f"  label of the {g.horizon}-waypoint chunk ({pipe.name} pipeline): {lab.quality}"
              + (f" (defects: {', '.join(lab.defects)})" if lab.defects else ""))
        if list(dense.defects) != list(lab.defects):
            print(f"  the dense path before resampling: {', '.join(dense.defects) or 'no defect'}")
        if out["repair"]:
            print(f"  repair ladder: tried {', '.join(out['repair'])}" + (" (accepted)" if plan.info.get("repaired") else " (none accepted)"))
        print(f"  ee error {m.ee_pos_error_m * 100:.1f} cm / {np.degrees(m.ee_rot_error_rad):.1f} deg; clearance {m.min_clearance_m * 100:.1f} cm; "
              f"base {m.base_path_length_m:.2f} m, arm {m.arm_path_length_rad:.2f} rad; smoothness {m.smoothness:.2e}")  # fmt: skip
        print(f"  wrote {args.png}")
    return 0
