"""One MCAP per Parquet shard, for looking at the data in Foxglove.

Messages are JSON with the well-known Foxglove JSON Schemas (``datasets/schema/foxglove``),
so Foxglove renders them with no extension: per episode, the observation as ``foxglove.PointCloud``
messages on ``/observation/{robot,target,scene}`` (one per point type; robot-frame points
placed by the start base pose), the planned base path and the target goal points as a
``foxglove.SceneUpdate`` on ``/plan``, the robot's collision spheres on ``/robot``, and for
each of the H waypoints one ``foxglove.FrameTransforms`` on ``/tf``. With a body-frame
``SphereModel`` (``SphereModel.from_robot``, what the generator uses) the spheres are
published once per episode as entities frame-locked to the robot's body frames and /tf
carries the chain world -> base -> link00 -> ... per waypoint, so Foxglove moves them;
with world centres only, /tf is world -> base and every waypoint republishes all spheres
in the world frame. The scene's geometry is a scene entity on ``/scene``,
republished when the scene changes. Episodes follow one another in time; each has an MCAP
metadata record ``episode:<episode_id>`` with its labels and raw reward components.

Waypoints are shown 0.1 s apart (the chunk itself has no time law) and episodes 1 s
apart. This file is for viewing; the Parquet shard holds the exact values. To keep it small
(storage target: <= 100 kB per transition, Parquet + MCAP): point-cloud coordinates are
snapped to a 2^-10 m (~1 mm) grid and kept as FLOAT32 fields (Foxglove shows them in metres,
and the zeroed low mantissa bits compress; an INT16 millimetre field would need a scale
Foxglove cannot apply), the scene cloud shows every k-th scene point, k =
ceil(scene points / ``scene_points``) (1024 of 2048 at default settings; robot and target
points are all shown), /tf translations are rounded to 0.1 mm and rotations (quaternion
components) to 1e-4, world-frame sphere centres to 1 mm and other JSON coordinates to 0.1 mm. The ``dataset`` metadata record states the grid and the scene-point stride.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pyarrow as pa
from mcap.writer import CompressionType, Writer

from datagen.dataset.layout import FORMAT_VERSION, SCHEMA_DIR, atomic_path
from datagen.dataset.schema import column_to_numpy, row_schema
from rlmm_core.geometry import quat_wxyz_from_matrix

FOXGLOVE_SCHEMAS = ("foxglove.PointCloud", "foxglove.SceneUpdate", "foxglove.FrameTransforms")
#: Schemas a reader may meet in shards of this format major version (1.x wrote /tf as FrameTransform).
KNOWN_FOXGLOVE_SCHEMAS = FOXGLOVE_SCHEMAS + ("foxglove.FrameTransform",)
WAYPOINT_DT_NS = 100_000_000  # 0.1 s between shown waypoints
EPISODE_GAP_NS = 1_000_000_000
T0_NS = 1_000_000_000
POINT_GRID_M = 2.0 ** -10  # point-cloud coordinates are multiples of this (exact in float32)
MCAP_SCENE_POINTS = 1024  # default cap on the scene points shown per observation (0: all)
POINT_TYPES = {0: "robot", 1: "target", 2: "scene"}  # obs_types values -> /observation/<name>
TOPICS = {"/scene": "foxglove.SceneUpdate", **{f"/observation/{n}": "foxglove.PointCloud" for n in POINT_TYPES.values()},
          "/plan": "foxglove.SceneUpdate",
          "/tf": "foxglove.FrameTransforms", "/robot": "foxglove.SceneUpdate"}


@dataclass(frozen=True)
class SphereModel:
    """What the MCAP needs to draw the robot (kept out of Parquet: it follows from the
    action and the robot file). Two ways to give it:

    - body frames (``SphereModel.from_robot(robot)``; small files): ``body`` [S] index into
      ``body_names``, ``center_local`` [S, 3] in the body frame, and ``body_poses`` from a
      chunk [H, 9] to world body transforms [H, B, 4, 4]. The spheres are published once
      per episode, frame-locked to their body frames, and each waypoint publishes only
      the B transforms of the chain world -> body 0 -> body 1 -> ...;
    - world centres: ``centers`` from a chunk [H, 9] to world sphere centres [H, S, 3];
      every waypoint then republishes all S spheres (about 10x the bytes for the Z1).
    """

    radii: np.ndarray
    centers: Callable[[np.ndarray], np.ndarray] | None = None
    body: np.ndarray | None = None
    center_local: np.ndarray | None = None
    body_names: tuple[str, ...] = ()
    body_poses: Callable[[np.ndarray], np.ndarray] | None = None

    def __post_init__(self):
        n = len(np.asarray(self.radii).reshape(-1))
        framed = self.body_poses is not None
        if self.centers is None and not framed:
            raise ValueError("SphereModel needs centers= or body frames (body, center_local, body_names, body_poses)")
        if framed:
            if self.body is None or self.center_local is None or not self.body_names:
                raise ValueError("body_poses= needs body=, center_local= and body_names=")
            if np.asarray(self.body).shape != (n,) or np.asarray(self.center_local).shape != (n, 3):
                raise ValueError(f"body [S] and center_local [S, 3] must match the {n} radii")
            names = list(self.body_names)
            if len(set(names)) != len(names) or "world" in names or int(np.max(self.body)) >= len(names):
                raise ValueError(f"body_names must be unique, not 'world', and cover every body index: {names}")

    @property
    def framed(self) -> bool:
        return self.body_poses is not None

    @classmethod
    def from_robot(cls, robot) -> "SphereModel":
        """The robot's collision spheres on its body frames (``planner.robot.RobotModel``)."""
        import planner.robot.kinematics as K

        sp = robot.spheres
        return cls(radii=np.asarray(sp.radius, np.float64), centers=lambda q: K.sphere_centers(robot, q),
                   body=np.asarray(sp.body, np.int64), center_local=np.asarray(sp.center_local, np.float64),
                   body_names=tuple(robot.bodies), body_poses=lambda q: K.body_transforms(robot, q))


