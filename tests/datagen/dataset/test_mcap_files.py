"""MCAP shards: readable by the mcap reader, CRCs valid, Foxglove schema names, time order;
messages valid against the Foxglove JSON Schemas; the robot's spheres, rebuilt from /tf
and the frame-locked /robot entities as Foxglove does, land where forward kinematics puts
them; the size-saving choices (thinned, grid-snapped scene cloud) are what the file says."""

from __future__ import annotations

import base64
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

import planner.robot.kinematics as K
from datagen.dataset.layout import read_json
from datagen.dataset.mcap_writer import (POINT_GRID_M, SphereModel, chain_transforms, quat_xyzw, spheres_message,
                                         tf_message, tf_messages, write_mcap)
from datagen.dataset.schema import rows_to_table
from datagen.dataset.synthetic import fake_sphere_centers, make_synthetic_rows, synthetic_scenes
from planner.robot import load_robot

from pathlib import Path

ROBOT_FILE = Path(__file__).resolve().parents[3] / "planner" / "robots" / "z1_tracer.toml"


def _messages(path):
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        msgs = [(ch.topic, schemas[ch.schema_id].name, m.log_time, json.loads(m.data))
                for _, ch, m in r.iter_messages(log_time_order=False)]
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return summary, msgs, meta


def test_mcap_readback(good_dataset):
    man = read_json(good_dataset / "manifest.json")
    shard = man["splits"]["rl"]["shards"][0]
    summary, msgs, meta = _messages(good_dataset / shard["mcap"])
    names = {s.name for s in summary.schemas.values()}
    assert names == {"foxglove.PointCloud", "foxglove.SceneUpdate", "foxglove.FrameTransforms"}
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    for s in summary.schemas.values():
        assert json.loads(s.data)["title"] == s.name
    times = [t for _, _, t, _ in msgs]
    assert times == sorted(times) and len(times) > 0
    assert {"/robot", "/tf", "/scene", "/plan", "/observation/robot"} <= {m[0] for m in msgs}
    pc = next(m for tp, _, _, m in msgs if tp == "/observation/scene")
    assert pc["point_stride"] == 12 and [f["name"] for f in pc["fields"]] == ["x", "y", "z"]
    eps = [v for k, v in meta.items() if k.startswith("episode:")]
    assert len(eps) == shard["rows"]
    assert {"quality", "defects", "reward_goal_raw", "reward_colli_raw", "success"} <= set(eps[0])
    assert float(eps[0]["reward_goal_raw"]) <= 0.0


def test_messages_match_foxglove_schemas(good_dataset):
    jsonschema = pytest.importorskip("jsonschema")
    shard = read_json(good_dataset / "manifest.json")["splits"]["il"]["shards"][0]
    summary, msgs, _ = _messages(good_dataset / shard["mcap"])
    validators = {s.name: jsonschema.Draft7Validator(json.loads(s.data)) for s in summary.schemas.values()}
    first = {}
    for topic, schema, _, msg in msgs:
        first.setdefault(topic, (schema, msg))
    assert len(first) == 7
    for topic, (schema, msg) in first.items():
        errors = list(validators[schema].iter_errors(msg))
        assert not errors, f"{topic}: {errors[0].message}"


def _compose(transforms, frame):
    """World transform of ``frame`` from a list of parent -> child FrameTransforms."""
    by_child = {t["child_frame_id"]: t for t in transforms}
    T = np.eye(4)
    while frame != "world":
        t = by_child[frame]
        x, y, z, w = (t["rotation"][k] for k in "xyzw")
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        A = np.eye(4)
        A[:3, :3], A[:3, 3] = R, [t["translation"][k] for k in "xyz"]
        T = A @ T
        frame = t["parent_frame_id"]
    return T


def test_spheres_follow_forward_kinematics(good_dataset):
    """What a viewer draws: frame-locked spheres placed by the /tf chain, vs K.sphere_centers."""
    robot = load_robot(ROBOT_FILE)
    shard = read_json(good_dataset / "manifest.json")["splits"]["rl"]["shards"][1]
    _, msgs, meta = _messages(good_dataset / shard["mcap"])
    action = np.stack(pq.read_table(good_dataset / shard["parquet"], columns=["action"]).column("action").to_numpy(
        zero_copy_only=False)[0].tolist()).astype(np.float64)
    robot_msgs = [m for tp, _, _, m in msgs if tp == "/robot"]
    tfs = [m for tp, _, _, m in msgs if tp == "/tf"]
    assert len(robot_msgs) == shard["rows"] and len(tfs) == shard["rows"] * 50  # spheres once per episode
    ents = robot_msgs[0]["entities"]
    assert all(e["frame_locked"] for e in ents) and sum(len(e["spheres"]) for e in ents) == robot.spheres.count
    want = K.sphere_centers(robot, action)  # [H, S, 3]
    worst = 0.0
    for k in (0, 17, 49):
        got = []
        for e in ents:
            T = _compose(tfs[k]["transforms"], e["frame_id"])
            got += [T[:3, :3] @ [s["pose"]["position"][a] for a in "xyz"] + T[:3, 3] for s in e["spheres"]]
        order = np.concatenate([np.flatnonzero(robot.spheres.body == robot.bodies.index(e["frame_id"])) for e in ents])
        worst = max(worst, float(np.abs(np.asarray(got) - want[k][order]).max()))
    assert worst < 1e-3, worst  # viewing precision: 0.1 mm translations, 1e-4 quaternion components


