"""Robot-centric observations (paper, Sec. "Network Architecture"; schema group ``obs``).

An observation at configuration ``q`` is a point cloud in the **robot frame** (the base
frame at ``q``: x forward, z up, origin on the floor at the footprint centre) with a type
per point, plus the arm state and the goal in that frame:

* type 0, robot body (512 points): sampled once, with a fixed seed, on every collision
  mesh in its own body frame, then moved by forward kinematics. The base box gets 128
  of them (six flat faces need few points) and the arm and gripper bodies share the other
  384 by surface area, so the arm, which is what moves relative to the robot frame, is
  drawn densely rather than drowned by the base's 1.1 m^2 of box;
* type 1, target (256 points): the gripper (gripperStator + gripperMover meshes, sampled
  once by area) placed so that its tool frame sits at the target pose, i.e. a picture of
  where the gripper must end up;
* type 2, scene (2048 points): a per-scene pool of obstacle-surface samples
  (``Scene.sample_surface_points``, drawn once per scene with a seed derived from the
  scene seed), cropped to the workspace box ``x in [-1.5, 3.5], y in [-2.5, 2.5],
  z in [0, 2]`` m of the robot frame — 3.5 m ahead because the base drives forward toward
  its targets, 1.5 m behind for what a turn sweeps, 2 m up covering the arm's reach —
  and resampled to exactly 2048 with a per-row generator (with replacement when the crop
  holds fewer). A crop holding no point at all (an open area) takes the 2048 pool points
  nearest to the robot instead: points are always real surface points, never padding.

The goal is given as the target tool position, its orientation (wxyz) and the gripper
goal points, all in the robot frame; ``obs_state`` is the six arm joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.robot import kinematics as K
from planner.robot.model import RobotModel
from rlmm_core.geometry import quat_wxyz_from_matrix, to_robot_frame, yaw_matrix

N_ROBOT, N_TARGET, N_SCENE = 512, 256, 2048
N_ROBOT_BASE = 128  # of the 512 robot points, on the base box
TYPE_ROBOT, TYPE_TARGET, TYPE_SCENE = 0, 1, 2
GRIPPER_BODIES = ("gripperStator", "gripperMover")
#: Workspace crop in the robot frame, m: [[xmin, ymin, zmin], [xmax, ymax, zmax]].
WORKSPACE_BOX = np.array([[-1.5, -2.5, 0.0], [3.5, 2.5, 2.0]])
SCENE_POOL_POINTS = 100_000  # per scene; a 10 x 8 m house leaves ~10^4 in a crop
_BODY_SAMPLE_SEED = 20240611  # fixed: robot and gripper points are the same in every row


def _sample_mesh(mesh, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` area-uniform points on a trimesh surface (own sampler: trimesh's draws from
    the global numpy state and its count depends on rejection, so it is not reproducible)."""
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(tri), size=n, p=area / area.sum())
    a, b = rng.random((2, n))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[pick]
    return t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])


def _split_by_area(areas: np.ndarray, total: int) -> np.ndarray:
    """Integer counts summing to ``total``, proportional to ``areas`` (largest remainders)."""
    raw = areas / areas.sum() * total
    n = np.floor(raw).astype(int)
    n[np.argsort(-(raw - n), kind="stable")[: total - n.sum()]] += 1
    return n


