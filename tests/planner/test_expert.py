"""The expert planner end to end on a small procedural scene."""

import numpy as np
import pytest

from planner.config import PlannerConfig
from planner.expert import ExpertPlanner
from planner.quality import POS_TOL_M, ROT_TOL_RAD, Checker, label
from planner.tasks import Rejections, Task

pytestmark = pytest.mark.slow  # builds the expert planner's NLPs and plans with IPOPT


def test_tasks_are_feasible_and_start_collision_free(planner, proc_scene, solved, robot):
    assert solved, "no task could be sampled in the test scene"
    world = proc_scene.collision_world()
    checker = Checker(robot, world)
    for task, _ in solved:
        assert not world.in_collision(checker.rcm, task.start_q)
        assert np.linalg.norm(task.start_q[:2] - task.target_T[:2, 3]) >= 2.0  # metres away, not in reach
        assert task.goal_q is not None and not world.in_collision(checker.rcm, task.goal_q)


def test_a_converged_plan_is_collision_free_reaches_the_target_and_respects_limits(planner, proc_scene, solved, robot):
    converged = [(t, p) for t, p in solved if p.success]
    assert converged, f"no plan converged: {[p.status for _, p in solved]}"
    task, plan = converged[0]
    np.testing.assert_array_equal(plan.q[0], task.start_q)  # first waypoint is the start, exactly
    lab = label(robot, proc_scene.collision_world(), plan.dense(), task, plan.success)
    m = lab.metrics
    assert not m.in_collision, "fcl found a collision on a converged plan"
    assert m.ee_pos_error_m < POS_TOL_M and m.ee_rot_error_rad < ROT_TOL_RAD
    assert not m.joint_limit_violated
    assert m.max_curvature_per_m <= robot.kappa_max + 0.05 and m.max_slip < 0.01
    assert plan.iterations > 0 and plan.solve_time_s > 0


def test_relaxed_plan_is_labelled_suboptimal_with_defects_that_match_its_metrics(planner, proc_scene, solved, robot):
    task, _ = solved[0]
    plan = planner.plan(proc_scene, task, "relaxed", np.random.default_rng(0))
    assert plan.mode == "relaxed" and not plan.success  # relaxed solves never count as converged
    lab = label(robot, proc_scene.collision_world(), plan.dense(), task, plan.success)
    assert lab.quality == "suboptimal"
    m = lab.metrics
    assert ("goal" in lab.defects) == (m.ee_pos_error_m >= POS_TOL_M or m.ee_rot_error_rad >= ROT_TOL_RAD)
    assert ("collision" in lab.defects) == m.in_collision
    assert ("joint_limit" in lab.defects) == m.joint_limit_violated


def test_unreachable_or_buried_targets_are_rejected_with_the_reason(planner, proc_scene, solved):
    task, _ = solved[0]
    high = Task("high", task.scene_id, 0, task.start_q, task.target_T.copy(), task.target_goal_points + [0, 0, 1.5])
    high.target_T[2, 3] += 1.5
    ok, why = planner.check_task(proc_scene, high, np.random.default_rng(0))
    assert not ok and why.startswith("ik_")
    # inside an obstacle: move the target into the middle of the first convex piece
    v, _ = next(iter(proc_scene.pieces))
    shift = v.mean(axis=0) - task.target_T[:3, 3]
    buried = Task("buried", task.scene_id, 0, task.start_q, task.target_T.copy(), task.target_goal_points + shift)
    buried.target_T[:3, 3] += shift
    ok, why = planner.check_task(proc_scene, buried, np.random.default_rng(0))
    assert (ok, why) == (False, "target_in_obstacle")


def test_rejections_are_counted_by_reason(planner, proc_scene):
    rej = Rejections()
    for seed in range(3):
        planner.make_task(proc_scene, np.random.default_rng(100 + seed), "x", seed, rej)
    assert rej.as_dict(), "sampling in a furnished scene always rejects some attempts"
    assert all(isinstance(k, str) and v > 0 for k, v in rej.as_dict().items())


