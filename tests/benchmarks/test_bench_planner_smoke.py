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
def test_benchmark_core_a_b(cache_dir):
    res = runner.run_benchmark(n_tasks=2, n_scenes=1, seed=0, planners="ab", cache_dir=cache_dir, progress=False)
    assert not res["meta"]["task_set"]["cached"]
    _check_summary(res, "ab")
    # the task set is cached: a rerun does not resample it and sees the same tasks
    res2 = runner.run_benchmark(n_tasks=2, n_scenes=1, seed=0, planners="b", cache_dir=cache_dir, progress=False)
    assert res2["meta"]["task_set"]["cached"]
    assert [r["task_id"] for r in res2["records"]] == [r["task_id"] for r in res["records"]]
    assert all("feasible" not in r for r in res["records"])  # no feasibility run: no denominator claimed


@pytest.mark.slow
def test_ompl_peers_and_feasibility(cache_dir, monkeypatch):
    _need_ompl()
    res = runner.run_benchmark(n_tasks=2, n_scenes=1, seed=0, planners="acd", cache_dir=cache_dir, progress=False,
                               ompl_time_s=0.5, ompl_simplify_s=0.2, bit_times=(0.3, 0.6), feasibility_time_s=0.3)  # fmt: skip
    _check_summary(res, "acd")
    for r in res["records"]:
        assert isinstance(r["feasible"], bool) and "status" in r["feasibility"]
        assert r["feasible"] == (r["feasibility"]["feasible"] or r["c"]["success"] or r["d"]["success"])
        for p in "cd":
            x = r[p]
            assert x["plan_s"] > 0 and x["time_s"] == pytest.approx(x["plan_s"] + x["simplify_s"])
            assert x["state_checks"] > 0  # the fcl validity checker was called
            if x["returned"]:
                assert "collision" not in x["dense_defects"] and "slip" not in x["dense_defects"]  # same fcl world; RS never slips
    # the verdicts are cached per task: a second run reads them instead of planning again
    def no_planning(*a, **k):
        raise AssertionError("feasibility planned again instead of reading its cache")

    monkeypatch.setattr(peers.OMPLPeer, "solve", no_planning)
    feas = runner.feasibility(_robot(), _tasks(cache_dir), 0.3, 0, cache_dir, runner.feasibility_key(2, 1, 0), False)
    assert {k: v["feasible"] for k, v in feas.items()} == {r["task_id"]: r["feasibility"]["feasible"] for r in res["records"]}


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


def test_frontend_breakdown_groups_the_expert_by_what_hybrid_astar_returned():
    def rec(reason, cusps, hq, t, defects=()):
        return {"a": {"astar_reason": reason, "astar_cusps": cusps, "high_quality": hq, "time_s": t, "defects": list(defects)}}

    by = report.frontend_breakdown([rec("ok", 0, True, 0.1), rec("ok", 0, False, 0.3, ["collision"]), rec("ok", 1, False, 0.2, ["non_smooth"]),
                                    rec("budget_grid_fallback", 0, False, 0.4, ["collision", "non_smooth"]), {"b": {}}])  # fmt: skip
    assert by["lattice path, no cusp"] == {"tasks": 2, "high_quality": 1, "median_time_s": pytest.approx(0.2), "defects": "collision 1"}
    assert by["lattice path with cusp(s)"]["defects"] == "non_smooth 1"
    assert by["budget spent: grid fallback"]["tasks"] == 1 and set(by) == {"lattice path, no cusp", "lattice path with cusp(s)", "budget spent: grid fallback"}
