"""Relaxed convergence: each relaxation softens what it says, and soft joint bounds let a
target that lies past a joint limit pull the arm there (the ``joint_limit`` defect)."""

import casadi as ca
import numpy as np
import pytest

from datagen.rewards import joint_component
from planner import budget
from planner.backend.nlp import Softening
from planner.config import RELAXATIONS, PlannerConfig, RelaxationMix, RelaxedMode, from_dict
from planner.errors import PlannerUserError
from planner.expert import draw_relaxation
from planner.quality import JOINT_TOL_RAD, evaluate_trajectory
from planner.robot import kinematics as K


def _relaxed(planner, proc_scene, wrist_past_limit, soft):
    start, goal_pts, _, guess = wrist_past_limit
    return planner.nlp.solve(proc_scene.esdf, start, goal_pts, guess, 4.0, mode="relaxed", max_iter=60, soft=soft)


def _wrist_scenario(planner, robot, task):
    up = robot.arm_upper[5]
    q_target = task.goal_q.copy()
    q_target[8] = up + 0.2
    start = task.goal_q.copy()
    start[8] = up - 0.4
    heading = np.array([np.cos(start[2]), np.sin(start[2])])
    start[:2] -= heading
    Kn = planner.cfg.knots
    s = np.linspace(0.0, 1.0, Kn)
    guess = np.repeat(start[None], Kn, axis=0)
    guess[:, :2] = start[:2] + s[:, None] * heading
    guess[:, 8] = start[8] + s * (up - start[8])  # the front end's blend stops at the limit
    return start, K.goal_points(robot, q_target), task.target_T, guess


@pytest.fixture(scope="module")
def wrist_past_limit(planner, proc_scene, robot):
    """A start 1 m behind a task's goal configuration with the wrist roll inside its limit,
    target goal points of the goal configuration with the roll 0.2 rad past it, and a
    guess that drives straight there (the base must move: a standing base has no
    curvature gradient). The task is the first whose hard-bounded solve holds the roll at
    its limit: where the other joints can take up the target (about half the goal
    configurations), the limit does not bind and nothing pulls the roll past it."""
    rng = np.random.default_rng(0)
    for s in range(12):
        task = planner.make_task(proc_scene, rng, f"t{s}", s)
        if task is None:
            continue
        scenario = _wrist_scenario(planner, robot, task)
        hard = _relaxed(planner, proc_scene, scenario, Softening(hold_base=True))
        if hard.q[:, 8].max() > robot.arm_upper[5] - 1e-3:
            return scenario
    pytest.fail("no task of the test scene has a goal configuration whose wrist-roll limit binds")


@pytest.mark.slow
def test_soft_joint_bounds_let_a_target_past_the_limit_pull_the_joint_there(planner, proc_scene, robot, wrist_past_limit):
    start, goal_pts, target_T, _ = wrist_past_limit
    sol = _relaxed(planner, proc_scene, wrist_past_limit, Softening(joint_slack_rad=0.5, joint_penalty=1.0, hold_base=True))
    assert sol.q[:, 8].max() > robot.arm_upper[5] + 1e-3, sol.q[:, 8]
    assert sol.q[:, 8].max() <= robot.arm_upper[5] + 0.5 + 1e-9  # the slack bounds the excursion
    np.testing.assert_allclose(sol.q[:, :3], wrist_past_limit[3][:, :3], atol=1e-12)  # hold_base
    m = evaluate_trajectory(robot, proc_scene.collision_world(), sol.q, goal_pts, target_T)
    assert "joint_limit" in m.defects and m.joint_limit_violated
    assert joint_component(robot, sol.q) < 0  # reward_joint_raw sees it


