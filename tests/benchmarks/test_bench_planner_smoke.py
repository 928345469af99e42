"""Smoke tests of the planner benchmark (benchmarks/bench_planner.py, benchmarks/planner_bench/):
its core on 2 tasks in 1 scene, the OMPL peers in Reeds-Shepp x R^6, independent feasibility."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks"))

from planner_bench import peers, report, runner, tasks  # noqa: E402


def _need_ompl():
    ok, why = peers.ompl_available()
    if not ok:
        if os.environ.get("RLMM_REQUIRE_OMPL"):
            pytest.fail(f"RLMM_REQUIRE_OMPL is set but ompl does not import ({why}); pip install -e '.[test]'")
        pytest.skip(f"ompl not installed ({why})")


def test_bisection_order_covers_every_step_once():
    for n in (1, 2, 3, 7, 16, 33):
        k = np.rint(peers.bisection_order(n) * n).astype(int)
        assert k[0] == n and sorted(k) == list(range(1, n + 1))


def test_tasks_per_scene_spreads_evenly():
    assert tasks.tasks_per_scene(7, 3) == [3, 2, 2] and sum(tasks.tasks_per_scene(100, 5)) == 100


def test_feasibility_subset_is_spread_and_ordered():
    xs = list(range(100))
    sub = runner.feasibility_subset(xs, 7)
    assert len(sub) == 7 and sub[0] == 0 and sub[-1] == 99 and sub == sorted(sub)
    assert runner.feasibility_subset(xs[:3], 7) == xs[:3]


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("bench_planner_cache")


def _check_summary(res, planners):
    summ = res["summary"]
    assert set(summ) == set(planners)
    assert len(res["records"]) == 2 and res["meta"]["task_set"]["n_tasks"] == 2
    for p in planners:
        s = summ[p]
        assert s["tasks"] == 2
        assert s["time_median_s"] > 0 and s["time_p95_s"] >= s["time_median_s"] and math.isfinite(s["time_p95_s"])
        assert 0.0 <= s["high_quality_rate"] <= s["success_rate"] <= 1.0
        assert 0 <= s["returned"] <= 2 and s["no_trajectory"] == 2 - s["returned"]
        if s["returned"]:
            assert s["mean_base_path_length_m"] > 0 and s["mean_min_clearance_m"] >= 0
    a = summ["a"]
    assert a["high_quality_rate"] <= a["converged_rate"]
    assert a["frontend_median_s"] > 0 and a["backend_median_s"] >= 0
    for r in res["records"]:
        assert r["a"]["time_s"] == pytest.approx(r["a"]["frontend_s"] + r["a"]["backend_s"])
    md = report.table(summ, planners, res["meta"]["names"])
    for row in ("| tasks |", "| median time / trajectory (s) |", "| p95 time / trajectory (s) |",
                "| success (Appendix B criterion), all tasks |", "| **high quality** (solved + no defect), all tasks |",
                "| **high quality** on independently feasible tasks |", "| mean exact clearance (m) † |",
                "| mean base path length (m) † |", "| mean arm path length (rad) † |", "| defect: collision † |"):  # fmt: skip
        assert row in md, row
    header = md.splitlines()[0]
    for p in planners:
        assert f"({p}) {res['meta']['names'][p]}" in header
    assert all(line.count("|") == len(planners) + 2 for line in md.splitlines() if line.startswith("|"))


@pytest.mark.slow
def test_benchmark_core_a_r_b(cache_dir):
    res = runner.run_benchmark(n_tasks=2, n_scenes=1, seed=0, planners="arb", cache_dir=cache_dir, progress=False)
    assert not res["meta"]["task_set"]["cached"]
    _check_summary(res, "arb")
    # (r) starts from (a)'s plan, checks it with the chunk's label and re-plans only what that rejects
    assert res["meta"]["repair"]["attempts"] == 5
    for rec in res["records"]:
        a, r = rec["a"], rec["r"]
        assert r["check_s"] > 0 and r["time_s"] == pytest.approx(r["frontend_s"] + r["backend_s"] + r["check_s"])
        assert r["repair"] == [] if a["high_quality"] else r["repair"][0] == {"step": "plan", "defects": a["defects"] if a["converged"] else ["not_converged"]}
        assert r["high_quality"] == (a["high_quality"] or r["repaired"])
    s = res["summary"]["r"]
    assert s["repair_tried"] == sum(not rec["a"]["high_quality"] for rec in res["records"]) and s["high_quality_rate"] >= res["summary"]["a"]["high_quality_rate"]
    # the task set is cached: a rerun does not resample it and sees the same tasks
    res2 = runner.run_benchmark(n_tasks=2, n_scenes=1, seed=0, planners="b", cache_dir=cache_dir, progress=False)
    assert res2["meta"]["task_set"]["cached"]
    assert [r["task_id"] for r in res2["records"]] == [r["task_id"] for r in res["records"]]
    assert all("feasible" not in r for r in res["records"])  # no feasibility run: no denominator claimed


@pytest.mark.slow
def test_ompl_peers_and_feasibility(cache_dir, monkeypatch):
    _need_ompl()
    res = runner.run_benchmark(n_tasks=2, n_scenes=1, seed=0, planners="acd", cache_dir=cache_dir, progress=False,
                               ompl_time_s=0.5, ompl_simplify_s=0.2, bit_times=(0.3, 0.6), feasibility_time_s=0.3,
                               feasibility_methods=("decoupled", "bitstar"), cuspfree=True)  # fmt: skip
    _check_summary(res, "acd")
    assert "Dubins" in res["meta"]["feasibility"]["cuspfree_peer"]
    md = report.table(res["summary"], "acd", res["meta"]["names"])
    assert "| **high quality** on tasks with a cusp-free path |" in md
    meta = res["meta"]["feasibility"]
    assert meta["methods"] == ["decoupled", "bitstar"] and set(meta["peers"]) == {"decoupled", "bitstar"}
    for r in res["records"]:
        f = r["feasibility"]
        assert isinstance(r["feasible"], bool) and "decoupled" in f
        # an oracle's verdict is its path's Appendix B success; a later oracle only runs where no earlier one proved the task
        assert f["decoupled"]["feasible"] == f["decoupled"]["dense_success"]
        assert ("bitstar" in f) == (not f["decoupled"]["feasible"])
        assert f["feasible"] == (any(f[m]["feasible"] for m in ("decoupled", "bitstar") if m in f) or f["cuspfree_feasible"])
        assert f["proven_by"] == [m for m in ("decoupled", "bitstar") if m in f and f[m]["feasible"]]
        assert r["feasible"] == (f["feasible"] or r["c"]["dense_success"] or r["d"]["dense_success"])
        # a cusp-free path is a path: it proves the task feasible too, and it has no change of drive direction
        assert r["cuspfree_feasible"] == f["cuspfree"]["feasible"] and (f["feasible"] or not r["cuspfree_feasible"])
        for p in "cd":
            x = r[p]
            assert x["plan_s"] > 0 and x["time_s"] == pytest.approx(x["plan_s"] + x["simplify_s"])
            assert x["state_checks"] > 0  # the fcl validity checker was called
            if x["returned"]:
                assert "slip" not in x["dense_defects"] and "curvature" not in x["dense_defects"]  # RS never slips
    assert any(r["feasible"] for r in res["records"])  # the drive-then-reach oracle proves these easy tasks

    # the verdicts are cached per task: a second run reads them instead of planning again
    def no_planning(*a, **k):
        raise AssertionError("feasibility planned again instead of reading its cache")

    monkeypatch.setattr(peers.OMPLPeer, "solve", no_planning)
    monkeypatch.setattr(peers.DecoupledPeer, "solve", no_planning)
    feas = runner.feasibility(_robot(), _tasks(cache_dir), 0.3, 0, cache_dir, runner.feasibility_key(2, 1, 0), False,
                              ("decoupled", "bitstar"))  # fmt: skip
    assert {k: v["feasible"] for k, v in feas.items()} == {r["task_id"]: r["feasibility"]["feasible"] for r in res["records"]}
    with pytest.raises(ValueError, match="feasibility methods"):
        runner.feasibility(_robot(), [], 0.3, 0, None, "k", False, ("rrt",))


@pytest.mark.slow
def test_feasibility_judges_scenes_in_worker_processes(tmp_path, monkeypatch):
    _need_ompl()
    import pickle

    import datagen.generate.executors as ex

    runner.run_benchmark(n_tasks=2, n_scenes=2, seed=0, planners="b", cache_dir=tmp_path, progress=False)
    with open(next(tmp_path.glob("tasks_*.pkl")), "rb") as f:
        tasks = pickle.load(f)["tasks"]
    assert len({t.scene_id for t in tasks}) == 2
    pools, real = [], ex.spawn_pool
    monkeypatch.setattr(ex, "spawn_pool", lambda n: pools.append(n) or real(n))
    feas = runner.feasibility(_robot(), tasks, 0.3, 0, tmp_path, "k", False, ("decoupled",), workers=2)
    assert pools == [2] and set(feas) == {t.task_id for t in tasks}
    for f in feas.values():
        r = f["decoupled"]
        assert r["feasible"] == r["dense_success"] and r["state_checks"] > 0 and f["feasible"] == r["feasible"]
    assert len((tmp_path / "feasibility_k_decoupled0.3s.jsonl").read_text().splitlines()) == 2  # every verdict cached by the driver


def test_dense_path_samples_a_reeds_shepp_cusp_exactly():
    """A sideways shift (a parallel park) is two arcs with a change of drive direction
    inside one motion: sampled on a plain grid, the interval across the cusp reads as a
    turning-radius and slip violation the path does not have."""
    _need_ompl()
    from ompl import base as ob

    from planner import costs as C

    rs = ob.ReedsSheppStateSpace(0.5)
    b = ob.RealVectorBounds(2)
    b.setLow(-5)
    b.setHigh(5)
    rs.setBounds(b)
    a, z = rs.allocState(), rs.allocState()
    peers._set_pose(a, [0.0, 0.0, 0.0])
    peers._set_pose(z, [0.0, 0.3, 0.0])

    def to_q(s):
        return np.array([s.getX(), s.getY(), s.getYaw()])

    def worst(path):
        dx, dy, mid, dth = C.base_deltas(path[:, 0], path[:, 1], np.unwrap(path[:, 2]))
        moving = np.hypot(dx, dy) > 1e-3
        return C.curvature(dx, dy, dth)[moving].max(), C.slip_terms(dx, dy, mid)[moving].max()

    path = peers.dense_path(rs, [a, z], to_q)
    fwd = [peers._forward(path[k], path[k + 1]) for k in range(len(path) - 1)]
    flips = sum(1 for u, v in zip(fwd[:-1], fwd[1:]) if u * v < 0)
    assert flips >= 1  # the shift needs a reversal, and it is in the samples
    kappa, slip = worst(path)
    assert kappa <= 2.0 + 1e-3 and slip < 1e-3
    # the same motion on the plain grid: some interval straddles a cusp
    n = len(path) - flips - 1
    tmp = rs.allocState()
    plain = []
    for t in np.linspace(0, 1, n + 1):
        rs.interpolate(a, z, float(t), tmp)
        plain.append(to_q(tmp))
    pk, ps = worst(np.array(plain))
    assert pk > 2.0 + 0.05 or ps > 0.01  # the label's turning-radius and slip tolerances (planner.quality)


def test_forward_only_drive_has_no_cusp():
    """The cusp-free oracle's drive (Dubins): the same sideways shift is done forward only."""
    _need_ompl()

    class Scene:
        bounds = (np.array([-5.0, -5.0, 0.0]), np.array([5.0, 5.0, 2.0]))

    peer = peers.DecoupledPeer(_robot(), 1.0, forward_only=True)
    ds = peer._base_space(Scene, np.zeros(9), np.zeros(9), forward_only=True)
    a, z = ds.allocState(), ds.allocState()
    peers._set_pose(a, [0.0, 0.0, 0.0])
    peers._set_pose(z, [0.0, 0.3, 0.0])
    path = peers.dense_path(ds, [a, z], lambda s: np.array([s.getX(), s.getY(), s.getYaw()]))
    fwd = np.array([peers._forward(path[k], path[k + 1]) for k in range(len(path) - 1)])
    assert (fwd > -1e-9).all() and np.allclose(path[-1], [0.0, 0.3, 0.0], atol=1e-6)
    assert np.hypot(*np.diff(path[:, :2], axis=0).T).sum() > 2 * math.pi * 0.5  # a loop: Dubins cannot back up


