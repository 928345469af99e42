"""Scene benchmarks: build time, ESDF query rate (numpy, CasADi window), fcl checks, coacd.

Run: ``PYTHONPATH=. python benchmarks/bench_scenes.py [--real ../shared/scenes]``; prints a
Markdown table (the figures in benchmarks/results/scenes.md come from it).

Real maps (issue 21): ``PYTHONPATH=. python benchmarks/bench_scenes.py --real-maps --tasks 30
[--variants DIR]`` imports each shared file (and the real-like variants made by
``datagen.scenes.variants`` into DIR) with a cold coacd cache, then samples ``--tasks``
tasks per scene and plans them with the expert; per scene it prints import wall and CPU
time, regions, free floor and the expert's high-quality rate (converged and labelled high
by the exact fcl check, over the sampled tasks).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def _best(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def make_variants(real: Path, out: Path) -> list[Path]:
    """The real-like cases of ../shared/scenes/README.md: two fused reconstructions, two LiDAR maps."""
    from datagen.scenes.variants import fused_room, lidar_map

    out.mkdir(parents=True, exist_ok=True)
    vis = real / "aws_small_house_visual.glb"
    made = [fused_room(vis, out / "fused_living_room.ply", crop_xy=(-2.5, -5.7, 4.8, 1.0), yaw_deg=-60, offset=(0.2, 0.3, -0.8)),
            fused_room(vis, out / "fused_house.ply", yaw_deg=25, offset=(1.5, -0.7, -1.2)),
            lidar_map(vis, out / "lidar_living_path.pcd", [(0.5, -2.8, 0.9), (1.2, -2.0, 0.9), (2.0, -1.2, 0.9), (3.0, -1.0, 0.9),
                                                           (3.2, 0.0, 0.9)], azimuths=720),
            lidar_map(vis, out / "lidar_kitchen_16beam.pcd", [(6.5, -1.8, 1.1), (7.5, -0.5, 1.1)], tilt_deg=(-3, 2), yaw_deg=-100,
                      noise_m=0.03, beams=16, seed=1)]
    return made


def plan_tasks(path: str, tasks: int, seed: int) -> dict:
    """Import ``path`` (cold coacd cache) and plan ``tasks`` sampled tasks with the expert."""
    import resource

    from datagen.scenes.importers import import_any
    from planner.config import PlannerConfig
    from planner.expert import ExpertPlanner
    from planner.quality import Checker, label
    from planner.robot import load_robot
    from planner.tasks import Rejections, TaskConfig

    tmp = tempfile.mkdtemp()
    old = os.environ.get("RLMM_CACHE_DIR")
    os.environ["RLMM_CACHE_DIR"] = tmp  # a cold coacd cache (the compiled NLPs keep theirs: restored below)
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        scene = import_any(Path(path))
        ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0 + (ch1.ru_utime - ch0.ru_utime)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is None:
            os.environ.pop("RLMM_CACHE_DIR", None)
        else:
            os.environ["RLMM_CACHE_DIR"] = old
    robot = load_robot()
    planner = ExpertPlanner(robot, PlannerConfig(), TaskConfig())
    checker = Checker(robot, scene.collision_world())
    sampled = high = 0
    defects: dict[str, int] = {}
    t_plan = 0.0
    for i in range(tasks * 3):
        if sampled >= tasks:
            break
        ss = np.random.SeedSequence(seed, spawn_key=(i,))
        a, b = ss.spawn(2)
        task = planner.make_task(scene, np.random.default_rng(a), f"t{i}", i, Rejections())
        if task is None:
            continue
        sampled += 1
        t = time.perf_counter()
        plan = planner.plan(scene, task, "converged", np.random.default_rng(b))
        from datagen.generate.rows import make_chunk

        _, stored = make_chunk(plan, task, 50, 10, 0.05)
        lab = label(robot, scene.collision_world(), stored, task, bool(plan.success), checker=checker)
        t_plan += time.perf_counter() - t
        ok = lab.quality == "high" and plan.mode == "converged"
        high += ok
        for d in (lab.defects if not ok else ()):
            defects[str(d)] = defects.get(str(d), 0) + 1
    return {"file": Path(path).name, "scene": scene.id, "mode": scene.params.get("mode", scene.params["importer"]),
            "import_s": wall, "import_cpu_s": cpu, "regions": len(scene.regions), "free_floor_m2": scene.floor.free_area_m2(),
            "tasks": sampled, "high": high, "plan_s": t_plan, "defects": defects}


def real_maps(args) -> None:
    files = [args.real / f for f in ("aws_small_house_visual.glb", "aws_small_house_collision.glb", "pcl_room_scan1.pcd")]
    if args.variants:
        files += make_variants(args.real, args.variants)
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=args.jobs) as ex:
        res = list(ex.map(plan_tasks, [str(f) for f in files], [args.tasks] * len(files), [args.seed] * len(files)))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; load {os.getloadavg()[0]:.1f} at the end\n")
    print("| map | imported as | import wall / CPU (cold cache) | regions | free floor | expert high quality | plan time/task | failures |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in res:
        fails = ", ".join(f"{k} {v}" for k, v in sorted(r["defects"].items())) or "-"
        print(f"| `{r['file']}` | {r['mode']} | {r['import_s']:.1f} s / {r['import_cpu_s']:.1f} s | {r['regions']} | "
              f"{r['free_floor_m2']:.1f} m^2 | {r['high']} / {r['tasks']} ({r['high'] / max(r['tasks'], 1):.0%}) | "
              f"{r['plan_s'] / max(r['tasks'], 1):.2f} s | {fails} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--real", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "scenes")
    ap.add_argument("--real-maps", action="store_true", help="only the real-map table (import + expert high-quality rate)")
    ap.add_argument("--tasks", type=int, default=30, help="tasks per real map")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2, help="maps benchmarked in parallel")
    ap.add_argument("--variants", type=Path, default=None, help="make the real-like variants here and benchmark them too")
    args = ap.parse_args()
    if args.real_maps:
        real_maps(args)
        return
    from datagen.scenes import generate
    from planner.robot import load_robot
    from planner.world.collision import RobotCollisionModel
    from planner.world.esdf import casadi_parametric_esdf

    rows = []
    times = [_best(lambda s=s: generate(s), 1) for s in range(100, 110)]
    rows.append(("procedural scene + ESDF + floor build (10 seeds)", f"median {np.median(times):.2f} s, max {max(times):.2f} s"))
    scene = generate(100)
    rng = np.random.default_rng(0)
    pts = rng.uniform(scene.esdf.origin, scene.esdf.upper, size=(100_000, 3))
    t = _best(lambda: scene.esdf.query(pts))
    rows.append(("ESDF query, numpy, 100k points", f"{t * 1e3:.1f} ms = {1e5 / t / 1e6:.1f} M points/s"))
    t = _best(lambda: scene.esdf.query_grad(pts))
    rows.append(("ESDF query + gradient, numpy, 100k points", f"{t * 1e3:.1f} ms = {1e5 / t / 1e6:.1f} M points/s"))
    shape = (32, 32, 24)
    f = casadi_parametric_esdf(shape, scene.esdf.resolution)
    origin, values = scene.esdf.window(pts[0], shape)
    vflat = values.ravel(order="F")
    fm = f.map(3000, [False, True, True], [False])  # origin and values shared, not copied per point
    P = np.asarray(origin)[:, None] + np.random.default_rng(1).uniform(0, 1.5, size=(3, 3000))
    t = _best(lambda: fm(P, origin, vflat))
    rows.append((f"CasADi parametric window {shape}, 3000 evals (map)", f"{t * 1e3:.2f} ms = {t / 3000 * 1e6:.2f} us/eval"))
    import casadi as ca

    pm = ca.MX.sym("P", 3, 3000)
    om, vm = ca.MX.sym("o", 3), ca.MX.sym("v", vflat.size)
    jac = ca.Function("esdf_window_jac", [pm, om, vm], [ca.jacobian(ca.sum2(fm(pm, om, vm)), pm)])
    t = _best(lambda: jac(P, origin, vflat))
    rows.append(("  same with its gradient (jacobian wrt 3000 points)", f"{t * 1e3:.2f} ms"))
    t = _best(lambda: scene.esdf.window(pts[0], shape))
    rows.append((f"ESDF.window {shape}", f"{t * 1e6:.0f} us"))

    robot = load_robot(require_spheres=False)
    t0 = time.perf_counter()
    rc = RobotCollisionModel(robot)
    rows.append(("RobotCollisionModel build (hulls of 10 bodies)", f"{time.perf_counter() - t0:.2f} s"))
    world = scene.collision_world()
    q = robot.random_configurations(2000, rng)
    q[:, :2] = scene.floor.sample_free(2000, rng)
    t = _best(lambda: world.in_collision(rc, q), 1)
    rows.append(("fcl whole-robot collision check (free-floor poses, random arm)", f"{2000 / t:,.0f} checks/s"))
    t = _best(lambda: world.distance_and_collision(rc, q[:500]), 1)
    rows.append(("fcl whole-robot distance + collision", f"{500 / t:,.0f} queries/s"))
    traj = np.linspace(q[0], q[0] + np.r_[1.0, 0.5, 1.0, 0.5, 0.5, -0.5, 0.3, 0.3, 0.3], 50)
    dense, _ = world.interpolate(rc, traj)
    t = _best(lambda: world.check_motion(rc, traj, compute_distance=False), 1)
    rows.append((f"check_motion, 50 waypoints -> {len(dense)} dense poses, collision only", f"{t * 1e3:.0f} ms"))
    t = _best(lambda: world.check_motion(rc, traj), 1)
    rows.append(("check_motion with min distance", f"{t * 1e3:.0f} ms"))

    house = args.real / "aws_small_house_collision.glb"
    if house.exists():
        from datagen.scenes.importers import import_mesh

        tmp = tempfile.mkdtemp()
        old = os.environ.get("RLMM_CACHE_DIR")
        os.environ["RLMM_CACHE_DIR"] = tmp
        try:
            t0 = time.perf_counter()
            s = import_mesh(house)
            cold = time.perf_counter() - t0
            t0 = time.perf_counter()
            import_mesh(house)
            warm = time.perf_counter() - t0
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
            if old is None:
                os.environ.pop("RLMM_CACHE_DIR")
            else:
                os.environ["RLMM_CACHE_DIR"] = old
        d = s.params["decomposition"]
        rows.append((f"house import ({d['components']} components, {d['decomposed']} via coacd, {d['pieces']} pieces), cold cache", f"{cold:.1f} s"))
        rows.append(("house import, warm coacd cache", f"{warm:.1f} s"))
        from datagen.scenes.importers import import_point_cloud

        pcd = args.real / "pcl_room_scan1.pcd"
        t = _best(lambda: import_point_cloud(pcd), 1)
        rows.append(("room scan import (112k points, LZF)", f"{t:.2f} s"))

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}\n")
    print("| what | figure |\n| --- | --- |")
    for k, v in rows:
        print(f"| {k} | {v} |")


if __name__ == "__main__":
    main()