@pytest.mark.slow
def test_hard_bounds_keep_the_same_solve_within_the_limits(planner, proc_scene, robot, wrist_past_limit):
    start, goal_pts, target_T, _ = wrist_past_limit
    sol = _relaxed(planner, proc_scene, wrist_past_limit, Softening(hold_base=True))
    # an active bound may sit IPOPT's bound relaxation past the limit (bound_relax_factor,
    # 1e-8 of the bound: 2.8e-8 rad on the wrist roll), within the label's JOINT_TOL_RAD
    assert np.all(sol.q[:, 3:] <= robot.arm_upper + JOINT_TOL_RAD) and np.all(sol.q[:, 3:] >= robot.arm_lower - JOINT_TOL_RAD)
    m = evaluate_trajectory(robot, proc_scene.collision_world(), sol.q, goal_pts, target_T)
    assert "joint_limit" not in m.defects
    assert joint_component(robot, sol.q) == pytest.approx(0.0, abs=JOINT_TOL_RAD**2)


@pytest.mark.slow
def test_softening_is_refused_outside_relaxed_mode(planner, proc_scene, wrist_past_limit):
    start, goal_pts, _, guess = wrist_past_limit
    with pytest.raises(ValueError, match="relaxed"):
        planner.nlp.solve(proc_scene.esdf, start, goal_pts, guess, 4.0, soft=Softening(free_drive=True))


def test_the_mix_picks_each_relaxation_at_its_weight_and_softens_what_it_names():
    r = RelaxedMode(mix=RelaxationMix(early_stop=1, soft_obstacles=0, free_drive=0, soft_curvature=1, soft_joints=2))
    rng = np.random.default_rng(1)
    draws = [draw_relaxation(r, rng) for _ in range(2000)]
    kinds = [d[3]["relaxation"] for d in draws]
    share = {k: kinds.count(k) / len(kinds) for k in RELAXATIONS}
    assert share["soft_obstacles"] == share["free_drive"] == 0
    assert abs(share["soft_joints"] - 0.5) < 0.04 and abs(share["early_stop"] - 0.25) < 0.04
    for it, _, soft, info in draws:
        k = info["relaxation"]
        if k == "early_stop":
            assert r.max_iter_min <= it <= r.max_iter_max and soft == Softening(curvature_change_scale=r.curvature_change_scale,
                                                                                  approach_scale=r.approach_scale)  # fmt: skip
        else:
            assert r.soft_max_iter[0] <= it <= r.soft_max_iter[1]
        assert (soft.joint_slack_rad > 0) == (k == "soft_joints") == soft.hold_base
        assert soft.free_curvature == (k == "soft_curvature")
        assert soft.curvature_change_scale == r.curvature_change_scale == 0.0  # every relaxed solve
        assert soft.approach_scale == r.approach_scale == 0.0


def test_the_mix_is_strict_and_checked():
    with pytest.raises(PlannerUserError, match="unknown key"):
        from_dict(PlannerConfig, {"relaxed": {"mix": {"soft_joint": 1.0}}})
    with pytest.raises(PlannerUserError, match="positive sum"):
        from_dict(PlannerConfig, {"relaxed": {"mix": {k: 0.0 for k in RELAXATIONS}}})
    with pytest.raises(PlannerUserError, match="obstacle_scale"):
        from_dict(PlannerConfig, {"relaxed": {"obstacle_scale": [0.5, 0.1]}})
    cfg = from_dict(PlannerConfig, {"relaxed": {"mix": {"soft_joints": 0.0}}})
    assert cfg.relaxed.mix.soft_joints == 0.0 and cfg.relaxed.mix.early_stop == 1.0


@pytest.mark.slow
def test_the_ipopt_wall_cap_grows_with_the_retry_budget(planner, proc_scene, wrist_past_limit):
    """The generator retries a candidate past its budget with 2x and 4x the budget. IPOPT's
    wall-time cap must follow (its CPU-time cap stays): with a fixed wall cap a loaded
    machine stopped the same relaxed solve at that cap on every retry, and the candidate
    ended as ``timeout`` in one run and as a row in another (the Ray-vs-pool flake)."""
    cpu = planner.cfg.relaxed.max_cpu_time
    for b in (None, cpu / 4, 4 * cpu):
        with budget.deadline(b):
            _relaxed(planner, proc_scene, wrist_past_limit, Softening(hold_base=True))
    keys = [dict(k) for k in planner.nlp.problem._solvers]
    relaxed = [k for k in keys if k["ipopt.max_cpu_time"] == repr(float(cpu))]
    walls = {float(k["ipopt.max_wall_time"]) for k in relaxed}
    assert walls == {cpu, 4 * cpu}, walls  # no budget or a short one: the CPU cap; a long one: its length