def test_a_crash_inside_a_solve_is_reported_not_raised(planner, proc_scene, solved, monkeypatch):
    task, _ = solved[0]

    def boom(*a, **k):
        raise RuntimeError("simulated IPOPT crash")

    monkeypatch.setattr(planner.nlp, "solve", boom)
    plan = planner.plan(proc_scene, task)
    assert plan.status == "error:RuntimeError" and not plan.success
    assert "simulated IPOPT crash" in plan.info["traceback"]
    np.testing.assert_array_equal(plan.q[0], task.start_q)


def test_a_timeout_inside_a_solve_is_a_status(robot, proc_scene, solved):
    cfg = PlannerConfig()
    cfg.converged.max_cpu_time = 1e-4
    p = ExpertPlanner(robot, cfg)
    task, _ = solved[0]
    plan = p.plan(proc_scene, task)
    assert plan.status == "Maximum_CpuTime_Exceeded" and not plan.success


def _first_task(planner, scene, seeds=range(8)):
    for seed in seeds:
        task = planner.make_task(scene, np.random.default_rng(seed), f"{scene.id}-{seed}", seed)
        if task is not None:
            return task
    pytest.skip(f"no task in {scene.id}")


@pytest.mark.slow
def test_two_scenes_planned_alternately_give_the_plans_of_each_alone(planner, proc_scene, robot):
    """No hidden state: the grid is an argument of each solve, so two planners (one compiled
    library, shared by both) serving two scenes in turn give the plans each gives alone."""
    from datagen.scenes import generate

    other = generate(5)
    p2 = ExpertPlanner(robot)
    ta, tb = _first_task(planner, proc_scene), _first_task(p2, other)

    def q(pl, scene, task):
        return pl.plan(scene, task, "converged", np.random.default_rng(0)).q

    qa, qb = q(planner, proc_scene, ta), q(p2, other, tb)
    for pl, scene, task, want in ((p2, proc_scene, ta, qa), (planner, other, tb, qb), (planner, proc_scene, ta, qa),
                                  (p2, other, tb, qb)):
        np.testing.assert_array_equal(q(pl, scene, task), want)


@pytest.mark.parametrize("first", ["budget_grid_fallback", "cusp"])
def test_a_spent_budget_or_a_cusp_retries_without_cusps(robot, proc_scene, solved, monkeypatch, first):
    """When hybrid A* falls back to the grid path, or returns a path with a cusp, the front
    end searches again with cusps forbidden (``astar_cuspfree_expansions``, on by default) and
    plans from that path when it finds one; off (0), the first result is the guess."""
    import math

    import planner.expert as E
    from planner.frontend.hybrid_astar import AStarResult

    task, _ = solved[0]
    real, calls = E.hybrid_astar, []

    def first_fails(*a, **k):
        calls.append(k)
        res = real(*a, **k)
        if len(calls) == 1:  # the first search "runs out" or "has a cusp": its path stands in
            if first == "cusp":
                return AStarResult(res.path, res.expansions, "ok", cusps=1)
            return AStarResult(res.path, k["max_expansions"] + 1, "budget_grid_fallback")
        return res

    monkeypatch.setattr(E, "hybrid_astar", first_fails)
    assert ExpertPlanner(robot).cfg.astar_cuspfree_expansions == 20000
    p = ExpertPlanner(robot, PlannerConfig(travel_band_m=0.0))  # one floor: the searches in turn are the subject
    guess, _, reason, info = p.front_end(proc_scene, task, np.random.default_rng(task.seed))
    assert reason == "ok" and guess is not None and len(calls) == 2
    assert calls[1]["switch_penalty"] == math.inf and calls[1]["max_expansions"] == 20000
    assert info["astar_reason"] == "ok_cuspfree" and info["astar_cusps"] == 0 and info["astar_cuspfree_reason"] == "ok"
    assert info["astar_first_reason"] == ("ok" if first == "cusp" else first)
    calls.clear()
    off = ExpertPlanner(robot, PlannerConfig(astar_cuspfree_expansions=0, astar_last_resorts=(), travel_band_m=0.0))
    _, _, _, info = off.front_end(proc_scene, task, np.random.default_rng(task.seed))
    assert len(calls) == 1 and info["astar_reason"] == ("ok" if first == "cusp" else first)
    assert info["astar_cusps"] == (1 if first == "cusp" else 0)


