"""SYNTHETIC TEST DATA: rows that satisfy the row schema, made without the planner.

For tests and benchmarks of the dataset tools and the training loaders only; nothing here
is physically meaningful beyond being plausible (points on the walls, floor and boxes of a
room, a smooth chunk that starts at the start configuration), which is what makes the
storage benchmark honest: random floats would not compress like real observations do.
"""

from __future__ import annotations

import numpy as np

from datagen.dataset.schema import row_schema

DEFAULT_DIMS = {"H": 50, "N": 2816, "G": 4}
#: Robot, target, scene split of the N points (ARCHITECTURE.md defaults, scaled to N).
_TYPE_FRACTIONS = (512 / 2816, 256 / 2816)


def synthetic_scenes(k: int, prefix: str = "room") -> list[dict]:
    """``k`` scene-table entries: a 6 x 5 m room with two boxes each."""
    out = []
    for i in range(k):
        boxes = [[1.0 + 0.1 * i, 1.0, 0.4, 1.2, 0.6, 0.8, 0.0], [-1.5, -1.0, 0.5, 0.8, 0.8, 1.0, 0.3]]
        out.append({"scene_id": f"{prefix}-{i:03d}", "kind": "procedural", "seed": i,
                    "bounds": [[-3.0, -2.5, 0.0], [3.0, 2.5, 2.6]], "boxes": boxes, "info_json": "{}"})
    return out


def write_synthetic_scene_store(root, entries: list[dict]) -> None:
    """``<root>/scenes/<id>/`` for scene-table ``entries``: the room's boxes as convex pieces
    on a coarse grid, saved like any generated scene, so a synthetic dataset carries its
    geometry as ``validate`` and ``merge`` require."""
    from pathlib import Path

    from datagen.dataset.layout import SCENE_STORE_DIR
    from datagen.scenes.config import GridConfig
    from datagen.scenes.pieces import PieceBuilder
    from datagen.scenes.scene import Scene, build_grids, known_from_rects
    from datagen.scenes.store import SceneStore

    grid = GridConfig(esdf_resolution_m=0.1, floor_resolution_m=0.1, esdf_margin_m=0.1)
    store = SceneStore(Path(root) / SCENE_STORE_DIR)
    for e in entries:
        b = PieceBuilder()
        for cx, cy, cz, sx, sy, sz, yaw in e["boxes"]:
            b.add_box([cx, cy, cz], [sx, sy, sz], yaw, "box")
        pieces = b.build()
        bounds = np.asarray(e["bounds"], dtype=np.float64)
        esdf, floor, _, _ = build_grids(pieces, bounds, known_from_rects([[*bounds[0, :2], *bounds[1, :2]]]), grid)
        store.save(Scene(e["scene_id"], str(e.get("kind", "procedural")), int(e.get("seed", -1)), {"synthetic": True}, bounds,
                         pieces, esdf, floor))


def _room_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """[n, 3] points on the floor, four walls and two box tops, world frame, ~2 mm noise."""
    face = rng.integers(0, 7, n)
    u, v = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
    p = np.empty((n, 3))
    p[:, 0] = np.select([face == 0, face == 1, face == 5, face == 6], [-3.0, 3.0, 0.4 + 1.2 * u, -1.9 + 0.8 * u], -3 + 6 * u)
    p[:, 1] = np.select([face == 2, face == 3, face == 5, face == 6], [-2.5, 2.5, 0.7 + 0.6 * v, -1.4 + 0.8 * v], -2.5 + 5 * v)
    p[:, 1] = np.where(face < 2, -2.5 + 5 * u, p[:, 1])
    p[:, 2] = np.select([face == 4, face == 5, face == 6], [0.0, 0.8, 1.0], 2.6 * v)
    return p + rng.normal(0.0, 0.002, p.shape)