@pytest.mark.slow
def test_relaxed_solves_scale_the_curvature_change_cost_by_their_own_factor(planner, proc_scene, wrist_past_limit, monkeypatch):
    """The curvature-change cost (weights.curvature_change) lifts converged plans but made
    relaxed ones pass every check more often (fewer suboptimal rows): relaxed solves scale it
    by RelaxedMode.curvature_change_scale (0), converged ones keep it. The objective's
    difference between the two scales is exactly that cost on the knots' arcs."""
    from planner.backend.nlp import curvature_changes
    from rlmm_core.geometry import arc_poses

    nlp = planner.nlp
    start, goal_pts, _, guess = wrist_past_limit
    n1 = nlp.cfg.knots - 1
    s, dth = np.full(n1, 0.15), 0.12 * (-1.0) ** np.arange(n1)  # arcs that turn left, right, left...
    knots = guess.copy()
    for i in range(n1):
        knots[i + 1, :3] = arc_poses(knots[i, :3], s[i], dth[i])
    o = nlp.cfg.converged
    grad = nlp._solver(o.max_iter, o.tol, o.acceptable_tol, o.acceptable_iter, o.max_cpu_time, o.obj_change_tol).get_function("nlp_grad_f")
    x = nlp.guess_to_x(knots)
    f = [float(grad(x, nlp.param_vector(start, goal_pts, 4.0, guess, scale_curv_change=c))[0]) for c in (0.0, 1.0)]
    expected = nlp.cfg.weights.curvature_change * np.sum(curvature_changes(s, dth) ** 2) / (n1 - 1)
    assert expected > 1.0
    np.testing.assert_allclose(f[1] - f[0], expected, rtol=1e-6)

    seen = []
    real = nlp.param_vector
    monkeypatch.setattr(nlp, "param_vector", lambda *a, **k: seen.append(k["scale_curv_change"]) or real(*a, **k))
    _relaxed(planner, proc_scene, wrist_past_limit, Softening(hold_base=True, curvature_change_scale=0.0))
    nlp.solve(proc_scene.esdf, start, goal_pts, guess, 4.0, max_iter=2)
    assert seen == [0.0, 1.0]


@pytest.mark.slow
def test_relaxed_solves_scale_the_approach_cost_by_their_own_factor(planner, wrist_past_limit):
    """The approach cost (weights.approach_turn) lifts converged plans but, like the
    curvature-change cost, would leave fewer suboptimal rows: relaxed solves scale it by
    RelaxedMode.approach_scale (0). The objective's difference between the two scales is
    exactly that cost at the knot before the last, whose tool is turned away from the target."""
    from planner.backend.nlp import approach_turn

    nlp = planner.nlp
    start, goal_pts, _, guess = wrist_past_limit
    o = nlp.cfg.converged
    grad = nlp._solver(o.max_iter, o.tol, o.acceptable_tol, o.acceptable_iter, o.max_cpu_time, o.obj_change_tol).get_function("nlp_grad_f")
    x = nlp.guess_to_x(guess)
    f = [float(grad(x, nlp.param_vector(start, goal_pts, 4.0, guess, scale_approach=c))[0]) for c in (0.0, 1.0)]
    pre = K.goal_points(planner.robot, guess[-2])  # [G, 3]
    expected = nlp.cfg.weights.approach_turn * float(approach_turn(ca.DM(pre.T), ca.DM(np.asarray(goal_pts, float).T)))
    assert nlp.cfg.approach_knots == 1 and expected > 1e-3
    np.testing.assert_allclose(f[1] - f[0], expected, rtol=1e-6)