@pytest.mark.slow
def test_cusp_free_oracle_backs_up_the_whole_way_when_forward_fails():
    """A base facing a wall with its goal straight behind it: forward it would have to turn
    around in a gap it does not have; backing up the whole way has no cusp."""
    _need_ompl()
    from planner.quality import Checker
    from planner.tasks import Task
    from planner.world.collision import CollisionWorld

    robot = _robot()
    # a corridor 1.0 m wide between walls (a forward turn-around needs the 1.0 m turning circle
    # plus the base's width) with a wall 0.5 m ahead of the start
    world = CollisionWorld(boxes=np.array([[[-4.0, -0.7, 0.0], [1.2, -0.5, 1.0]], [[-4.0, 0.5, 0.0], [1.2, 0.7, 1.0]],
                                           [[0.8, -0.7, 0.0], [1.0, 0.7, 1.0]]]))  # fmt: skip
    checker = Checker(robot, world)
    from planner.tasks import TRAVEL_POSES

    arm = np.asarray(TRAVEL_POSES[0], float)
    q0, q1 = np.array([0.3, 0.0, 0.0, *arm]), np.array([-2.0, 0.0, 0.0, *arm])

    class Scene:
        bounds = (np.array([-3.0, -0.7, 0.0]), np.array([1.2, 0.7, 1.2]))

    task = Task("wall", "box", 0, q0, np.eye(4), np.zeros((3, 3)), "table", q1)
    fwd = peers.DecoupledPeer(robot, 2.0, 0.2, forward_only=True)
    out = fwd.solve(Scene, world, checker, task)
    assert out["exact"] and "forward: " in out["status"] and "reverse: " in out["status"], out["status"]
    path = out["path"]
    steps = [peers._forward(path[k], path[k + 1]) for k in range(len(path) - 1)]
    assert max(steps) < 1e-9 and min(steps) < 0  # backing up the whole way
    assert not world.in_collision(checker.rcm, path).any()


