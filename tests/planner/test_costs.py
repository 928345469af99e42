"""The shared cost terms against hand-computed values, and numpy == CasADi."""

import math

import casadi as ca
import numpy as np
import pytest

from planner import costs as C


def test_collision_penalty_pieces_and_continuity():
    eps = C.EPS_C
    d = np.array([-0.1, 0.0, 0.025, 0.05, 0.2])
    expected = [0.1 + eps / 2, eps / 2, (0.025 - eps) ** 2 / (2 * eps), 0.0, 0.0]
    np.testing.assert_allclose(C.collision_penalty(d), expected, atol=1e-15)
    # C^1 at delta = 0: slope -1 on both sides
    h = 1e-7
    left = (C.collision_penalty(np.array(-h)) - C.collision_penalty(np.array(0.0))) / -h
    right = (C.collision_penalty(np.array(h)) - C.collision_penalty(np.array(0.0))) / h
    assert left == pytest.approx(-1.0, abs=1e-5) and right == pytest.approx(-1.0, abs=1e-5)


def test_goal_distance_and_reward():
    p = np.zeros((4, 3))
    ps = p.copy()
    ps[0, 0] = 0.2
    # RMS over 4 points with one off by 0.2 m
    assert C.goal_distance(p, ps) == pytest.approx(math.sqrt(0.04 / 4))
    assert C.goal_reward(np.array(0.0)) == 1.0
    assert C.goal_reward(np.array(0.1)) == pytest.approx(0.5)
    assert C.goal_reward(np.array(0.5)) == 0.0


def test_slip_and_curvature_hand_cases():
    # straight forward motion along the heading: no slip, zero curvature
    x, y, th = np.array([0.0, 1.0]), np.array([0.0, 0.0]), np.array([0.0, 0.0])
    dx, dy, mid, dth = C.base_deltas(x, y, th)
    assert C.slip_terms(dx, dy, mid)[0] == pytest.approx(0.0, abs=1e-12)
    # pure sideways motion: slip ratio ~1
    dx, dy, mid, dth = C.base_deltas(np.array([0.0, 0.0]), np.array([0.0, 1.0]), np.array([0.0, 0.0]))
    assert C.slip_terms(dx, dy, mid)[0] == pytest.approx(1.0, rel=1e-5)
    # a 0.5 rad turn over 0.1 m: kappa = 5 > kappa_max = 2
    dx, dy, mid, dth = C.base_deltas(np.array([0.0, 0.1]), np.array([0.0, 0.0]), np.array([0.0, 0.5]))
    k = C.curvature(dx, dy, dth)[0]
    assert k == pytest.approx(0.5 / (0.1 + 1e-6))
    assert C.curvature_penalty(np.array(k), 2.0) == pytest.approx(np.logaddexp(0, 10 * (k - 2)) / 10)
    # heading wrap: 3.1 -> -3.1 is a 0.083 rad turn, not 6.2
    _, _, _, dth = C.base_deltas(np.zeros(2), np.zeros(2), np.array([3.1, -3.1]))
    assert abs(dth[0]) == pytest.approx(2 * math.pi - 6.2, abs=1e-9)


def test_joint_violation():
    lo, hi = np.array([-1.0]), np.array([1.0])
    np.testing.assert_allclose(C.joint_violation(np.array([-1.5, 0.0, 1.2]), lo, hi), [0.25, 0.0, 0.04 + 0.0], atol=1e-12)


def test_numpy_and_casadi_terms_agree():
    rng = np.random.default_rng(0)
    d = rng.uniform(-0.2, 0.2, 50)
    s = ca.SX.sym("d", 50)
    f = ca.Function("f", [s], [C.collision_penalty(s)])
    np.testing.assert_allclose(np.asarray(f(d)).ravel(), C.collision_penalty(d), atol=1e-15)
    x, y, th = rng.normal(size=(3, 12))
    X = ca.SX.sym("x", 1, 12), ca.SX.sym("y", 1, 12), ca.SX.sym("t", 1, 12)
    dx, dy, mid, dth = C.base_deltas(*X)
    g = ca.Function("g", list(X), [C.slip_terms(dx, dy, mid), C.curvature_penalty(C.curvature(dx, dy, dth), 2.0)])
    out = g(x[None], y[None], th[None])
    ndx, ndy, nmid, ndth = C.base_deltas(x, y, th)
    np.testing.assert_allclose(np.asarray(out[0]).ravel(), C.slip_terms(ndx, ndy, nmid), atol=1e-12)
    np.testing.assert_allclose(np.asarray(out[1]).ravel(), C.curvature_penalty(C.curvature(ndx, ndy, ndth), 2.0), atol=1e-12)


def test_sphere_second_difference_sum_matches_array_form():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(7, 5, 3))
    assert C.sphere_second_difference_sum(list(P)) == pytest.approx(C.sphere_second_differences(P).sum())