@pytest.mark.parametrize("first", ["no_path", "budget_grid_fallback"])
def test_the_last_resort_searches_run_in_turn_on_the_tight_box(robot, proc_scene, solved, monkeypatch, first):
    """No lattice path after the usual searches (none found, or every budget spent): the
    last resorts run in turn, here a cusp-free search (the default) and then one that may
    reverse, both with the base box whose margin is the labels' clearance threshold, and the
    first that finds a path is the guess; with none left the result stands (off: no further
    search)."""
    import math

    import planner.expert as E
    from planner.frontend.hybrid_astar import AStarResult
    from planner.quality import CLEARANCE_DEFECT_M

    task, _ = solved[0]
    real, calls = E.hybrid_astar, []
    n_fail = 1 if first == "no_path" else 3  # the first search; or it, the cusp-free retry and tight_cuspfree

    def fails(*a, **k):
        calls.append(k)
        res = real(*a, **k)
        if len(calls) <= n_fail:
            return AStarResult(None, 1, "no_path") if first == "no_path" or len(calls) == 3 else \
                AStarResult(res.path, k["max_expansions"] + 1, "budget_grid_fallback")
        return res

    monkeypatch.setattr(E, "hybrid_astar", fails)
    assert ExpertPlanner(robot).cfg.astar_last_resorts == ("tight_cuspfree",)
    p = ExpertPlanner(robot, PlannerConfig(astar_last_resorts=("tight_cuspfree", "tight"), travel_band_m=0.0))  # the cusped one after it too
    assert p.footprint_tight.required < p.footprint.required
    assert p.footprint_tight.required - CLEARANCE_DEFECT_M < p.footprint.required - 0.03  # a finer sample grid too
    guess, _, reason, info = p.front_end(proc_scene, task, np.random.default_rng(task.seed))
    assert reason == "ok" and guess is not None
    name = "tight_cuspfree" if first == "no_path" else "tight"
    assert len(calls) == n_fail + 1 and calls[-1]["footprint"] is p.footprint_tight
    assert calls[-1]["switch_penalty"] == (math.inf if name == "tight_cuspfree" else p.cfg.astar_switch_penalty)
    assert info["astar_reason"] == f"ok_{name}" and info["astar_first_reason"] == first
    assert all(c["footprint"] is p.footprint for c in calls[:-1][:2])
    calls.clear()
    off = ExpertPlanner(robot, PlannerConfig(astar_last_resorts=(), travel_band_m=0.0))
    _, _, reason, info = off.front_end(proc_scene, task, np.random.default_rng(task.seed))
    assert len(calls) == min(n_fail, 2) and info["astar_reason"] == first
    assert reason == ("astar_no_path" if first == "no_path" else "ok")  # the grid fallback's guess


class _Accept:
    """An ``accept`` that rejects its first ``reject`` calls (counting them)."""

    def __init__(self, reject: int):
        self.reject, self.calls = reject, 0

    def __call__(self, plan):
        self.calls += 1
        return ["collision"] if self.calls <= self.reject else []


def _spy_solves(planner, monkeypatch):
    scales, real = [], planner.nlp.solve

    def solve(*a, **k):
        scales.append(k.get("weight_scale", 1.0))
        return real(*a, **k)

    monkeypatch.setattr(planner.nlp, "solve", solve)
    return scales


def test_a_rejected_plan_is_replanned_along_the_repair_ladder(planner, proc_scene, solved, monkeypatch):
    """A plan its caller rejects is re-solved with the weights scaled up, then from a fresh IK
    goal, ...: the first accepted step's plan is returned, with every attempt's time."""
    from planner.config import REPAIR_STEPS

    task, _ = solved[0]
    first = planner.plan(proc_scene, task, "converged", np.random.default_rng(task.seed))
    monkeypatch.setattr(planner.cfg.repair, "attempts", len(REPAIR_STEPS))
    scales = _spy_solves(planner, monkeypatch)
    ik_calls, real_ik = [], planner.ik.solve
    monkeypatch.setattr(planner.ik, "solve", lambda *a, **k: ik_calls.append(1) or real_ik(*a, **k))
    acc = _Accept(reject=2)  # the first plan and weights_up rejected; new_goal accepted
    plan = planner.plan(proc_scene, task, "converged", np.random.default_rng(task.seed), accept=acc)
    f = planner.cfg.repair.weight_factor
    assert acc.calls == 3 and scales == [1.0, f, 1.0] and len(ik_calls) == 1
    assert [s["step"] for s in plan.info["repair"]] == ["plan", "weights_up", "new_goal"] and plan.info["repaired"]
    assert plan.info["repair"][-1]["defects"] == [] and plan.success
    assert plan.frontend_time_s + plan.solve_time_s > first.frontend_time_s + first.solve_time_s and plan.check_time_s > 0
    np.testing.assert_array_equal(plan.q[0], task.start_q)