def test_scene_cloud_thinned_and_snapped(good_dataset):
    shard = read_json(good_dataset / "manifest.json")["splits"]["il"]["shards"][0]
    _, msgs, meta = _messages(good_dataset / shard["mcap"])
    t = pq.read_table(good_dataset / shard["parquet"], columns=["obs_points", "obs_types"])
    pts = np.asarray(t.column("obs_points")[0].as_py(), np.float32)
    types = np.asarray(t.column("obs_types")[0].as_py())
    stride = int(meta["dataset"]["scene_point_stride"])
    assert float(meta["dataset"]["point_grid_m"]) == POINT_GRID_M
    assert stride == 1  # N = 96 here: fewer scene points than the 1024 cap
    pc = next(m for tp, _, _, m in msgs if tp == "/observation/scene")
    shown = np.frombuffer(base64.b64decode(pc["data"]), "<f4").reshape(-1, 3)
    np.testing.assert_array_equal(shown / POINT_GRID_M, np.round(shown / POINT_GRID_M))
    np.testing.assert_allclose(shown, pts[types == 2][::stride], atol=POINT_GRID_M / 2 + 1e-7)


def test_default_settings_cap_scene_points(tmp_path):
    rows = make_synthetic_rows(2, "rl", np.random.default_rng(0))  # N = 2816: 2048 scene points
    table = rows_to_table(rows, {"H": 50, "N": 2816, "G": 4})
    scenes = {s["scene_id"]: s for s in synthetic_scenes(1)}
    write_mcap(tmp_path / "a.mcap", table, scenes, {"H": 50, "N": 2816, "G": 4}, "rl/00000",
               SphereModel(np.full(8, 0.06), fake_sphere_centers))
    _, msgs, meta = _messages(tmp_path / "a.mcap")
    assert meta["dataset"]["scene_point_stride"] == "2"
    clouds = {tp: len(base64.b64decode(m["data"])) // 12 for tp, _, _, m in msgs[:8] if tp.startswith("/observation")}
    assert clouds == {"/observation/robot": 512, "/observation/target": 256, "/observation/scene": 1024}
    # world-centre SphereModel: every waypoint republishes the spheres, /tf is world -> base only
    robot = [m for tp, _, _, m in msgs if tp == "/robot"]
    assert len(robot) == 100 and len(robot[3]["entities"][0]["spheres"]) == 8
    c = fake_sphere_centers(rows[0]["action"].astype(np.float64))
    got = [[s["pose"]["position"][a] for a in "xyz"] for s in robot[3]["entities"][0]["spheres"]]
    np.testing.assert_allclose(got, c[3], atol=5e-4 + 1e-9)
    tf = [m for tp, _, _, m in msgs if tp == "/tf"][3]["transforms"]
    assert [(x["parent_frame_id"], x["child_frame_id"]) for x in tf] == [("world", "base")]


def test_templated_json_equals_json_dumps():
    """The fast %-templates give the same parsed message as building it with json."""
    rng = np.random.default_rng(1)
    c = rng.normal(0, 1, (5, 3))
    m = json.loads(spheres_message(c, np.array([0.05, 0.06, 0.07, 0.08, 0.09]), 3_200_000_001))
    assert m["entities"][0]["timestamp"] == {"sec": 3, "nsec": 200_000_001}
    sph = m["entities"][0]["spheres"]
    np.testing.assert_allclose([[s["pose"]["position"][a] for a in "xyz"] for s in sph], np.round(c, 3), atol=1e-12)
    assert [s["size"]["x"] for s in sph] == [0.1, 0.12, 0.14, 0.16, 0.18]
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, :3] = Rotation.random(3, random_state=2).as_matrix()
    T[:, :3, 3] = rng.normal(0, 1, (3, 3))
    tf = json.loads(tf_message(chain_transforms(T[None])[0], ("a", "b", "c"), 5))["transforms"]
    assert [(x["parent_frame_id"], x["child_frame_id"]) for x in tf] == [("world", "a"), ("a", "b"), ("b", "c")]
    for name, Tw in zip("abc", T):
        np.testing.assert_allclose(_compose(tf, name), Tw, atol=1e-3)
    q = quat_xyzw(T[:, :3, :3])
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), T[:, :3, :3], atol=1e-12)
    # an episode's /tf messages in one batch are the per-waypoint messages, byte for byte
    Th = np.tile(np.eye(4), (4, 3, 1, 1))
    Th[..., :3, :3] = Rotation.random(12, random_state=3).as_matrix().reshape(4, 3, 3, 3)
    Th[..., :3, 3] = rng.normal(0, 1, (4, 3, 3))
    times = [5, 1_000_000_007, 2_500_000_000, 3_000_000_001]
    chain = chain_transforms(Th)
    assert tf_messages(chain, ("a", "b", "c"), times) == [tf_message(chain[k], ("a", "b", "c"), t) for k, t in enumerate(times)]
    assert json.loads(tf_messages(chain, ("a", "b", "c"), times)[1])["transforms"][2]["timestamp"] == {"sec": 1, "nsec": 7}