def test_curvature_changes_are_the_jumps_of_signed_curvature_and_vanish_on_a_standing_base():
    """The back end's curvature-change cost (planner.backend.nlp.curvature_changes): an
    S-bend at a knot (+1 then -1 per m) is a jump of 2; a reversing segment turning the
    same way is the opposite curvature (a car backing out of a left turn steers right);
    a standing base (arc 0) counts as curvature 0, not a division by zero. numpy == CasADi."""
    from planner.backend.nlp import SYNC_ARC_M, curvature_changes

    arc = np.array([1.0, 1.0, 1.0, -1.0, 0.0, 0.0])
    dth = np.array([1.0, -1.0, -1.0, -1.0, 0.4, 0.0])
    f = 1.0 / (1.0 + SYNC_ARC_M**2)  # dtheta s / (s^2 + s0^2) at |s| = 1
    np.testing.assert_allclose(curvature_changes(arc, dth), [-2 * f, 0.0, 2 * f, -f, 0.0], atol=1e-12)
    a, t = ca.SX.sym("a", 1, 6), ca.SX.sym("t", 1, 6)
    fn = ca.Function("dk", [a, t], [curvature_changes(a, t)])
    np.testing.assert_allclose(np.asarray(fn(arc[None], dth[None])).ravel(), curvature_changes(arc, dth), atol=1e-12)


def test_goal_rotation_rms_is_the_least_over_rotation_axes(robot):
    """``goal_rotation_rms_m`` (the back end's goal-rotation row) against a brute-force search:
    scipy rotations about 4,000 random axes, centroids aligned, the least RMS displacement."""
    import math

    from scipy.spatial.transform import Rotation

    from planner.backend.nlp import goal_rotation_rms_m

    g = np.asarray(robot.goal_points_local, dtype=np.float64)
    axes = np.random.default_rng(0).normal(size=(4000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    for deg in (5.0, 15.0, 20.0, 40.0):
        R = Rotation.from_rotvec(math.radians(deg) * axes).as_matrix()
        c = g - g.mean(axis=0)
        rms = np.sqrt(((np.einsum("aij,pj->api", R, c) - c) ** 2).sum(-1).mean(-1))
        assert goal_rotation_rms_m(g, math.radians(deg)) == pytest.approx(rms.min(), rel=2e-3), deg
        assert rms.min() >= goal_rotation_rms_m(g, math.radians(deg)) * (1 - 1e-9)  # a least: no axis beats it
    from planner.errors import PlannerUserError

    with pytest.raises(PlannerUserError, match="lie on one line"):
        goal_rotation_rms_m(np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]]), 0.3)


def test_approach_terms_vanish_exactly_on_the_pre_grasp_line(robot):
    """``approach_turn`` and ``approach_offset`` (the back end's approach terms) on goal points
    placed by scipy rotations: both zero for any pose moved back along the tool's x axis; a
    move ahead or across is the offset's square, a translation is no turn, and a turn is the
    points' spread about their mean offset."""
    from scipy.spatial.transform import Rotation

    from planner.backend.nlp import approach_axis_weights, approach_offset, approach_turn
    from planner.errors import PlannerUserError

    local = np.asarray(robot.goal_points_local, dtype=np.float64)
    c = approach_axis_weights(local)
    rng = np.random.default_rng(3)

    def turn(pts, goal):
        return float(approach_turn(ca.DM(pts.T), ca.DM(goal.T)))

    def offset(pts, goal):
        return float(approach_offset(ca.DM(pts.T), ca.DM(goal.T), c))

    for R in Rotation.random(20, random_state=4):
        M, t = R.as_matrix(), rng.uniform(-2, 2, 3)
        goal = local @ M.T + t
        a, side = M[:, 0], M[:, 1]
        assert np.allclose(goal.T @ c, a)  # the tool's x axis, from the points alone
        for back in (0.0, 0.05, 0.3):
            assert turn(goal - back * a, goal) < 1e-20 and offset(goal - back * a, goal) < 1e-20
        assert offset(goal + 0.04 * a, goal) == pytest.approx(0.04**2)
        assert offset(goal - 0.1 * a + 0.03 * side, goal) == pytest.approx(0.03**2)
        assert turn(goal + rng.normal(size=3), goal) < 1e-20
        turned = local @ (M @ Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix()).T + t
        D = turned - goal
        m = D.mean(0)
        assert turn(turned, goal) == pytest.approx(((D - m) ** 2).sum(1).mean())
        assert offset(turned, goal) == pytest.approx(float(np.sum((m - (m @ a) * a) ** 2) + max(m @ a, 0.0) ** 2))
    with pytest.raises(PlannerUserError, match="tool's x axis"):
        approach_axis_weights(np.array([[0.0, 0, 0], [0.0, 0.1, 0], [0.0, 0, 0.1]]))
