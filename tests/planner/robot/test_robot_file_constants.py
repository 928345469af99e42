"""Constants come from their owner, the robot file: a second robot file with another
kappa_max changes the reward, the labeller and the front end without editing code."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from planner.robot import kinematics as K
from planner.robot import load_robot
from planner.robot.model import ROBOTS_DIR


@pytest.fixture(scope="module")
def tight_robot(tmp_path_factory):
    """The Z1 on the Tracer with a 1 m turning radius (kappa_max 1 1/m) instead of 0.5 m."""
    d = tmp_path_factory.mktemp("robot")
    text = (ROBOTS_DIR / "z1_tracer.toml").read_text()
    assert "kappa_max_per_m = 2.0" in text
    (d / "tight.toml").write_text(text.replace("kappa_max_per_m = 2.0", "kappa_max_per_m = 1.0"))
    shutil.copy(ROBOTS_DIR / "z1_tracer_spheres.json", d / "z1_tracer_spheres.json")
    return load_robot(d / "tight.toml")


def _arc(curvature: float, n: int = 12, step: float = 0.2) -> np.ndarray:
    """A base arc of constant curvature (1/m), arm folded."""
    q = np.zeros((n, 9))
    q[:, 3:] = [0.0, 0.6, -0.9, 0.3, 0.0, 0.0]
    th = curvature * step * np.arange(n)
    q[:, 0] = np.sin(th) / curvature
    q[:, 1] = (1 - np.cos(th)) / curvature
    q[:, 2] = th
    return q


def test_a_robot_file_kappa_max_reaches_reward_labeller_and_front_end(tight_robot):
    from planner.world.esdf import ESDF

    from datagen.rewards import raw_rewards
    from planner.quality import LabelParams, base_violations

    z1 = load_robot()
    assert z1.kappa_max == 2.0 and tight_robot.kappa_max == 1.0
    q = _arc(1.5)  # inside the Z1's turning radius, outside the tight robot's
    esdf = ESDF(np.array([-20.0, -20.0, -1.0]), 0.5, np.full((81, 81, 9), 5.0))
    goal = K.goal_points(z1, q[-1])
    r_z1, r_tight = raw_rewards(z1, esdf, q, goal), raw_rewards(tight_robot, esdf, q, goal)
    assert r_tight.curvature < r_z1.curvature - 0.1  # softplus(10 * 0.5) / 10 = 0.5 against ~0
    assert LabelParams.for_robot(tight_robot).kappa_max_per_m == 1.0
    kmax, _ = base_violations(tight_robot, q)
    lp = LabelParams.for_robot(tight_robot)
    assert kmax == pytest.approx(1.5, rel=0.01) and kmax > lp.kappa_max_per_m + lp.kappa_tol_per_m  # a curvature defect
    with pytest.raises(TypeError):
        LabelParams()  # no kappa_max copy to fall back on
    import inspect

    from planner.frontend.hybrid_astar import hybrid_astar

    assert inspect.signature(hybrid_astar).parameters["kappa_max"].default is inspect.Parameter.empty


def test_bodies_come_from_the_model_not_from_a_list_in_code(tight_robot):
    assert tight_robot.bodies == ["base", "link00", "link01", "link02", "link03", "link04", "link05", "link06",
                                  "gripperStator", "gripperMover"]
    for b in tight_robot.bodies[1:]:
        assert len(tight_robot.collision_mesh(b).faces) > 0