@pytest.mark.slow
def test_decoupled_oracle_drives_then_reaches(cache_dir):
    """The oracle's path: the arm and the base never move at once (reach, drive, reach), the
    path ends on the goal configuration, and every sample is free in python-fcl."""
    _need_ompl()
    from datagen.scenes import generate
    from planner.quality import Checker

    robot = _robot()
    if not list(cache_dir.glob("tasks_*.pkl")):
        runner.run_benchmark(n_tasks=2, n_scenes=1, seed=0, planners="b", cache_dir=cache_dir, progress=False)
    scene = generate(0)
    world = scene.collision_world()
    checker = Checker(robot, world)
    solved = 0
    for task in _tasks(cache_dir):
        out = peers.DecoupledPeer(robot, 3.0, 0.2).solve(scene, world, checker, task)
        if not out["exact"]:
            continue
        solved += 1
        path, q0, q1 = out["path"], task.start_q, task.goal_q
        assert np.array_equal(path[0], q0)
        assert np.allclose(path[-1][[0, 1, *range(3, 9)]], q1[[0, 1, *range(3, 9)]], atol=1e-6)
        d = np.abs(np.diff(path, axis=0))
        base_moves, arm_moves = d[:, :3].max(1) > 1e-12, d[:, 3:].max(1) > 1e-12
        assert base_moves.any() and not (base_moves & arm_moves).any()
        held = path[np.concatenate([[False], base_moves])][:, 3:]  # the arm pose carried while driving
        assert out["carried_arm"] in ("start", "goal", "travel pose") and np.ptp(held, axis=0).max() < 1e-12
        assert not world.in_collision(checker.rcm, path).any()
        step = np.hypot(*np.diff(path[:, :2], axis=0).T)
        assert step.max() <= 2 * peers.DENSE_STEP_M
    assert solved >= 1