def _to_robot(p_world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = p_world[..., :2] - pose[:2]
    out = p_world.copy()
    out[..., 0] = c * d[..., 0] + s * d[..., 1]
    out[..., 1] = -s * d[..., 0] + c * d[..., 1]
    return out


def _observation(pose, arm, target_world, goal_world, n, rng, prefix):
    n_robot = int(round(n * _TYPE_FRACTIONS[0]))
    n_target = int(round(n * _TYPE_FRACTIONS[1]))
    n_scene = n - n_robot - n_target
    robot = rng.normal([0.1, 0.0, 0.4], [0.25, 0.2, 0.2], (n_robot, 3))
    target = _to_robot(target_world + rng.normal(0, 0.03, (n_target, 3)), pose)
    scene = _to_robot(_room_points(n_scene, rng), pose)
    pts = np.concatenate([robot, target, scene]).astype(np.float32)
    types = np.concatenate([np.zeros(n_robot), np.ones(n_target), np.full(n_scene, 2)]).astype(np.uint8)
    return {
        f"{prefix}obs_points": pts, f"{prefix}obs_types": types, f"{prefix}obs_state": arm.astype(np.float32),
        f"{prefix}obs_goal_pos": _to_robot(target_world[None], pose)[0].astype(np.float32),
        f"{prefix}obs_goal_quat_wxyz": np.array([1.0, 0, 0, 0], np.float32),
        f"{prefix}obs_goal_points": _to_robot(goal_world, pose).astype(np.float32),
        f"{prefix}obs_base_pose": np.asarray(pose, np.float64),
    }


def make_synthetic_rows(n: int, split: str, rng: np.random.Generator, dims: dict | None = None,
                        scene_ids: list[str] | None = None, id_prefix: str = "") -> list[dict]:
    """``n`` schema-conforming rows of ``split``; ids are ``{id_prefix}{split}-{i:06d}``."""
    dims = dict(DEFAULT_DIMS, **(dims or {}))
    H, N, G = dims["H"], dims["N"], dims["G"]
    scene_ids = scene_ids or ["room-000"]
    rows = []
    for i in range(n):
        start = np.concatenate([rng.uniform(-1.5, 1.5, 2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-1, 1, 6)])
        s = np.linspace(0.0, 1.0, H)[:, None]
        goal_q = start + np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 1), rng.uniform(-0.5, 0.5, 6)])
        action = (start + (goal_q - start) * (3 * s**2 - 2 * s**3)).astype(np.float32)
        action[0] = start.astype(np.float32)
        target = rng.uniform([-1, -1, 0.5], [1, 1, 1.2])
        goal_pts = target + np.array([[0, 0, 0], [-0.08, 0.03, 0], [-0.08, -0.03, 0], [-0.08, 0, 0.03]])[:G]
        quality = "high" if split == "il" or rng.uniform() < 0.8 else "suboptimal"
        defects = [] if quality == "high" else sorted(rng.choice(["goal", "collision", "clearance", "non_smooth"], rng.integers(1, 3), replace=False).tolist())
        end = action[-1].astype(np.float64)
        row = {
            "episode_id": f"{id_prefix}{split}-{i:06d}", "scene_id": scene_ids[i % len(scene_ids)],
            "task_id": f"{id_prefix}{split}-task-{i:06d}", "split": split, "seed": int(rng.integers(0, 2**31)),
            "quality": quality, "defects": defects, "success": quality == "high" or "goal" not in defects,
            "start_q": start, "target_pos": target, "target_quat_wxyz": np.array([1.0, 0, 0, 0]),
            "target_goal_points": goal_pts, "action": action,
            "resample_mode": "base_arclength" if rng.uniform() < 0.7 else "whole_body",
            **_observation(start[:3], start[3:], target, goal_pts, N, rng, ""),
            **_observation(end[:3], end[3:], target, goal_pts, N, rng, "next_"),
            "reward_goal_raw": -abs(rng.normal(0.1, 0.05)), "reward_lim_raw": -abs(rng.normal(0.02, 0.01)),
            "reward_colli_raw": -abs(rng.normal(0.05, 0.05)), "reward_smooth_raw": -abs(rng.normal(0.01, 0.005)),
            "reward_joint_raw": -abs(rng.normal(0.0, 0.01)), "reward": 0.0, "done": True,
            "planner_mode": "converged" if quality == "high" else "relaxed",
            "planner_relaxation": "none" if quality == "high" else "early_stop",
            "planner_status": "Solve_Succeeded" if quality == "high" else "Maximum_Iterations_Exceeded",
            "planner_iterations": int(rng.integers(10, 200)), "planner_solve_time_s": float(rng.gamma(2.0, 0.08)),
            "planner_cost": float(rng.gamma(2.0, 1.0)), "planner_constraint_violation": float(abs(rng.normal(0, 1e-6))),
            "ee_pos_error_m": float(abs(rng.normal(0.005, 0.003))), "ee_rot_error_rad": float(abs(rng.normal(0.02, 0.01))),
            "min_clearance_m": float(rng.normal(0.05, 0.03)), "in_collision": "collision" in defects,
            "joint_limit_violation_rad": 0.0, "base_path_length_m": float(np.abs(np.diff(action[:, :2], axis=0)).sum()),
            "arm_path_length_rad": float(np.abs(np.diff(action[:, 3:], axis=0)).sum()),
            "smoothness": float((np.diff(action, 2, axis=0) ** 2).mean()), "max_curvature_per_m": float(rng.uniform(0, 2)),
        }
        rows.append(row)
    assert set(rows[0]) == set(row_schema().names) if rows else True
    return rows


def fake_sphere_centers(q: np.ndarray, count: int = 8) -> np.ndarray:
    """[H, 9] -> [H, count, 3]: spheres stacked above the base (a stand-in for K.sphere_centers)."""
    q = np.asarray(q, np.float64)
    z = np.linspace(0.1, 0.9, count)
    out = np.zeros(q.shape[:-1] + (count, 3))
    out[..., 0] = q[..., None, 0] + 0.1 * np.cos(q[..., None, 2])
    out[..., 1] = q[..., None, 1] + 0.1 * np.sin(q[..., None, 2])
    out[..., 2] = z
    return out