@dataclass
class BodyPoints:
    """Points fixed on robot bodies: ``body`` [P] index into ``robot.bodies``, ``local`` [P, 3]."""

    body: np.ndarray
    local: np.ndarray

    def world(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        """World positions at configuration ``q`` [9] -> [P, 3]."""
        T = K.body_transforms(robot, q)[self.body]  # [P, 4, 4]
        return np.einsum("pij,pj->pi", T[:, :3, :3], self.local) + T[:, :3, 3]


class ObservationBuilder:
    """Builds observations for one robot; scene pools are cached per scene id."""

    def __init__(self, robot: RobotModel, n_robot: int = N_ROBOT, n_target: int = N_TARGET, n_scene: int = N_SCENE,
                 workspace_box: np.ndarray = WORKSPACE_BOX, pool_points: int = SCENE_POOL_POINTS) -> None:
        self.robot = robot
        self.n_robot, self.n_target, self.n_scene = n_robot, n_target, n_scene
        self.box = np.asarray(workspace_box, dtype=np.float64).reshape(2, 3)
        self.pool_points = int(pool_points)
        rng = np.random.default_rng(_BODY_SAMPLE_SEED)
        meshes = {b: robot.collision_mesh(b) for b in robot.bodies}
        self.robot_points = self._robot_points(meshes, rng)
        self.gripper_local = self._gripper_points(meshes, rng)
        self._pools: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ fixed point sets
    def _robot_points(self, meshes: dict, rng: np.random.Generator) -> BodyPoints:
        bodies = self.robot.bodies
        n_base = min(N_ROBOT_BASE * self.n_robot // N_ROBOT, self.n_robot)
        arm = [b for b in bodies if b != bodies[0]]
        counts = [n_base, *_split_by_area(np.array([meshes[b].area for b in arm]), self.n_robot - n_base)]
        idx, local = [], []
        for b, n in zip(bodies, counts):
            if n:
                idx.append(np.full(n, bodies.index(b)))
                local.append(_sample_mesh(meshes[b], n, rng))
        return BodyPoints(np.concatenate(idx), np.concatenate(local))

    def _gripper_points(self, meshes: dict, rng: np.random.Generator) -> np.ndarray:
        """Gripper surface points in the **tool frame** [n_target, 3] (fixed opening)."""
        counts = _split_by_area(np.array([meshes[b].area for b in GRIPPER_BODIES]), self.n_target)
        q0 = np.zeros(9)
        T_tool_inv = np.linalg.inv(K.tool_pose(self.robot, q0))
        bt = K.body_transforms(self.robot, q0)
        out = []
        for b, n in zip(GRIPPER_BODIES, counts):
            T = T_tool_inv @ bt[self.robot.body_index(b)]  # body frame -> tool frame (constant)
            p = _sample_mesh(meshes[b], int(n), rng)
            out.append(p @ T[:3, :3].T + T[:3, 3])
        return np.concatenate(out)

    def scene_pool(self, scene) -> np.ndarray:
        """The scene's surface-point pool [P, 3] (world), drawn once per scene id."""
        pool = self._pools.get(scene.id)
        if pool is None:
            seed = np.random.SeedSequence([0 if scene.seed is None else int(scene.seed), 7919])
            pool = np.asarray(scene.sample_surface_points(self.pool_points, np.random.default_rng(seed)), dtype=np.float64)
            if len(pool) == 0:
                raise ValueError(f"scene {scene.id} has no obstacle surface to observe")
            self._pools[scene.id] = pool
        return pool

    # ------------------------------------------------------------------ one observation
    def scene_points_robot(self, scene, q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Exactly ``n_scene`` scene points in the robot frame at ``q`` [n_scene, 3]."""
        local = to_robot_frame(self.scene_pool(scene), q)
        inside = np.flatnonzero(np.all((local >= self.box[0]) & (local <= self.box[1]), axis=1))
        if len(inside) == 0:  # open area: the nearest real surface points instead
            inside = np.argsort(np.linalg.norm(local[:, :2], axis=1), kind="stable")[: self.n_scene]
        pick = rng.choice(inside, size=self.n_scene, replace=len(inside) < self.n_scene)
        return local[pick]

    def observe(self, scene, q: np.ndarray, target_T: np.ndarray, target_goal_points: np.ndarray,
                rng: np.random.Generator, prefix: str = "") -> dict[str, np.ndarray]:
        """The ``obs_*`` (or ``next_obs_*`` with ``prefix="next_"``) columns at ``q`` [9]."""
        q = np.asarray(q, dtype=np.float64)
        robot_pts = to_robot_frame(self.robot_points.world(self.robot, q), q)
        target_pts = to_robot_frame(self.gripper_local @ target_T[:3, :3].T + target_T[:3, 3], q)
        scene_pts = self.scene_points_robot(scene, q, rng)
        pts = np.concatenate([robot_pts, target_pts, scene_pts]).astype(np.float32)
        types = np.concatenate([np.full(len(robot_pts), TYPE_ROBOT), np.full(len(target_pts), TYPE_TARGET),
                                np.full(len(scene_pts), TYPE_SCENE)]).astype(np.uint8)
        R = yaw_matrix(q[2])
        return {
            f"{prefix}obs_points": pts,
            f"{prefix}obs_types": types,
            f"{prefix}obs_state": q[3:].astype(np.float32),
            f"{prefix}obs_goal_pos": to_robot_frame(target_T[None, :3, 3], q)[0].astype(np.float32),
            f"{prefix}obs_goal_quat_wxyz": quat_wxyz_from_matrix(R.T @ target_T[:3, :3]).astype(np.float32),
            f"{prefix}obs_goal_points": to_robot_frame(np.asarray(target_goal_points), q).astype(np.float32),
            f"{prefix}obs_base_pose": q[:3].copy(),
        }