@lru_cache(maxsize=None)
def foxglove_schema_bytes(name: str) -> bytes:
    """The JSON Schema text of a Foxglove message (``foxglove.PointCloud`` -> PointCloud.json)."""
    return (SCHEMA_DIR / "foxglove" / f"{name.split('.', 1)[1]}.json").read_bytes()


def _r(x) -> float:
    return round(float(x), 4)


def _v3(p) -> dict:
    return {"x": _r(p[0]), "y": _r(p[1]), "z": _r(p[2])}


def _yaw_quat(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": _r(np.sin(yaw / 2)), "w": _r(np.cos(yaw / 2))}


def _pose(p, yaw: float = 0.0) -> dict:
    return {"position": _v3(p), "orientation": _yaw_quat(yaw)}


def _time(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _color(rgb, a: float = 1.0) -> dict:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


def episode_time_ns(i: int, horizon: int) -> int:
    """Log time of episode ``i``'s first waypoint within its shard."""
    return T0_NS + i * (horizon * WAYPOINT_DT_NS + EPISODE_GAP_NS)


def _scene_update(scene: dict, t: int) -> dict:
    cubes = [{"pose": _pose(b[:3], b[6]), "size": _v3(b[3:6]), "color": _color((0.55, 0.45, 0.35), 0.8)}
             for b in np.asarray(scene.get("boxes", []), np.float64).reshape(-1, 7)]
    lo, hi = np.asarray(scene["bounds"], np.float64)
    floor = [{"pose": _pose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -0.005]),
              "size": _v3([hi[0] - lo[0], hi[1] - lo[1], 0.01]), "color": _color((0.85, 0.85, 0.8), 0.5)}]
    ent = {"timestamp": _time(t), "frame_id": "world", "id": "scene", "lifetime": {"sec": 0, "nsec": 0},
           "frame_locked": False, "metadata": [{"key": "scene_id", "value": scene["scene_id"]},
                                               {"key": "kind", "value": str(scene.get("kind", ""))}],
           "cubes": floor + cubes}
    tris = scene.get("triangles")
    if tris is not None and len(tris):
        ent["triangles"] = [{"pose": _pose([0, 0, 0]), "points": [_v3(p) for p in np.asarray(tris).reshape(-1, 3)],
                             "color": _color((0.6, 0.55, 0.5), 0.8)}]
    return {"deletions": [{"timestamp": _time(t), "type": 1, "id": ""}], "entities": [ent]}


