"""fcl world: agreement with the ESDF sign, whole-robot queries, dense motion checks."""

from __future__ import annotations

import numpy as np
import pytest

from planner.robot import kinematics as K
from planner.world.collision import CollisionWorld


def _open_pose(scene, band="body"):
    """A base pose on the free floor with the most clearance (arm at zero)."""
    f = scene.floor
    clear = np.where(f.largest_component(), f.clearance(band), 0)
    ij = np.unravel_index(np.argmax(clear), clear.shape)
    xy = f.cell_to_world(np.array(ij))
    return np.array([xy[0], xy[1], 0.3, 0, 0.4, -0.6, 0, 0, 0]), float(clear[ij])


def test_fcl_agrees_with_esdf_sign_for_spheres(proc_scene):
    world = proc_scene.collision_world()
    rng = np.random.default_rng(0)
    lo, hi = proc_scene.bounds
    pts = rng.uniform(lo, [hi[0], hi[1], 1.9], size=(4000, 3))
    d = proc_scene.esdf.query(pts)
    r = 0.03
    well_out = d > r + 0.08  # ESDF error is below one voxel (5 cm)
    well_in = d < -0.08
    assert well_out.sum() > 500 and well_in.sum() > 20
    assert not world.spheres_in_collision(pts[well_out], r).any()
    assert world.spheres_in_collision(pts[well_in], r).all()


def test_robot_free_in_the_open_and_colliding_in_a_wall(proc_scene, robot_collision):
    world = proc_scene.collision_world()
    q, clear = _open_pose(proc_scene)
    assert clear > 0.5
    assert world.in_collision(robot_collision, q) is False
    d = world.min_distance(robot_collision, q)
    assert d > 0.1
    q_wall = q.copy()
    q_wall[:2] = proc_scene.bounds[0, :2] + 0.02  # the house corner: inside the outer walls
    assert world.in_collision(robot_collision, q_wall) is True
    assert world.min_distance(robot_collision, q_wall) == 0.0


def test_batched_queries_equal_single_ones(proc_scene, robot_collision, robot):
    world = proc_scene.collision_world()
    rng = np.random.default_rng(1)
    q = robot.random_configurations(40, rng)
    q[:, :2] = proc_scene.floor.sample_free(40, rng)
    batch = world.in_collision(robot_collision, q)
    single = np.array([world.in_collision(robot_collision, qi) for qi in q])
    assert np.array_equal(batch, single)
    d, c = world.distance_and_collision(robot_collision, q)
    assert np.array_equal(c, batch) and np.all(d[c] == 0) and np.all(d[~c] > 0)


def test_motion_check_finds_the_wall_segment(proc_scene, robot_collision):
    world = proc_scene.collision_world()
    q0, _ = _open_pose(proc_scene)
    q1 = q0.copy()
    q1[2] += 0.4
    q_wall = q0.copy()
    q_wall[:2] = proc_scene.bounds[0, :2] + 0.02
    free = world.check_motion(robot_collision, np.stack([q0, q1, q0]))
    assert free.collision_free and free.first_colliding_index == -1 and free.min_distance > 0
    hit = world.check_motion(robot_collision, np.stack([q0, q1, q_wall, q0]), compute_distance=False)
    assert not hit.collision_free and hit.first_colliding_index == 1 and hit.min_distance == 0.0


def test_dense_interpolation_bounds_every_point_step(robot, robot_collision):
    rng = np.random.default_rng(2)
    q = robot.random_configurations(4, rng, base_extent=1.0)
    q[:, 2] = [3.0, -3.0, 2.9, -2.5]  # crosses +-pi: heading must be unwrapped
    step = 0.015
    dense, seg = CollisionWorld.interpolate(robot_collision, q, max_step=step)
    assert np.all(np.diff(seg) >= 0) and seg[-1] == len(q) - 2
    T = K.body_transforms(robot, dense)  # [M, B, 4, 4]
    moved = 0.0
    for b, hull in enumerate(robot_collision.hulls):
        v = np.einsum("mij,vj->mvi", T[:, b, :3, :3], hull.vertices) + T[:, b, None, :3, 3]
        moved = max(moved, float(np.linalg.norm(np.diff(v, axis=0), axis=-1).max()))
    assert moved <= step + 1e-9
    # unwrapped: 3.0 -> -3.0 is a 0.28 rad turn, not 6 rad
    assert np.max(np.abs(np.diff(dense[:, 2]))) < 0.05


def test_empty_world_never_collides(robot_collision):
    w = CollisionWorld()
    q = np.zeros(9)
    assert w.in_collision(robot_collision, q) is False
    assert w.min_distance(robot_collision, q) == np.inf


def test_reduced_hulls_are_close_to_the_meshes(robot_collision):
    assert robot_collision.hull_error_m < 0.006
    assert max(len(h.vertices) for h in robot_collision.hulls) <= 200


def test_motion_check_with_distances_equals_querying_every_configuration(proc_scene, robot_collision, robot):
    """check_motion skips configurations its Lipschitz bound proves free and no closer
    than the minimum found: the result must be that of querying every one."""
    world = proc_scene.collision_world()
    rng = np.random.default_rng(3)
    for trial in range(6):
        q = robot.random_configurations(5, rng, base_extent=0.6)
        q[:, :2] = proc_scene.floor.sample_free(1, rng)[0] + rng.normal(0.0, 0.4, size=(5, 2))
        got = world.check_motion(robot_collision, q)
        dense, seg = CollisionWorld.interpolate(robot_collision, q)
        d, c = world.distance_and_collision(robot_collision, dense)
        first = int(seg[np.flatnonzero(c)[0]]) if c.any() else -1
        assert got.collision_free == (not c.any()) and got.first_colliding_index == first
        assert got.min_distance == float(d.min()), trial
