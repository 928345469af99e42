"""Observations: types and counts, the robot frame, target and scene points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from datagen.observations import N_ROBOT, N_SCENE, N_TARGET, ObservationBuilder, to_robot_frame
from planner.robot import kinematics as K
from rlmm_core.geometry import quat_wxyz_from_matrix


class _PointScene:
    """A scene seen only through ``sample_surface_points`` (all an observation needs)."""

    def __init__(self, pts: np.ndarray, sid: str = "pts") -> None:
        self.id, self.seed, self._pts = sid, 1, pts

    def sample_surface_points(self, n, rng):
        return self._pts[rng.integers(0, len(self._pts), n)]


@pytest.fixture(scope="module")
def builder(robot_s):
    return ObservationBuilder(robot_s)


def _pose(x, y, th, arm):
    return np.concatenate([[x, y, th], arm])


def test_types_counts_and_dtypes(builder, robot_s, arm_home, proc_scene):
    q = _pose(*proc_scene.floor.sample_free(1, np.random.default_rng(0))[0], 0.3, arm_home)
    T = K.tool_pose(robot_s, q)
    o = builder.observe(proc_scene, q, T, K.goal_points(robot_s, q), np.random.default_rng(1))
    assert o["obs_points"].shape == (N_ROBOT + N_TARGET + N_SCENE, 3) and o["obs_points"].dtype == np.float32
    types = o["obs_types"]
    assert types.dtype == np.uint8
    assert [(types == k).sum() for k in (0, 1, 2)] == [512, 256, 2048]
    assert (np.diff(types.astype(int)) >= 0).all()  # robot, then target, then scene
    assert o["obs_state"].shape == (6,) and np.allclose(o["obs_state"], arm_home)
    np.testing.assert_array_equal(o["obs_base_pose"], q[:3])


def test_scene_point_straight_ahead_has_positive_x(builder, arm_home):
    th = 2.0  # the robot faces 2 rad in the world
    q = _pose(1.0, -2.0, th, arm_home)
    ahead = np.array([1.0 + 1.5 * math.cos(th), -2.0 + 1.5 * math.sin(th), 0.8])  # 1.5 m in front, 0.8 m up
    scene = _PointScene(np.tile(ahead, (10, 1)), "ahead")
    o = builder.observe(scene, q, np.eye(4), np.zeros((4, 3)), np.random.default_rng(0))
    sp = o["obs_points"][o["obs_types"] == 2]
    np.testing.assert_allclose(sp, np.tile([1.5, 0.0, 0.8], (N_SCENE, 1)), atol=1e-6)
    left = to_robot_frame(np.array([[1.0 - math.sin(th), -2.0 + math.cos(th), 0.0]]), q)[0]
    np.testing.assert_allclose(left, [0.0, 1.0, 0.0], atol=1e-12)  # y is to the robot's left


def test_workspace_crop_and_no_padding(builder, arm_home):
    q = _pose(0.0, 0.0, 0.0, arm_home)
    inside = np.array([[1.0, 0.5, 0.5], [2.0, -1.0, 1.0], [-1.0, 2.0, 0.1]])
    outside = np.array([[10.0, 0.0, 0.5], [0.0, 0.0, 3.0], [-3.0, 0.0, 0.5]])
    o = builder.observe(_PointScene(np.vstack([inside, outside]), "crop"), q, np.eye(4), np.zeros((4, 3)),
                        np.random.default_rng(0))
    sp = o["obs_points"][o["obs_types"] == 2].astype(np.float64)
    assert len(sp) == N_SCENE
    d = np.min(np.linalg.norm(sp[:, None] - inside[None], axis=2), axis=1)
    assert d.max() < 1e-6  # every point is one of the three inside, repeated; none at the origin
    assert not np.any(np.all(sp == 0, axis=1))
    far = builder.observe(_PointScene(outside[:1] + [40.0, 0, 0], "far"), q, np.eye(4), np.zeros((4, 3)),
                          np.random.default_rng(0))
    assert np.all(far["obs_points"][far["obs_types"] == 2][:, 0] > 40)  # empty crop: nearest real points


def test_target_points_are_the_gripper_at_the_target(builder, robot_s, arm_home):
    q = _pose(0.5, 0.2, -0.7, arm_home)
    goal_q = _pose(2.0, 1.0, 0.4, np.array([0.3, 1.2, -1.0, 0.2, 0.1, -0.3]))
    T = K.tool_pose(robot_s, goal_q)
    o = builder.observe(_PointScene(np.ones((5, 3)), "x"), q, T, K.goal_points(robot_s, goal_q), np.random.default_rng(0))
    # the robot's own gripper points at goal_q must coincide with the target points
    at_goal = builder.observe(_PointScene(np.ones((5, 3)), "x"), goal_q, T, K.goal_points(robot_s, goal_q),
                              np.random.default_rng(0))
    grip = np.isin(builder.robot_points.body, [robot_s.body_index("gripperStator"), robot_s.body_index("gripperMover")])
    mine = at_goal["obs_points"][:N_ROBOT][grip]
    target = at_goal["obs_points"][N_ROBOT:N_ROBOT + N_TARGET]
    d = np.linalg.norm(mine[:, None].astype(float) - target[None].astype(float), axis=2).min(axis=1)
    assert np.median(d) < 0.01  # same surfaces, independent samples
    np.testing.assert_allclose(o["obs_goal_pos"], to_robot_frame(T[None, :3, 3], q)[0], atol=1e-6)
    Rb = np.array([[math.cos(-0.7), -math.sin(-0.7), 0], [math.sin(-0.7), math.cos(-0.7), 0], [0, 0, 1]])
    np.testing.assert_allclose(o["obs_goal_quat_wxyz"], quat_wxyz_from_matrix(Rb.T @ T[:3, :3]), atol=1e-6)
    np.testing.assert_allclose(o["obs_goal_points"], to_robot_frame(K.goal_points(robot_s, goal_q), q), atol=1e-6)


def test_robot_points_follow_the_robot(builder, robot_s, arm_home):
    """In the robot frame, body points do not depend on where the base is."""
    a = builder.observe(_PointScene(np.ones((5, 3)), "x"), _pose(0, 0, 0, arm_home), np.eye(4), np.zeros((4, 3)),
                        np.random.default_rng(0))
    b = builder.observe(_PointScene(np.ones((5, 3)), "x"), _pose(3, -1, 2.5, arm_home), np.eye(4), np.zeros((4, 3)),
                        np.random.default_rng(0))
    np.testing.assert_allclose(a["obs_points"][:N_ROBOT], b["obs_points"][:N_ROBOT], atol=1e-5)
    base = builder.robot_points.body == 0
    assert base.sum() == 128
    pb = a["obs_points"][:N_ROBOT][base]
    inside = np.zeros(len(pb), dtype=bool)  # the base body is the deck box plus the riser column
    for lo, hi in robot_s.base_boxes:
        inside |= np.all((pb >= lo - 1e-6) & (pb <= hi + 1e-6), axis=1)
    assert inside.all()


def test_same_seed_same_points(builder, proc_scene, arm_home):
    q = _pose(*proc_scene.floor.sample_free(1, np.random.default_rng(4))[0], 1.0, arm_home)
    o1 = builder.observe(proc_scene, q, np.eye(4), np.zeros((4, 3)), np.random.default_rng(7))
    o2 = ObservationBuilder(builder.robot).observe(proc_scene, q, np.eye(4), np.zeros((4, 3)), np.random.default_rng(7))
    np.testing.assert_array_equal(o1["obs_points"], o2["obs_points"])
