"""Each raw reward component (Appendix A) against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from datagen.rewards import raw_rewards
from datagen.rewards_norm import NORM_CLIP, NORM_EPS, REWARD_WEIGHTS, normalized_total, reward_stats
from planner.robot import kinematics as K

EPS_C = 0.05


def phi_by_hand(delta: float) -> float:
    if delta < 0:
        return -delta + EPS_C / 2
    if delta <= EPS_C:
        return (delta - EPS_C) ** 2 / (2 * EPS_C)
    return 0.0


def straight(arm: np.ndarray, length: float = 2.0, H: int = 50, heading: float = 0.0) -> np.ndarray:
    q = np.zeros((H, 9))
    s = np.linspace(0, length, H)
    q[:, 0], q[:, 1], q[:, 2] = s * math.cos(heading), s * math.sin(heading), heading
    q[:, 3:] = arm
    return q


def test_exact_goal_hit_and_partial_goal(robot_s, arm_home, constant_esdf, wall_esdf):
    q = straight(arm_home)
    target = K.goal_points(robot_s, q[-1])
    r = raw_rewards(robot_s, constant_esdf(5.0), q, target)
    assert r.goal == 1.0 and r.d_goal_m == 0.0
    r = raw_rewards(robot_s, constant_esdf(5.0), q, target + np.array([0.0, 0.1, 0.0]))  # every sphere 10 cm off
    assert r.d_goal_m == pytest.approx(0.1) and r.goal == pytest.approx(1 - 0.1 / 0.2)
    r = raw_rewards(robot_s, constant_esdf(5.0), q, target + np.array([0.3, 0.0, 0.0]))
    assert r.goal == 0.0  # beyond d_max


def test_collision_every_sphere_inside(robot_s, arm_home, constant_esdf, wall_esdf):
    q = straight(arm_home)
    r = raw_rewards(robot_s, constant_esdf(0.0), q, K.goal_points(robot_s, q[-1]))
    want = -np.mean([phi_by_hand(0.0 - rs) for rs in robot_s.spheres.radius])  # delta = -r: linear branch
    assert r.colli == pytest.approx(want, rel=1e-12)
    assert r.colli == pytest.approx(-(robot_s.spheres.radius.mean() + EPS_C / 2), rel=1e-12)


def test_buffer_zone_pass(robot_s, arm_home, constant_esdf, wall_esdf):
    """D = r_max + 0.02 everywhere: every sphere has 0.02 <= delta, some in the buffer."""
    q = straight(arm_home)
    D = float(robot_s.spheres.radius.max()) + 0.02
    r = raw_rewards(robot_s, constant_esdf(D), q, K.goal_points(robot_s, q[-1]))
    per = [phi_by_hand(D - rs) for rs in robot_s.spheres.radius]
    assert any(0 < p < EPS_C / 2 for p in per)  # quadratic branch is exercised
    assert r.colli == pytest.approx(-np.mean(per), rel=1e-12)
    assert raw_rewards(robot_s, constant_esdf(1.0), q, K.goal_points(robot_s, q[-1])).colli == 0.0


def test_collision_against_a_wall_only_late_waypoints(robot_s, arm_home, constant_esdf, wall_esdf):
    """Driving toward a wall: early waypoints are free (0), the last ones penalized."""
    q = straight(arm_home, length=2.0)
    esdf = wall_esdf(2.3)
    r = raw_rewards(robot_s, esdf, q, K.goal_points(robot_s, q[-1]))
    c = K.sphere_centers(robot_s, q)
    per = np.array([[phi_by_hand(2.3 - c[i, s, 0] - robot_s.spheres.radius[s]) for s in range(c.shape[1])] for i in range(50)])
    assert per[:10].sum() == 0 and per[-1].sum() > 0
    assert r.colli == pytest.approx(-per.mean(), rel=1e-9)


def test_lateral_slip(robot_s, arm_home, constant_esdf, wall_esdf):
    q = straight(arm_home, length=1.0)
    q[:, 0], q[:, 1] = 0.0, np.linspace(0, 1.0, 50)  # heading 0, moving sideways
    r = raw_rewards(robot_s, constant_esdf(5.0), q, K.goal_points(robot_s, q[-1]))
    d = 1.0 / 49
    assert r.slip == pytest.approx(-(d * d) / (d * d + 1e-6), rel=1e-12)
    soft = math.log1p(math.exp(10 * (0 - 2.0))) / 10  # no turning: softplus(-20) / 10 per segment
    assert r.curvature == pytest.approx(-soft, rel=1e-9)
    assert r.lim == pytest.approx(r.slip + 0.1 * r.curvature, rel=1e-12)


def test_tight_turn(robot_s, arm_home, constant_esdf, wall_esdf):
    """A circle of radius 0.25 m (kappa 4 > kappa_max 2), heading along the path: no slip."""
    H, R = 50, 0.25
    phi = np.linspace(0, math.pi, H)
    q = np.zeros((H, 9))
    q[:, 0], q[:, 1], q[:, 2], q[:, 3:] = R * np.sin(phi), R - R * np.cos(phi), phi, arm_home
    r = raw_rewards(robot_s, constant_esdf(5.0), q, K.goal_points(robot_s, q[-1]))
    dphi = math.pi / (H - 1)
    chord = 2 * R * math.sin(dphi / 2)
    kappa = dphi / (chord + 1e-6)
    pen = math.log1p(math.exp(10 * (kappa - 2.0))) / 10
    assert kappa > 3.9
    assert r.curvature == pytest.approx(-pen, rel=1e-9)
    assert abs(r.slip) < 1e-20  # the chord of a circular arc points along the mid heading
    assert r.lim == pytest.approx(-0.1 * pen, rel=1e-9)


def test_joint_over_its_limit(robot_s, arm_home, constant_esdf, wall_esdf):
    q = straight(arm_home)
    up = robot_s.arm_upper[0]
    q[10:20, 3] = up + 0.1  # joint 1, 10 waypoints, 0.1 rad beyond the upper limit
    q[30, 5] = robot_s.arm_lower[2] - 0.2  # joint 3, one waypoint, 0.2 rad below the lower limit
    r = raw_rewards(robot_s, constant_esdf(5.0), q, K.goal_points(robot_s, q[-1]))
    assert r.joint == pytest.approx(-(10 * 0.1**2 + 0.2**2) / (50 * 6), rel=1e-9)
    assert raw_rewards(robot_s, constant_esdf(5.0), straight(arm_home), K.goal_points(robot_s, q[-1])).joint == 0.0


def test_smoothness_of_a_kink(robot_s, arm_home, constant_esdf, wall_esdf):
    """Pure translation: every sphere moves with the base, so its second difference is the base's."""
    q = straight(arm_home, length=1.0)
    assert raw_rewards(robot_s, constant_esdf(5.0), q, K.goal_points(robot_s, q[-1])).smooth == pytest.approx(0.0, abs=1e-20)
    q[25, 1] = 0.05  # one waypoint pushed 5 cm sideways: second differences 0.05, -0.1, 0.05 in y
    r = raw_rewards(robot_s, constant_esdf(5.0), q, K.goal_points(robot_s, q[-1]))
    assert r.smooth == pytest.approx(-(0.05**2 + 0.1**2 + 0.05**2) / 48, rel=1e-9)


def test_normalization_against_numpy():
    rng = np.random.default_rng(0)
    raw = rng.normal([0.8, -0.01, -0.02, -1e-4, 0.0], [0.2, 0.01, 0.05, 1e-4, 1e-3], size=(200, 5))
    raw[0, 2] = -3.0  # an outlier that the clip must bound
    mu, sigma = reward_stats(raw)
    np.testing.assert_allclose(mu, raw.mean(0))
    np.testing.assert_allclose(sigma, raw.std(0, ddof=0))
    z = np.clip((raw - raw.mean(0)) / (raw.std(0) + 1e-6), -5, 5)
    np.testing.assert_allclose(normalized_total(raw, mu, sigma), z @ np.array([2.5, 2.0, 1.5, 1.5, 2.5]))
    assert NORM_CLIP == 5.0 and NORM_EPS == 1e-6 and REWARD_WEIGHTS.tolist() == [2.5, 2.0, 1.5, 1.5, 2.5]