def _robot():
    from planner.robot import load_robot

    return load_robot()


def _tasks(cache_dir):
    import pickle

    with open(next(cache_dir.glob("tasks_*.pkl")), "rb") as f:
        return pickle.load(f)["tasks"]


@pytest.mark.slow
def test_peer_path_starts_and_ends_on_the_task(cache_dir):
    _need_ompl()
    from datagen.scenes import generate
    from planner.quality import Checker

    robot = _robot()
    if not list(cache_dir.glob("tasks_*.pkl")):
        runner.run_benchmark(n_tasks=2, n_scenes=1, seed=0, planners="b", cache_dir=cache_dir, progress=False)
    task = _tasks(cache_dir)[0]
    scene = generate(0)
    world = scene.collision_world()
    checker = Checker(robot, world)
    out = peers.OMPLPeer(robot, "rrtconnect", 3.0, 0.2).solve(scene, world, checker, task)
    assert out["exact"], out["status"]
    path, q0, q1 = out["path"], task.start_q, task.goal_q
    assert np.array_equal(path[0], q0)  # bit-exact start, on the start's heading branch
    assert np.allclose(path[-1][[0, 1, *range(3, 9)]], q1[[0, 1, *range(3, 9)]], atol=1e-6)
    assert abs((path[-1, 2] - q1[2] + math.pi) % (2 * math.pi) - math.pi) < 1e-6  # OMPL wraps the heading
    step = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert step.max() <= 2 * peers.DENSE_STEP_M  # interpolated along the Reeds-Shepp curves, not their chords


def test_planner_options_parse_as_toml_and_reject_unknown_keys_in_one_line(capsys):
    import bench_planner

    assert bench_planner._planner_options(["astar_cuspfree_expansions=3000", "astar_switch_penalty = 2.5"]) == {
        "astar_cuspfree_expansions": 3000, "astar_switch_penalty": 2.5}
    for bad in ("astar_cuspfree_expansions", "no_such_key=1", "astar_cuspfree_expansions=-1"):
        with pytest.raises(SystemExit) as e:
            bench_planner.main(["--planner-option", bad, "--no-progress"])
        assert e.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert "error: --planner-option:" in err, err


