"""The tracking controller: timing under the limits, tracking accuracy, and no command past a limit.

Tolerances (docs/DECISIONS.md): on drivable chunks the executed base stays within 1 cm of the
timed reference and every joint within 0.01 rad; it settles within 5 mm / 0.01 rad of the
last waypoint. Every executed step keeps speed, acceleration, curvature and joint limits.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.control import ChunkTracker, ControlLimits, time_parameterize
from planner.control.timing import ACCEL_SHARE, SPEED_SHARE

H = 50
TOL = 1e-7


@pytest.fixture(scope="module")
def tracker(robot):
    return ChunkTracker(robot)


def _straight(length=3.0):
    q = np.zeros((H, 9))
    q[:, 0] = np.linspace(0, length, H)
    q[:, 3:] = np.linspace(0, 1, H)[:, None] * np.array([0.6, 0.8, -0.8, 0.4, 0.3, 0.5])
    return q


def _arc(kappa, length=2.5):
    s = np.linspace(0, length, H)
    q = np.zeros((H, 9))
    q[:, 0], q[:, 1], q[:, 2] = np.sin(kappa * s) / kappa, (1 - np.cos(kappa * s)) / kappa, kappa * s
    return q


def _s_curve(kappa_peak, length=4.0):
    s = np.linspace(0, length, 4001)
    th = np.concatenate([[0], np.cumsum(kappa_peak * np.sin(2 * np.pi * s[1:] / length) * np.diff(s))])
    x = np.concatenate([[0], np.cumsum(np.cos(th[1:]) * np.diff(s))])
    y = np.concatenate([[0], np.cumsum(np.sin(th[1:]) * np.diff(s))])
    i = np.linspace(0, 4000, H).astype(int)
    q = np.zeros((H, 9))
    q[:, 0], q[:, 1], q[:, 2], q[:, 4] = x[i], y[i], th[i], np.linspace(0, 1.0, H)
    return q


def assert_within_limits(ex, lim: ControlLimits, dt: float):
    v, om, qd = ex.rates[:, 0], ex.rates[:, 1], ex.rates[:, 2:]
    assert np.all(np.abs(v) <= lim.v_max + TOL) and np.all(np.abs(om) <= lim.omega_max + TOL)
    assert np.all(np.abs(om) <= lim.kappa_max * np.abs(v) + TOL), "curvature above kappa_max"
    assert np.all(np.abs(qd) <= lim.qd_max + TOL)
    assert np.all(ex.q[:, 3:] >= lim.q_lower - TOL) and np.all(ex.q[:, 3:] <= lim.q_upper + TOL)
    assert np.all(np.abs(ex.inputs) <= lim.accel_max + TOL)
    # the inputs are what moved the rates (accelerations held over one period)
    np.testing.assert_allclose(np.diff(ex.rates, axis=0), ex.inputs * dt, atol=1e-9)
    assert np.all(v[:-1] * v[1:] >= -TOL), "the base reversed inside one control period"


@pytest.mark.parametrize("name, chunk", [("straight", _straight()), ("arc at kappa_max", _arc(2.0)),
                                         ("s-curve", _s_curve(1.8))])
def test_tracks_drivable_chunks(tracker, name, chunk):
    ex = tracker.execute(chunk)
    err = ex.tracking_errors()
    assert err["track_pos_max_m"] < 0.01, (name, err)
    assert err["track_joint_max_rad"] < 0.01, (name, err)
    assert ex.settled, name
    assert np.linalg.norm(ex.q[-1, :2] - chunk[-1, :2]) < 5e-3 and abs(ex.q[-1, 2] - chunk[-1, 2]) < 0.01
    np.testing.assert_allclose(ex.q[-1, 3:], chunk[-1, 3:], atol=0.01)
    np.testing.assert_allclose(ex.q[0], chunk[0], atol=1e-12)  # starts at the chunk's first waypoint
    assert_within_limits(ex, tracker.limits, tracker.mpc.dt)
    assert ex.cpu_s < 2.0  # the benchmark measures it; this only catches a pathological slowdown


def test_never_commands_past_a_limit_on_chunks_no_robot_could_follow(tracker, robot):
    """Jumps between waypoints, a turn on the spot, a sideways slide and joints past their
    limits: the reference is infeasible, the executed motion still keeps every limit."""
    rng = np.random.default_rng(3)
    q = _straight(2.0)
    q[:, :2] += rng.normal(0, 0.12, (H, 2))  # jittery waypoints
    q[20:25, 2] += np.linspace(0, 2.5, 5)  # a turn on the spot
    q[30:, 1] += 0.5  # a sideways jump
    q[35:, 4] = robot.arm_upper[1] + 0.6  # beyond the joint limit
    ex = tracker.execute(q)
    assert_within_limits(ex, tracker.limits, tracker.mpc.dt)


def test_time_parameterization_respects_its_share_of_the_limits(robot):
    lim = ControlLimits.from_robot(robot)
    chunk = _s_curve(1.8)
    timed = time_parameterize(chunk, lim)
    t = np.linspace(0, timed.duration, 4000)
    _, rates = timed.sample(t)
    assert np.all(np.abs(rates) <= SPEED_SHARE * lim.rate_max + 1e-9)
    acc = np.diff(rates, axis=0) / np.diff(t)[:, None]
    # inside segments the path acceleration is bounded; at knots the MPC absorbs corners
    assert np.quantile(np.abs(acc) / (ACCEL_SHARE * lim.accel_max), 0.95) <= 1.0 + 1e-6
    # no faster than driving the base path at the speed share with its acceleration ramps
    length = np.abs(timed.s).sum()
    v, a = SPEED_SHARE * lim.v_max, ACCEL_SHARE * lim.a_max
    assert timed.duration >= length / v + v / a - 1e-6
    assert abs(rates[0]).max() < 1e-9 and abs(rates[-1]).max() < 1e-9  # from rest, to rest


def test_two_waypoint_chunk_and_a_chunk_that_does_not_move(tracker):
    q = np.zeros((2, 9))
    q[1, 0] = 0.5
    ex = tracker.execute(q)
    assert ex.settled and abs(ex.q[-1, 0] - 0.5) < 5e-3
    still = np.zeros((H, 9))
    ex = tracker.execute(still)
    assert ex.settled and len(ex.t) <= 3 and np.abs(ex.q).max() < 1e-9


def test_missing_limits_in_the_robot_file_is_a_clear_error(robot):
    import copy

    from planner.robot.model import RobotError

    bad = copy.copy(robot)
    bad.spec = {**robot.spec, "base": {k: v for k, v in robot.spec["base"].items() if k != "max_linear_acceleration_m_s2"}}
    with pytest.raises(RobotError, match="max_linear_acceleration_m_s2"):
        ControlLimits.from_robot(bad)