def _point_cloud(points: np.ndarray, base_pose: np.ndarray, t: int) -> dict:
    # x, y, z float32 (stride 12 keeps base64 aligned to points) on a 2^-10 m grid.
    packed = (np.round(np.asarray(points, np.float64) / POINT_GRID_M) * POINT_GRID_M).astype("<f4")
    fields = [{"name": "x", "offset": 0, "type": 7}, {"name": "y", "offset": 4, "type": 7},
              {"name": "z", "offset": 8, "type": 7}]
    return {"timestamp": _time(t), "frame_id": "world", "pose": _pose([base_pose[0], base_pose[1], 0.0], base_pose[2]),
            "point_stride": 12, "fields": fields, "data": base64.b64encode(packed.tobytes()).decode()}


def scene_point_stride(n_scene: int, scene_points: int) -> int:
    """k such that every k-th scene point is shown (1: all)."""
    return 1 if scene_points <= 0 or n_scene <= scene_points else -(-n_scene // scene_points)


def _plan_update(action: np.ndarray, goal_pts: np.ndarray, t: int, label: str) -> dict:
    path = [{"x": _r(a[0]), "y": _r(a[1]), "z": 0.02} for a in action]
    ent = {"timestamp": _time(t), "frame_id": "world", "id": "plan", "lifetime": {"sec": 0, "nsec": 0},
           "frame_locked": False, "metadata": [],
           "lines": [{"type": 0, "pose": _pose([0, 0, 0]), "thickness": 0.02, "scale_invariant": False,
                      "points": path, "color": _color((0.1, 0.8, 0.2)), "colors": [], "indices": []}],
           "spheres": [{"pose": _pose(p), "size": _v3([0.03] * 3), "color": _color((1.0, 0.2, 0.2))} for p in goal_pts],
           "texts": [{"pose": _pose(goal_pts[0] + [0, 0, 0.15]), "billboard": True, "font_size": 14.0,
                      "scale_invariant": True, "color": _color((1, 1, 1)), "text": label}]}
    return {"deletions": [], "entities": [ent]}


@lru_cache(maxsize=8)
def _spheres_template(radii: tuple) -> str:
    """``%`` template of the /robot SceneUpdate for these radii: slots are sec, nsec, then
    x, y, z of every centre. Formatting one string is ~10x faster than building and
    ``json.dumps``-ing the dicts, and gives the same JSON structure."""
    ent = {"timestamp": {"sec": "@SEC@", "nsec": "@NSEC@"}, "frame_id": "world", "id": "robot",
           "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
           "spheres": [{"pose": {"position": {"x": "@X@", "y": "@Y@", "z": "@Z@"}, "orientation": _yaw_quat(0.0)},
                        "size": _v3([2 * r] * 3), "color": _color((0.2, 0.5, 1.0), 0.6)} for r in radii]}
    text = json.dumps({"deletions": [], "entities": [ent]}, separators=(",", ":")).replace("%", "%%")
    for key, fmt in (("SEC", "%d"), ("NSEC", "%d"), ("X", "%.3f"), ("Y", "%.3f"), ("Z", "%.3f")):
        text = text.replace(f'"@{key}@"', fmt)
    return text


def spheres_message(centers: np.ndarray, radii: np.ndarray, t: int) -> bytes:
    """The /robot ``foxglove.SceneUpdate`` JSON: one sphere per collision sphere, centres
    (world, [S, 3]) rounded to 1 mm."""
    c = np.asarray(centers, np.float64).reshape(-1, 3)
    vals = (t // 1_000_000_000, t % 1_000_000_000, *c.reshape(-1).tolist())
    return (_spheres_template(tuple(float(r) for r in radii)) % vals).encode()


def quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] -> unit quaternions [..., 4] as x, y, z, w with w >= 0
    (Foxglove's field order; one sign so consecutive waypoints do not flip)."""
    return np.roll(quat_wxyz_from_matrix(R), -1, axis=-1)


def chain_transforms(T_world: np.ndarray) -> np.ndarray:
    """World body transforms [H, B, 4, 4] -> [H, B, 4, 4]: body 0 in the world, body b
    in body b-1's frame (the tf chain the MCAP publishes)."""
    T = np.asarray(T_world, np.float64)
    out = T.copy()
    R, p = T[..., :-1, :3, :3], T[..., :-1, :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out[..., 1:, :3, :3] = Rt @ T[..., 1:, :3, :3]
    out[..., 1:, :3, 3] = np.einsum("...ij,...j->...i", Rt, T[..., 1:, :3, 3] - p)
    return out


@lru_cache(maxsize=8)
def _tf_template(frames: tuple) -> str:
    """``%`` template of one /tf ``foxglove.FrameTransforms``: slots are, per transform,
    sec, nsec, translation x, y, z (0.1 mm) and rotation x, y, z, w (1e-5)."""
    items = []
    for parent, child in zip(("world",) + frames[:-1], frames):
        items.append(json.dumps({"timestamp": {"sec": "@D@", "nsec": "@D@"}, "parent_frame_id": parent, "child_frame_id": child,
                                 "translation": {"x": "@T@", "y": "@T@", "z": "@T@"},
                                 "rotation": {"x": "@Q@", "y": "@Q@", "z": "@Q@", "w": "@Q@"}}, separators=(",", ":")))
    text = '{"transforms":[' + ",".join(items).replace("%", "%%") + "]}"
    return text.replace('"@D@"', "%d").replace('"@T@"', "%.4f").replace('"@Q@"', "%.4f")


def tf_message(T_chain: np.ndarray, frames: tuple, t: int) -> bytes:
    """The /tf JSON for one waypoint: ``T_chain`` [B, 4, 4] as ``chain_transforms`` gives."""
    return tf_messages(np.asarray(T_chain)[None], frames, [t])[0]


def tf_messages(T_chain: np.ndarray, frames: tuple, times: Sequence[int]) -> list[bytes]:
    """``tf_message`` for every waypoint of an episode: ``T_chain`` [H, B, 4, 4], one time
    each. The quaternions of all H x B transforms in one call: one call per waypoint made
    them 60 % of an MCAP shard's writing time."""
    T = np.asarray(T_chain, np.float64)
    H, B = T.shape[:2]
    t = np.asarray(times, np.int64)
    stamp = np.broadcast_to(np.stack([t // 1_000_000_000, t % 1_000_000_000], -1)[:, None, :], (H, B, 2))
    vals = np.concatenate([stamp, T[..., :3, 3], quat_xyzw(T[..., :3, :3])], axis=-1).tolist()
    template = _tf_template(tuple(frames))
    out = []
    for per_body in vals:
        args = []
        for r in per_body:
            args += [int(r[0]), int(r[1]), *r[2:]]
        out.append((template % tuple(args)).encode())
    return out


def _base_tf(q: np.ndarray, t: int) -> dict:
    tf = {"timestamp": _time(t), "parent_frame_id": "world", "child_frame_id": "base",
          "translation": {"x": _r(q[0]), "y": _r(q[1]), "z": 0.0}, "rotation": _yaw_quat(q[2])}
    return {"transforms": [tf]}


def _framed_spheres_template(model: SphereModel) -> tuple[str, int]:
    """``%`` template of the robot's frame-locked spheres (one entity per body, locked to its
    frame, holding its spheres) and its entity count. The message is the same for every
    episode but for its timestamps (sec, nsec per entity), so a shard builds it once."""
    ents = []
    for b, name in enumerate(model.body_names):
        sel = np.flatnonzero(np.asarray(model.body) == b)
        if not sel.size:
            continue
        ents.append({"timestamp": {"sec": "@D@", "nsec": "@D@"}, "frame_id": name, "id": f"robot/{name}",
                     "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [],
                     "spheres": [{"pose": _pose(model.center_local[j]), "size": _v3([2 * model.radii[j]] * 3),
                                  "color": _color((0.2, 0.5, 1.0), 0.6)} for j in sel]})
    text = json.dumps({"deletions": [], "entities": ents}, separators=(",", ":")).replace("%", "%%")
    return text.replace('"@D@"', "%d"), len(ents)


def episode_metadata(row: dict) -> dict[str, str]:
    """Labels and raw reward components of one episode, as MCAP metadata (strings only)."""
    keys = ["episode_id", "scene_id", "task_id", "split", "seed", "quality", "success", "resample_mode",
            "reward_goal_raw", "reward_lim_raw", "reward_colli_raw", "reward_smooth_raw", "reward_joint_raw",
            "done", "planner_mode", "planner_status", "planner_iterations", "planner_solve_time_s"]
    out = {k: repr(row[k]) if isinstance(row[k], float) else str(row[k]) for k in keys}
    out["defects"] = ",".join(row["defects"])
    return out


def write_mcap(path: Path, table: pa.Table, scenes: dict[str, dict], dims: dict[str, int], shard: str,
               spheres: SphereModel | None = None, sphere_centers: Sequence[np.ndarray] | None = None,
               scene_points: int = MCAP_SCENE_POINTS) -> None:
    """Write the MCAP for one shard's rows atomically (``sphere_centers`` [H, S, 3] per row
    overrides ``spheres.centers``; with neither, the robot's spheres are left out; at most
    ``scene_points`` scene points per observation are shown, 0 for all)."""
    schema = row_schema()
    arr = {c: column_to_numpy(table.column(c), schema.column(c), dims)
           for c in ("action", "obs_points", "obs_types", "obs_base_pose", "target_goal_points")}
    meta_cols = table.select([c.name for c in schema.columns if not c.shape]).to_pylist()
    H = dims["H"]
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library=f"rlmm-datagen dataset format {FORMAT_VERSION}")
        sids = {n: w.register_schema(name=n, encoding="jsonschema", data=foxglove_schema_bytes(n)) for n in FOXGLOVE_SCHEMAS}
        cids = {topic: w.register_channel(topic=topic, message_encoding="json", schema_id=sids[s]) for topic, s in TOPICS.items()}
        seq = [0]

        def emit(topic: str, msg: dict | bytes, t: int) -> None:
            data = msg if isinstance(msg, bytes) else json.dumps(msg, separators=(",", ":")).encode()
            w.add_message(channel_id=cids[topic], log_time=t, publish_time=t, sequence=seq[0], data=data)
            seq[0] += 1

        n_scene = int((arr["obs_types"] == 2).sum(axis=1).max()) if table.num_rows else 0
        stride = scene_point_stride(n_scene, scene_points)
        w.add_metadata("dataset", {"format_version": FORMAT_VERSION, "shard": shard, "dims": json.dumps(dims),
                                   "waypoint_dt_s": str(WAYPOINT_DT_NS / 1e9), "rows": str(table.num_rows),
                                   "point_grid_m": repr(POINT_GRID_M), "scene_point_stride": str(stride)})
        current_scene = None
        framed, n_framed = None, 0  # the robot's frame-locked spheres: one template per shard
        for i, row in enumerate(meta_cols):
            t = episode_time_ns(i, H)
            if row["scene_id"] != current_scene and row["scene_id"] in scenes:
                emit("/scene", _scene_update(scenes[row["scene_id"]], t), t)
                current_scene = row["scene_id"]
            for code, name in POINT_TYPES.items():
                pts = arr["obs_points"][i][arr["obs_types"][i] == code]
                if code == 2:
                    pts = pts[::stride]
                emit(f"/observation/{name}", _point_cloud(pts, arr["obs_base_pose"][i], t), t)
            label = f"{row['episode_id']} {row['quality']} {','.join(row['defects'])}".strip()
            emit("/plan", _plan_update(arr["action"][i], arr["target_goal_points"][i], t, label), t)
            q = arr["action"][i].astype(np.float64)
            centers = chain = None
            if sphere_centers is not None:
                centers = np.asarray(sphere_centers[i])
            elif spheres is not None and spheres.framed:
                chain = chain_transforms(spheres.body_poses(q))
                if framed is None:
                    framed, n_framed = _framed_spheres_template(spheres)
                emit("/robot", (framed % ((t // 1_000_000_000, t % 1_000_000_000) * n_framed)).encode(), t)
            elif spheres is not None:
                centers = np.asarray(spheres.centers(q))
            if centers is not None:
                radii = spheres.radii if spheres else np.full(centers.shape[1], 0.05)
            tfs = tf_messages(chain, spheres.body_names, [t + k * WAYPOINT_DT_NS for k in range(H)]) if chain is not None else None
            for k in range(H):
                tk = t + k * WAYPOINT_DT_NS
                if tfs is not None:
                    emit("/tf", tfs[k], tk)
                else:
                    emit("/tf", _base_tf(q[k], tk), tk)
                if centers is not None:
                    emit("/robot", spheres_message(centers[k], radii, tk), tk)
            md = episode_metadata(row)
            md["log_time_start_ns"], md["log_time_end_ns"] = str(t), str(t + (H - 1) * WAYPOINT_DT_NS)
            w.add_metadata(f"episode:{row['episode_id']}", md)
        w.finish()
