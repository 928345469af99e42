"""Arc-length resampling (Appendix C): uniform base arc length, exact endpoints, the arm
synchronous with the base, unwrapped headings, and the whole-body fallback."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.chunks import W_ARM_M_PER_RAD, W_HEADING_M_PER_RAD, arclength_profile, resample, unwrap_headings


def _arc_trajectory(m: int = 400) -> np.ndarray:
    """A base that drives a quarter circle of radius 2 m at non-uniform speed, with the
    first arm joint a known function of the travelled arc length."""
    t = np.linspace(0, 1, m) ** 2  # slow start: dense samples are not uniform in arc length
    phi = t * np.pi / 2
    q = np.zeros((m, 9))
    q[:, 0], q[:, 1], q[:, 2] = 2 * np.sin(phi), 2 - 2 * np.cos(phi), phi
    q[:, 3] = 0.5 * (2 * phi)  # = 0.5 * arc length s
    q[:, 4] = 0.3 + 0.1 * np.sin(phi)
    return q


def test_uniform_arclength_and_exact_endpoints():
    q = _arc_trajectory()
    c = resample(q, 50)
    assert c.mode == "base_arclength" and c.q.shape == (50, 9)
    steps = arclength_profile(c.q)
    assert np.ptp(steps) / steps.mean() < 1e-3  # uniform along the base path
    np.testing.assert_array_equal(c.q[0], q[0])
    np.testing.assert_array_equal(c.q[-1], q[-1])
    assert c.base_path_m == pytest.approx(np.pi, rel=1e-4)


def test_arm_is_synchronous_with_the_base():
    q = _arc_trajectory()
    c = resample(q, 50)
    s = np.concatenate([[0], np.cumsum(arclength_profile(c.q))])
    np.testing.assert_allclose(c.q[:, 3], 0.5 * s, atol=1e-4)  # joint 1 = 0.5 * arc length, at every waypoint
    phi = c.q[:, 2]  # heading tells where on the circle: the arm must match that same place
    np.testing.assert_allclose(c.q[:, 4], 0.3 + 0.1 * np.sin(phi), atol=1e-5)


def test_start_q_is_exact_first_waypoint_and_mismatch_is_an_error():
    q = _arc_trajectory()
    start = q[0] + 1e-8
    c = resample(q, 50, start_q=start)
    np.testing.assert_array_equal(c.q[0], start)
    with pytest.raises(ValueError, match="away from start_q"):
        resample(q, 50, start_q=q[0] + 0.01)


def test_headings_unwrapped_consistently():
    m = 200
    q = np.zeros((m, 9))
    q[:, 0] = np.linspace(0, 2, m)
    theta = np.linspace(3.0, 3.5, m)  # crosses pi
    q[:, 2] = (theta + np.pi) % (2 * np.pi) - np.pi  # stored wrapped: jumps from ~pi to ~-pi
    u = unwrap_headings(q)
    np.testing.assert_allclose(u[:, 2], theta, atol=1e-12)
    c = resample(q, 50)
    assert np.abs(np.diff(c.q[:, 2])).max() < 0.02
    assert c.q[0, 2] == q[0, 2]


def test_whole_body_fallback_when_base_barely_moves():
    m = 100
    q = np.zeros((m, 9))
    q[:, 2] = np.linspace(0, 0.5, m)  # turn on the spot
    q[:, 3] = np.linspace(0, 1.0, m) ** 2  # arm moves non-uniformly
    c = resample(q, 50)
    assert c.mode == "whole_body"
    np.testing.assert_array_equal(c.q[-1], q[-1])
    dsig = W_HEADING_M_PER_RAD * np.abs(np.diff(c.q[:, 2])) + W_ARM_M_PER_RAD * np.abs(np.diff(c.q[:, 3:], axis=0)).sum(1)
    assert np.ptp(dsig) / dsig.mean() < 0.05  # uniform in the whole-body parameter


def test_standstill_trajectory_repeats_the_start():
    q = np.tile(np.arange(9.0), (10, 1))
    c = resample(q, 50)
    assert (c.q == q[0]).all()


def test_turn_on_the_spot_between_drives_keeps_the_turn():
    a = np.zeros((50, 9)); a[:, 0] = np.linspace(0, 1, 50)
    b = np.zeros((30, 9)); b[:, 0] = 1; b[:, 2] = np.linspace(0, 1.0, 30)
    c_ = np.zeros((50, 9)); c_[:, 0] = 1; c_[:, 1] = np.linspace(0, 1, 50); c_[:, 2] = 1.0
    ch = resample(np.vstack([a, b[1:], c_[1:]]), 50)
    assert ch.mode == "base_arclength"
    steps = np.sort(arclength_profile(ch.q))
    assert np.ptp(steps[1:]) < 1e-9  # uniform except the one chord that cuts the corner
    assert ch.q[-1, 2] == 1.0 and np.abs(np.diff(ch.q[:, 2])).max() > 0.5  # the turn sits between two waypoints


def test_bad_input():
    with pytest.raises(ValueError):
        resample(np.zeros((5, 8)))
    q = np.zeros((5, 9)); q[2, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        resample(q)


def test_a_cusp_gets_a_waypoint_and_no_segment_spans_it():
    """Forward 1.3 m along x, then in reverse 0.6 m on an arc of curvature 1/m: the
    reversal vertex is a waypoint of the chunk, and no chunk segment slips sideways (a
    chord across the cusp would)."""
    m, ds = 400, 0.6 / 400
    fwd = np.column_stack([np.linspace(0.0, 1.3, m), np.zeros(m), np.zeros(m)])
    back = [fwd[-1].copy()]
    for _ in range(m):  # a unicycle in reverse: heading turns 1 rad per metre driven
        x, y, th = back[-1]
        back.append(np.array([x - ds * np.cos(th), y - ds * np.sin(th), th + ds]))
    q = np.zeros((2 * m, 9))
    q[:, :3] = np.vstack([fwd, np.array(back[1:])])
    c = resample(q, 50)
    assert c.mode == "base_arclength"
    assert np.any(np.all(np.abs(c.q[:, :3] - [1.3, 0.0, 0.0]) < 1e-12, axis=1))  # the cusp itself
    d = np.diff(c.q[:, :2], axis=0)
    v = d[:, 0] * np.cos(c.q[:-1, 2]) + d[:, 1] * np.sin(c.q[:-1, 2])
    lateral = -d[:, 0] * np.sin(c.q[:-1, 2]) + d[:, 1] * np.cos(c.q[:-1, 2])
    assert np.all(np.abs(lateral) <= 0.05 * np.abs(v))
    steps = arclength_profile(c.q)
    assert steps.max() <= 1.5 * (1.9 / 49) and steps.min() >= 0.5 * (1.9 / 49)  # at most half a spacing moved
