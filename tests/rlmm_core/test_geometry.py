"""The ground floor's frame helpers: quaternions round-trip (180-degree turns too), the base
frame and its inverse agree, unicycle arcs invert their controls."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from rlmm_core.geometry import (arc_controls, arc_poses, base_transform, matrix_from_quat_wxyz, quat_wxyz_from_matrix,
                                to_robot_frame)


def test_quaternions_round_trip_and_match_scipy():
    R = Rotation.random(200, random_state=0).as_matrix()
    R = np.concatenate([R, Rotation.from_rotvec(np.pi * np.eye(3)).as_matrix()])  # the 180-degree branches
    q = quat_wxyz_from_matrix(R)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(matrix_from_quat_wxyz(q), R, atol=1e-12)
    ref = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    ref = np.where(ref[:, :1] < 0, -ref, ref)
    np.testing.assert_allclose(np.abs((q * ref).sum(-1)), 1.0, atol=1e-12)
    assert quat_wxyz_from_matrix(R[0]).shape == (4,)


def test_base_frame_and_robot_frame_are_inverse():
    q = np.array([1.0, -2.0, 0.7])
    p = np.random.default_rng(0).normal(size=(5, 3))
    T = base_transform(q)
    world = to_robot_frame(p, q) @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(world, p, atol=1e-12)


def test_arc_poses_invert_arc_controls():
    s = np.array([0.3, -0.2, 0.5, 0.0])
    dth = np.array([0.2, -0.1, 0.0, 0.3])
    knots = [np.array([0.5, 1.0, 0.3])]
    for si, di in zip(s, dth):
        knots.append(arc_poses(knots[-1], si, di))
    u = arc_controls(np.stack(knots))
    np.testing.assert_allclose(u, np.stack([s, dth], 1), atol=1e-9)
