"""Fitted collision spheres cover every collision-mesh vertex; goal points are non-collinear."""

import numpy as np
import pytest

from planner.robot import load_robot
from planner.robot.check import goal_points_noncollinear, sphere_coverage
from planner.robot.spheres import coverage_gap, fit_body

COVER_TOL = 0.005  # the tolerance; the fit itself achieves < 1 mm


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_every_mesh_vertex_is_inside_its_bodys_spheres(robot):
    cov = sphere_coverage(robot, n_area=5000)
    assert set(cov) == set(robot.bodies)
    for body, (n_s, n_pts, gap) in cov.items():
        assert n_s >= 1 and n_pts >= 8
        assert gap <= COVER_TOL, f"{body}: a surface point lies {gap * 1000:.1f} mm outside the spheres"


def test_sphere_count_is_the_budgeted_one(robot):
    # the planner's cost scales with the count; keep it near cuRobo's ~50 on a 6-DoF arm
    assert 40 <= robot.spheres.count <= 80
    assert np.all(robot.spheres.radius > 0.01) and np.all(robot.spheres.radius < 0.2)


def test_coverage_gap_detects_an_uncovered_point():
    c, r = np.zeros((1, 3)), np.array([0.1])
    assert coverage_gap(c, r, np.array([[0.05, 0, 0]])) < 0
    assert coverage_gap(c, r, np.array([[0.15, 0, 0]])) == pytest.approx(0.05)


@pytest.mark.slow
def test_fit_body_covers_a_box_within_budget():
    import trimesh

    box = trimesh.creation.box(extents=[0.3, 0.1, 0.1])
    centers, radii = fit_body(box, 4, spacing=0.01, n_area=4000, voxel=0.005)
    assert len(radii) <= 4
    probe = trimesh.sample.sample_surface(box, 3000, seed=5)[0]
    assert coverage_gap(centers, radii, np.concatenate([box.vertices, probe])) <= COVER_TOL


def test_gripper_goal_points_are_non_collinear(robot):
    assert goal_points_noncollinear(robot)
    assert len(robot.goal_points_local) >= 3