def test_feasibility_options_are_checked_in_one_line(capsys):
    import bench_planner

    for argv, msg in ((["--feasibility-methods", "rrt"], "--feasibility-methods"), (["--feasibility-methods", "decoupled,decoupled"], "--feasibility-methods"),
                      (["--feasibility-cuspfree"], "--feasibility-cuspfree needs"), (["--feasibility-workers", "0"], "--feasibility-workers")):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            bench_planner.main([*argv, "--no-progress"])
        assert e.value.code == 2
        assert msg in capsys.readouterr().err.strip().splitlines()[-1]


def test_frontend_breakdown_groups_the_expert_by_what_hybrid_astar_returned():
    def rec(reason, cusps, hq, t, defects=()):
        return {"a": {"astar_reason": reason, "astar_cusps": cusps, "high_quality": hq, "time_s": t, "defects": list(defects)}}

    by = report.frontend_breakdown([rec("ok", 0, True, 0.1), rec("ok", 0, False, 0.3, ["collision"]), rec("ok", 1, False, 0.2, ["non_smooth"]),
                                    rec("budget_grid_fallback", 0, False, 0.4, ["collision", "non_smooth"]), {"b": {}}])  # fmt: skip
    assert by["lattice path, no cusp"] == {"tasks": 2, "high_quality": 1, "median_time_s": pytest.approx(0.2), "defects": "collision 1"}
    assert by["lattice path with cusp(s)"]["defects"] == "non_smooth 1"
    assert by["budget spent: grid fallback"]["tasks"] == 1 and set(by) == {"lattice path, no cusp", "lattice path with cusp(s)", "budget spent: grid fallback"}


def test_frontend_breakdown_names_the_last_resorts_after_what_the_first_search_returned():
    def rec(reason, first, hq):
        return {"a": {"astar_reason": reason, "astar_first_reason": first, "astar_cusps": 0, "high_quality": hq, "time_s": 0.5, "defects": []}}

    by = report.frontend_breakdown([rec("ok_tight_cuspfree", "no_path", True), rec("ok_tight_cuspfree", "ok", True),
                                    rec("ok_tight", "budget_grid_fallback", False), rec("ok_long", "no_path", True)])  # fmt: skip
    assert set(by) == {"last resort: cusp-free on the tight box, after no_path", "last resort: cusp-free on the tight box, after a cusp",
                       "last resort: tight box, may reverse, after budget_grid_fallback", "last resort: long search, may reverse, after no_path"}


@pytest.mark.slow
def test_bench_relaxed_counts_every_relaxed_plan_once(cache_dir, tmp_path, capsys):
    """benchmarks/bench_relaxed.py: one relaxed plan per task, each counted under one verdict
    and one relaxation; a bad --planner-option is an argparse error, not a traceback."""
    import json

    import bench_relaxed

    out = tmp_path / "relaxed.json"
    assert bench_relaxed.main(["--tasks", "2", "--scenes", "1", "--cache-dir", str(cache_dir), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["tasks"] == 2 and res["kept"] + res["passes every check"] + res["not meaningful"] == 2
    assert sum(res["by_relaxation"].values()) == 2
    assert "2 relaxed plans (seed 0): " in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        bench_relaxed.main(["--planner-option", "relaxed={no_such_key=1}", "--cache-dir", str(cache_dir)])
    assert e.value.code == 2 and "no_such_key" in capsys.readouterr().err


def test_the_front_end_probe_gives_one_fingerprint_sampled_and_cached(tmp_path, capsys):
    """``benchmarks/bench_frontend.py`` on 2 tasks: the guesses' fingerprint is the same when
    the task set is sampled and when it is read back from the cache, and every task is timed."""
    import re

    import bench_frontend  # benchmarks/ is on the path (top of this file)

    prints = []
    for _ in range(2):
        assert bench_frontend.main(["--tasks", "2", "--scenes", "1", "--cache-dir", str(tmp_path)]) == 0
        prints.append(capsys.readouterr().out)
    assert "(sampled)" in prints[0] and "(cached)" in prints[1]
    found = [re.search(r"front end: [0-9.]+ s over (\d+) tasks.*fingerprint ([0-9a-f]{12})", p) for p in prints]
    assert all(found) and {m.group(1) for m in found} == {"2"}
    assert found[0].group(2) == found[1].group(2)