def test_a_plan_every_step_rejects_returns_the_first_and_the_ladder_is_off_by_default(planner, proc_scene, solved, monkeypatch):
    task, _ = solved[0]
    rng = lambda: np.random.default_rng(task.seed)  # noqa: E731
    first = planner.plan(proc_scene, task, "converged", rng())
    off = _Accept(reject=99)
    assert planner.cfg.repair.attempts == 0
    np.testing.assert_array_equal(planner.plan(proc_scene, task, "converged", rng(), accept=off).q, first.q)
    assert off.calls == 0  # off: accept is never asked
    monkeypatch.setattr(planner.cfg.repair, "attempts", 2)
    never = _Accept(reject=99)
    plan = planner.plan(proc_scene, task, "converged", rng(), accept=never)
    np.testing.assert_array_equal(plan.q, first.q)
    assert never.calls == 3 and not plan.info["repaired"]
    assert [s["step"] for s in plan.info["repair"]] == ["plan", "weights_up", "new_goal"]
    monkeypatch.setattr(planner.cfg.repair, "time_budget_s", 1e-9)  # spent before the first step
    plan = planner.plan(proc_scene, task, "converged", rng(), accept=_Accept(reject=99))
    assert plan.info["repair"][1:] == [{"step": "weights_up", "skipped": "time_budget"}]
    # relaxed solves are never repaired: their defects are what the rl split wants
    assert "repair" not in planner.plan(proc_scene, task, "relaxed", rng(), accept=_Accept(reject=99)).info


def test_repair_settings_are_checked_in_one_line():
    from planner.errors import PlannerUserError

    for bad in ({"attempts": 6}, {"attempts": -1}, {"time_budget_s": 0}, {"weight_factor": 1.0}):
        with pytest.raises(PlannerUserError, match=r"planner\.repair\."):
            PlannerConfig.from_dict({**PlannerConfig().to_dict(), "repair": bad})


def test_the_lattice_searches_the_travel_band_and_falls_back_where_an_end_is_under_a_top(robot, proc_scene, solved, monkeypatch):
    """With ``travel_band_m`` on (the default) every search runs first on the floor whose body
    layer reaches the travel arm's height; a start or goal pre-pose blocked there (under a
    table top) runs the same searches on the body band's floor, and says so in ``info``."""
    import planner.expert as E
    from planner.frontend.hybrid_astar import AStarResult

    task, _ = solved[0]
    real, fields = E.hybrid_astar, []

    def record(field, *a, **k):
        fields.append(field)
        return real(field, *a, **k)

    monkeypatch.setattr(E, "hybrid_astar", record)
    p = ExpertPlanner(robot)
    p.set_scene(proc_scene)
    assert p._search_field is not p._field
    guess, _, reason, info = p.front_end(proc_scene, task, np.random.default_rng(task.seed))
    assert reason == "ok" and guess is not None and fields[0] is p._search_field
    if info.get("travel_band") == "fell_back":
        assert fields[-1] is p._field
    else:
        assert all(f is p._search_field for f in fields)

    def blocked_on_the_tall_floor(field, *a, **k):
        fields.append(field)
        return AStarResult(None, 0, "goal_blocked") if field is p._search_field else real(field, *a, **k)

    fields.clear()
    monkeypatch.setattr(E, "hybrid_astar", blocked_on_the_tall_floor)
    guess, _, reason, info = p.front_end(proc_scene, task, np.random.default_rng(task.seed))
    assert reason == "ok" and guess is not None and info["travel_band"] == "fell_back"
    assert info["travel_band_reason"] == "goal_blocked"
    assert fields[0] is p._search_field and fields[-1] is p._field
