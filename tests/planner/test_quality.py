"""The one definition of success and metrics, on hand-built trajectories in a real scene."""

import math

import numpy as np
import pytest

from planner.quality import Checker, evaluate_trajectory, path_collides, path_lengths, sideways_m
from planner.robot import kinematics as K

TRAVEL_ARM = [0.0, 0.6, -0.9, 0.3, 0.0, 0.0]


@pytest.fixture(scope="module")
def setup(robot, proc_scene):
    return robot, proc_scene, Checker(robot, proc_scene.collision_world())


def _free_start(robot, scene, checker, heading=0.0):
    """A free base pose with 1.5 m of free floor ahead (found on the scene's floor)."""
    rng = np.random.default_rng(0)
    for xy in scene.floor.sample_free(400, rng, band="body"):
        line = np.array([[*xy, heading, *TRAVEL_ARM], [xy[0] + 1.5 * math.cos(heading), xy[1] + 1.5 * math.sin(heading), heading, *TRAVEL_ARM]])
        if checker.world.check_motion(checker.rcm, line, compute_distance=False).collision_free:
            return line
    pytest.skip("no free straight corridor in this scene")


def _target_at_end(robot, q_end):
    T = K.tool_pose(robot, q_end)
    return K.goal_points_for_pose(robot, T), T


def test_straight_free_drive_reaching_its_own_end_pose_succeeds(setup):
    robot, scene, checker = setup
    line = _free_start(robot, scene, checker)
    q = np.linspace(line[0], line[1], 20)
    gp, T = _target_at_end(robot, q[-1])
    m = evaluate_trajectory(robot, scene.collision_world(), q, gp, T, checker)
    assert m.success and m.defects in ([], ["clearance"])
    assert m.ee_pos_error_m < 1e-9 and m.ee_rot_error_rad < 1e-6
    assert m.base_path_length_m == pytest.approx(1.5, abs=1e-9)
    assert m.arm_path_length_rad == pytest.approx(0.0, abs=1e-12)
    assert m.max_slip < 1e-9 and m.max_curvature_per_m < 1e-6


def test_missing_the_target_is_a_goal_defect(setup):
    robot, scene, checker = setup
    line = _free_start(robot, scene, checker)
    q = np.linspace(line[0], line[1], 20)
    gp, T = _target_at_end(robot, q[-1])
    T2 = T.copy()
    T2[:3, 3] += [0.0, 0.0, 0.05]  # 5 cm > 4 cm
    m = evaluate_trajectory(robot, scene.collision_world(), q, gp, T2, checker)
    assert not m.success and "goal" in m.defects and m.ee_pos_error_m == pytest.approx(0.05, abs=1e-9)


def test_driving_into_an_obstacle_is_a_collision(setup):
    robot, scene, checker = setup
    # drive from free floor straight through the scene's first piece (a wall or furniture)
    v, _ = next(iter(scene.pieces))
    centre = v.mean(axis=0)
    start = _free_start(robot, scene, checker)[0]
    end = start.copy()
    end[:2] = centre[:2]
    q = np.linspace(start, end, 30)
    gp, T = _target_at_end(robot, q[-1])
    m = evaluate_trajectory(robot, scene.collision_world(), q, gp, T, checker)
    assert m.in_collision and "collision" in m.defects and not m.success and m.min_clearance_m == 0.0
    # the planned-path check agrees, and passes the free drive
    assert path_collides(checker, q)
    free = _free_start(robot, scene, checker)
    assert not path_collides(checker, np.linspace(free[0], free[1], 20))


