"""Small frame helpers every layer uses: SE(2) base frames, wxyz quaternions, unicycle arcs.

Conventions (docs/ARCHITECTURE.md): world z up; the base (robot) frame at ``q = [x, y,
theta, ...]`` has its origin on the floor at (x, y, 0), x forward, yawed by theta;
quaternions are (w, x, y, z) with w >= 0. Everything is numpy, batched over leading axes.
"""

from __future__ import annotations

import numpy as np


def yaw_matrix(theta: float) -> np.ndarray:
    """Rotation about z by ``theta`` [3, 3]."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def base_transform(q: np.ndarray) -> np.ndarray:
    """The base frame at ``q`` (x, y, theta first) in the world: [4, 4]."""
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(float(q[2]))
    T[:2, 3] = q[0], q[1]
    return T


def to_robot_frame(p_world: np.ndarray, q: np.ndarray) -> np.ndarray:
    """World points [P, 3] -> the base frame at ``q`` (origin (x, y, 0), yaw theta)."""
    q = np.asarray(q, dtype=np.float64)
    d = np.asarray(p_world, dtype=np.float64) - np.array([q[0], q[1], 0.0])
    return d @ yaw_matrix(q[2])  # = (R^T d^T)^T


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] -> unit quaternions [..., 4] (w, x, y, z), w >= 0.
    Shepperd's method: each matrix uses the branch of its largest of w, x, y, z (stable at
    180 degrees)."""
    R = np.asarray(R, np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    a, b = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0]
    c = R[..., 1, 0] - R[..., 0, 1]
    d, e = R[..., 1, 0] + R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0]
    f = R[..., 2, 1] + R[..., 1, 2]
    cands = np.stack([
        np.stack([1 + m00 + m11 + m22, a, b, c], -1),   # w largest
        np.stack([a, 1 + m00 - m11 - m22, d, e], -1),   # x largest
        np.stack([b, d, 1 - m00 + m11 - m22, f], -1),   # y largest
        np.stack([c, e, f, 1 - m00 - m11 + m22], -1),   # z largest
    ], -2)  # fmt: skip
    k = np.argmax(np.stack([m00 + m11 + m22, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cands, np.asarray(k)[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Quaternions [..., 4] (w, x, y, z; normalized here) -> rotation matrices [..., 3, 3]."""
    q = np.asarray(q, np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)  # fmt: skip


def _half_sinc(half: np.ndarray) -> np.ndarray:
    """sin(h) / h, by its series below 1e-6 (a straight segment)."""
    return np.where(np.abs(half) < 1e-6, 1 - half**2 / 6, np.sin(half) / np.where(half == 0, 1, half))


def arc_controls(knots: np.ndarray) -> np.ndarray:
    """Per-segment (signed arc length, heading change) [K-1, 2] reproducing base knots
    ``[K, 3]`` as unicycle arcs (exact where the knots lie on arcs; a least-distortion fit
    otherwise): ``s = forward / sinc(dtheta / 2)``, the sign of the drive direction."""
    d = np.diff(knots[:, :2], axis=0)
    dth = np.diff(knots[:, 2])
    chord = np.linalg.norm(d, axis=1)
    heading = knots[:-1, 2] + dth / 2
    forward = d[:, 0] * np.cos(heading) + d[:, 1] * np.sin(heading)
    s = np.sign(forward) * chord / np.maximum(_half_sinc(dth / 2), 1e-3)
    return np.stack([s, dth], axis=1)


def arc_poses(base0: np.ndarray, s: np.ndarray, dth: np.ndarray) -> np.ndarray:
    """Poses ``[..., 3]`` reached from ``base0`` ``[..., 3]`` along unicycle arcs of signed
    length ``s`` and heading change ``dth`` (``[...]``): the inverse of ``arc_controls``."""
    half = np.asarray(dth, dtype=float) / 2
    chord = s * _half_sinc(half)
    out = np.empty(np.broadcast(base0[..., 0], half).shape + (3,))
    out[..., 0] = base0[..., 0] + chord * np.cos(base0[..., 2] + half)
    out[..., 1] = base0[..., 1] + chord * np.sin(base0[..., 2] + half)
    out[..., 2] = base0[..., 2] + dth
    return out
