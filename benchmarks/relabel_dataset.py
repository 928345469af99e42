"""Relabel a generated dataset from what it stores, with the rule its manifest states.

For every row: the stored chunk (``action``, float32 as stored), the task (target pose and
goal points), the scene from the dataset's own scene store (``<dataset>/scenes``, the convex
pieces the labeller checked), the robot hulls from ``manifest.labels.robot_hulls`` (fcl is
given exactly those vertices and faces), and the rule's parameters from
``manifest.labels.parameters``. The recomputed defects, success and metrics must equal the
stored ones; quality must agree with them (high: no defect and a converged plan;
suboptimal: at least one defect). Exit 1 on any disagreement.

    PYTHONPATH=. python benchmarks/relabel_dataset.py /tmp/wt16_after
    PYTHONPATH=. python benchmarks/relabel_dataset.py DIR --splits rl --limit 200
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from datagen.dataset.layout import read_json, sha256_file
from datagen.dataset.reader import read_table, shard_files
from datagen.dataset.schema import column_to_numpy, row_schema
from datagen.scenes.store import SceneStore
from planner.quality import Checker, LabelParams, evaluate_trajectory
from planner.robot import load_robot

#: stored metric column -> (TrajectoryMetrics field, absolute tolerance). The clearance is
#: python-fcl's GJK distance, accurate to its 1e-6 tolerance: relabelling the 660 rows of
#: the BENCHMARKS.md paper run, 3 differed by 0.2-0.3 micrometres, every defect agreed
METRICS = {"ee_pos_error_m": ("ee_pos_error_m", 1e-9), "ee_rot_error_rad": ("ee_rot_error_rad", 1e-9),
           "min_clearance_m": ("min_clearance_m", 1e-6), "in_collision": ("in_collision", 0),
           "base_path_length_m": ("base_path_length_m", 1e-9), "arm_path_length_rad": ("arm_path_length_rad", 1e-9),
           "smoothness": ("smoothness", 1e-12), "max_curvature_per_m": ("max_curvature_per_m", 1e-9)}
COLUMNS = ["episode_id", "scene_id", "split", "quality", "defects", "success", "planner_mode", "action", "target_pos",
           "target_quat_wxyz", "target_goal_points", *METRICS]


def checker_from_manifest(robot, world, hulls: dict) -> Checker:
    """A labeller checker whose robot geometry is the manifest's hulls (not the code's)."""
    import fcl

    from planner.world.collision import _fcl_convex

    c = Checker(robot, world)
    rcm = c.rcm
    raw = hulls["bodies"]  # a list of {"body", "vertices", "faces"} (a name-keyed object in the first datasets)
    bodies = {b["body"]: b for b in raw} if isinstance(raw, list) else dict(raw)
    if sorted(bodies) != sorted(robot.bodies):
        raise SystemExit(f"manifest hull bodies {sorted(bodies)} != robot bodies {sorted(robot.bodies)}")
    # a private copy: the robot's cached model stays the code's
    import copy

    rcm = copy.copy(rcm)
    rcm.objects = [fcl.CollisionObject(_fcl_convex(np.asarray(b["vertices"], float), np.asarray(b["faces"], np.int64)), fcl.Transform())
                   for b in (bodies[name] for name in robot.bodies)]
    rcm.manager = fcl.DynamicAABBTreeCollisionManager()
    rcm.manager.registerObjects(rcm.objects)
    rcm.manager.setup()
    c.rcm = rcm
    return c


def target_T(pos, quat_wxyz) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = quat_wxyz
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    T[:3, 3] = pos
    return T


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--splits", nargs="*", default=None, help="splits to relabel (default: all)")
    ap.add_argument("--limit", type=int, default=0, help="rows per split (0: all)")
    a = ap.parse_args(argv)
    m = read_json(a.dir / "manifest.json")
    if "labels" not in m:
        print(f"{a.dir}: the manifest has no labels entry (made before labels were recorded, or by a custom labeller)")
        return 1
    robot = load_robot()
    if m["robot"]["sha256"] != sha256_file(Path(__file__).resolve().parents[1] / "planner/robots" / m["robot"]["file"]):
        print("warning: the robot file here differs from the dataset's (kinematics may differ)")
    params = LabelParams(**m["labels"]["parameters"])
    store = SceneStore(a.dir / "scenes")
    schema, dims = row_schema(), m["dims"]
    worlds, checkers = {}, {}
    problems, counts, n = [], Counter(), 0
    t0 = time.perf_counter()
    for split, paths in shard_files(a.dir, m).items():
        if a.splits and split not in a.splits:
            continue
        done = 0
        for p in paths:
            t = read_table(p, COLUMNS)
            act = column_to_numpy(t.column("action"), schema.column("action"), dims).astype(np.float64)
            gp = column_to_numpy(t.column("target_goal_points"), schema.column("target_goal_points"), dims)
            pos = column_to_numpy(t.column("target_pos"), schema.column("target_pos"), dims)
            quat = column_to_numpy(t.column("target_quat_wxyz"), schema.column("target_quat_wxyz"), dims)
            rows = t.select([c for c in COLUMNS if c not in ("action", "target_pos", "target_quat_wxyz", "target_goal_points")]).to_pylist()
            for i, r in enumerate(rows):
                if a.limit and done >= a.limit:
                    break
                sid = r["scene_id"]
                if sid not in checkers:
                    sc = store.load(sid)
                    worlds[sid] = sc.collision_world()
                    checkers[sid] = checker_from_manifest(robot, worlds[sid], m["labels"]["robot_hulls"])
                met = evaluate_trajectory(robot, worlds[sid], act[i], gp[i], target_T(pos[i], quat[i]), checkers[sid], params)
                eid = r["episode_id"]
                if sorted(met.defects) != sorted(r["defects"]):
                    problems.append(f"{eid}: defects stored {sorted(r['defects'])}, recomputed {sorted(met.defects)}")
                if bool(met.success) != bool(r["success"]):
                    problems.append(f"{eid}: success stored {r['success']}, recomputed {met.success}")
                for col, (field, tol) in METRICS.items():
                    got, want = getattr(met, field), r[col]
                    if not (got == want if tol == 0 else abs(float(got) - float(want)) <= tol):
                        problems.append(f"{eid}: {col} stored {want!r}, recomputed {got!r}")
                if r["quality"] == "high" and (met.defects or r["planner_mode"] != "converged"):
                    problems.append(f"{eid}: high quality but defects {met.defects} / mode {r['planner_mode']}")
                if r["quality"] == "suboptimal" and not met.defects:
                    problems.append(f"{eid}: suboptimal with no defect")
                counts[(split, r["quality"])] += 1
                done += 1
                n += 1
    dt = time.perf_counter() - t0
    print(f"relabelled {n} rows ({', '.join(f'{s} {q} {k}' for (s, q), k in sorted(counts.items()))}) in {dt:.0f} s "
          f"with the manifest's parameters and robot hulls: {len(problems)} disagreements")
    for x in problems[:20]:
        print("  -", x)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