def test_sideways_slide_in_place_turn_and_joint_limit_are_dynamic_violations(setup):
    robot, scene, checker = setup
    line = _free_start(robot, scene, checker)
    q = np.linspace(line[0], line[1], 20)
    slide = q.copy()
    slide[:, 2] = q[0, 2] + math.pi / 2  # heading across the direction of travel
    gp, T = _target_at_end(robot, slide[-1])
    m = evaluate_trajectory(robot, scene.collision_world(), slide, gp, T, checker)
    ds2 = (1.5 / 19) ** 2  # eq. slip_reward: lateral^2 / (ds^2 + eps), all of ds lateral here
    assert "slip" in m.defects and m.max_slip == pytest.approx(ds2 / (ds2 + 1e-6), rel=1e-9) and not m.success
    turn = np.repeat(q[:1], 10, axis=0)
    turn[:, 2] += np.linspace(0, 1.0, 10)
    gp, T = _target_at_end(robot, turn[-1])
    m = evaluate_trajectory(robot, scene.collision_world(), turn, gp, T, checker)
    assert "curvature" in m.defects and math.isinf(m.max_curvature_per_m)
    over = q.copy()
    over[5:8, 4] = robot.arm_upper[1] + 0.1
    gp, T = _target_at_end(robot, over[-1])
    m = evaluate_trajectory(robot, scene.collision_world(), over, gp, T, checker)
    assert m.joint_limit_violated and "joint_limit" in m.defects and not m.success
    assert m.joint_limit_violation_rad == pytest.approx(0.1, abs=1e-9)  # the excursion, in rad


def test_path_length_metrics_match_the_formulas():
    q = np.zeros((3, 9))
    q[1, :2] = [3.0, 4.0]
    q[2, :2] = [3.0, 5.0]
    q[1, 3], q[2, 3] = 0.5, -0.5
    q[2, 8] = 0.25
    lb, la = path_lengths(q)
    assert lb == pytest.approx(6.0) and la == pytest.approx(0.5 + 1.0 + 0.25)


def _drive(points, heading, arm=TRAVEL_ARM):
    q = np.zeros((len(points), 9))
    q[:, :2], q[:, 2], q[:, 3:] = points, heading, arm
    return q


def test_a_reversal_is_non_smooth(robot):
    from planner.quality import KINK_RATIO, smoothness

    x = np.concatenate([np.linspace(0, 2.0, 11), np.linspace(1.8, 1.0, 5)])  # 0.2 m steps, then back
    _, kink = smoothness(robot, _drive(np.column_stack([x, np.zeros_like(x)]), 0.0))
    assert kink == pytest.approx(2.0, abs=0.05) and kink >= KINK_RATIO


def test_a_kappa_max_turn_with_long_steps_is_smooth_but_an_arm_jump_is_not(robot):
    """0.25 m steps on a 0.5 m radius: every sphere's second difference reaches 10-30 cm
    (the bare 10 cm rule called this non-smooth) while its velocity turns by only
    kappa * step = 0.5 rad per step."""
    from planner import costs as C
    from planner.quality import KINK_RATIO, NON_SMOOTH_MIN_M, smoothness

    r, step = 1.0 / robot.kappa_max, 0.25
    phi = np.arange(13) * step / r
    turn = _drive(np.column_stack([r * np.sin(phi), r * (1 - np.cos(phi))]), phi)
    dd = np.sqrt(C.sphere_second_differences(K.sphere_centers(robot, turn)))
    assert dd.max() >= NON_SMOOTH_MIN_M
    _, kink = smoothness(robot, turn)
    assert kink < KINK_RATIO
    straight = _drive(np.column_stack([np.arange(13) * 0.2, np.zeros(13)]), 0.0)
    assert smoothness(robot, straight)[1] == 0.0
    straight[6:, 3] += 1.0  # the arm's base joint swings 1 rad within one step
    assert smoothness(robot, straight)[1] >= KINK_RATIO


def test_sideways_motion_is_zero_along_the_heading_and_the_slide_across_it():
    s = np.linspace(0, 2, 21)
    q = np.zeros((21, 9))
    q[:, 0] = s  # driving forward along x, heading 0
    assert sideways_m(q) == pytest.approx(0.0, abs=1e-12)
    q[:, 2] = math.pi  # reversing along the same line: still no sideways motion
    assert sideways_m(q) == pytest.approx(0.0, abs=1e-12)
    q[:, 2] = math.pi / 2  # the same displacements across the heading: all of it is sideways
    assert sideways_m(q) == pytest.approx(2.0, rel=1e-9)
    # an arc of the unicycle (heading along the tangent at mid-segment) has none
    phi = np.linspace(0, 1.0, 30)
    arc = np.zeros((30, 9))
    arc[:, 0], arc[:, 1], arc[:, 2] = np.sin(phi), 1 - np.cos(phi), phi
    assert sideways_m(arc) < 1e-12
