"""Evaluation plumbing with a fake rollout (the real one executes through planner.control and
scores with planner.quality; tests/training/test_evaluate_executed.py runs it)."""

from __future__ import annotations

import csv
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tests.training.conftest import SyntheticSource, make_batch, tiny_config
from training.evaluate import (EXEC_COLUMNS, evaluate_policy, load_policy, results_table, target_pose_world,
                               time_inference, write_results_csv)
from training.rollout import RolloutResult
from training.normalization import streaming_stats
from training.pretrain import pretrain


def _to_world(start_q, local):  # test-only stand-in for training.data.transforms.local_to_world
    x, y, th = start_q[:, 0, None], start_q[:, 1, None], start_q[:, 2, None]
    c, s = torch.cos(th), torch.sin(th)
    out = local.clone()
    out[..., 0] = x + c * local[..., 0] - s * local[..., 1]
    out[..., 1] = y + s * local[..., 0] + c * local[..., 1]
    out[..., 2] = th + local[..., 2]
    return out


def _fake_metric(row, q):
    """Success iff the chunk ends within 0.5 m of the base goal; 'collision' iff any arm joint > 1."""
    end = q[-1, :2]
    goal = target_pose_world(row["start_q"], row["obs_goal"])[:2, 3]
    return SimpleNamespace(success=np.linalg.norm(end - goal) < 0.5, in_collision=bool((q[:, 3:] > 1).any()),
                           ee_pos_error_m=float(np.linalg.norm(end - goal)),
                           self_collision=False, joint_limit_violated=False,
                           smoothness=float(np.square(np.diff(q, 2, axis=0)).sum()),
                           base_path_length_m=float(np.linalg.norm(np.diff(q[:, :2], axis=0), axis=1).sum()),
                           arm_path_length_rad=float(np.abs(np.diff(q[:, 3:], axis=0)).sum()))


def _fake_rollout(metric):
    """A rollout that "executes" the chunk exactly (no controller) and scores it with ``metric``."""

    def fn(row, q, replan):
        m = metric(row, q)
        track = {"track_pos_mean_m": 0.0, "track_pos_max_m": 0.0, "track_joint_mean_rad": 0.0, "track_joint_max_rad": 0.0}
        return RolloutResult(bool(m.success), [] if m.success else ["goal"], m, q, [q], track, 1.0, 0.0, False,
                             m.smoothness, 0.0, str(row.get("scene_id", "")))

    return fn


@pytest.fixture(scope="module")
def flow_ckpt(tmp_path_factory):
    src = SyntheticSource(n_batches=2, B=8)
    out = tmp_path_factory.mktemp("flow_eval")
    return pretrain(tiny_config(max_steps=5), src, out, action_stats=streaming_stats(src(0)), progress=False,
                    log=lambda s: None)["checkpoint"]


def test_target_pose_world_composes_base_and_goal():
    T = target_pose_world(np.array([1.0, 2.0, math.pi / 2, 0, 0, 0, 0, 0, 0]),
                          np.array([0.5, 0.0, 0.3, 1, 0, 0, 0] + [0.0] * 12))
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.5, 0.3], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


@pytest.mark.slow
def test_evaluate_policy_aggregates_rates_and_means(flow_ckpt):
    policy = load_policy(flow_ckpt)
    batches = [make_batch(8, seed=1), make_batch(8, seed=2)]
    calls = []

    def metric(row, q):
        calls.append((row["scene_id"] if "scene_id" in row else None, q.shape))
        assert np.allclose(q[0], row["start_q"], atol=1e-6)  # anchored first waypoint, in the world
        return _fake_metric(row, q)

    res, per_task = evaluate_policy(policy, batches, _fake_rollout(metric), _to_world, max_tasks=12)
    assert len(per_task) == 12 and res["failures"].get("goal", 0) == sum(not r.success for r in per_task)
    assert res["tasks"] == 12 and len(calls) == 12 and calls[0][1] == (50, 9)
    for key in ("success", "collision", "joint_violation"):
        assert 0 <= res[key] <= 100
    assert res["joint_violation"] == 0
    t = time_inference(policy, batches[0], repeats=2)
    assert 0 < t < 5


def test_table_and_csv_formatting(tmp_path):
    m = {"tasks": 10, "success": 46.0, "collision": 12.0, "joint_violation": 8.0, "smoothness": 0.19,
         "base_m": 5.32, "arm_rad": 7.5}
    results = [{"name": "rlmm_flow", "label": "RLMM-Flow", "splits": {"seen": m, "unseen": m}, "time_s": 0.0213}]
    table = results_table(results, ("seen", "unseen"))
    lines = table.splitlines()
    assert lines[0].startswith("| Method | seen Succ. (%)") and lines[0].endswith("Time (s) |")
    assert lines[2] == "| RLMM-Flow | 46 | 12 | 8 | 0.19 | 5.32 | 7.50 | 46 | 12 | 8 | 0.19 | 5.32 | 7.50 | 0.021 |"
    exec_table = results_table(results, ("seen",), EXEC_COLUMNS, time_col=False)
    assert exec_table.splitlines()[2] == "| RLMM-Flow |" + " - |" * len(EXEC_COLUMNS)  # figures absent: dashes
    path = write_results_csv(results, tmp_path / "r.csv")
    rows = list(csv.DictReader(path.open()))
    assert [r["split"] for r in rows] == ["seen", "unseen"] and float(rows[0]["smoothness"]) == 0.19


def test_wilson_interval_known_values():
    from training.rollout import wilson_interval

    lo, hi = wilson_interval(0, 30)
    assert lo == 0.0 and abs(hi - 100 * 1.959964**2 / (30 + 1.959964**2)) < 1e-9  # closed form at k = 0: 11.35 %
    lo, hi = wilson_interval(15, 30)
    assert abs((lo + hi) / 2 - 50) < 1e-9 and 33.1 < lo < 33.2 and 66.8 < hi < 66.9  # textbook [33.15, 66.85]
    lo, hi = wilson_interval(30, 30)
    assert hi == 100.0 and 88 < lo < 89


def test_paired_difference_and_comparison_table():
    from types import SimpleNamespace

    from training.evaluate import comparison_table, paired_success_difference

    same = [True, False] * 10
    assert paired_success_difference(same, same) == (0.0, 0.0, 0.0)
    d, lo, hi = paired_success_difference([True] * 20, [False] * 20)
    assert (d, lo, hi) == (100.0, 100.0, 100.0)
    d, lo, hi = paired_success_difference([True] * 3 + [False] * 17, [False] * 20)
    assert d == 15.0 and lo >= 0.0 and hi <= 35.0 and lo < d < hi

    def rs(flags):
        return [SimpleNamespace(success=f, episode_id=f"e{i}") for i, f in enumerate(flags)]

    per_task = {("base_flow", "seen"): rs([False] * 10), ("rlmm_flow", "seen"): rs([True] * 5 + [False] * 5)}
    table = comparison_table(per_task, {"base_flow": "Base Flow", "rlmm_flow": "RLMM-Flow"}, ("seen",))
    assert "| Base Flow | seen | 10 | 0 [0, 28] | - |" in table
    assert "| RLMM-Flow | seen | 10 | 50 [24, 76] | +50 [" in table
    assert comparison_table({("rlmm_flow", "seen"): rs([True])}, {}, ("seen",)) == ""  # no reference: no table


def test_checkpoints_that_share_a_name_get_distinct_rows_and_the_first_stays_the_reference():
    from training.commands.evaluate import distinct_names
    from training.evaluate import Policy

    pols = [Policy("expert", "Expert (dataset)", None), Policy("base_flow", "Base Flow", None),
            Policy("base_flow", "Base Flow", None), Policy("awr", "Action-space AWR", None)]
    out = distinct_names(pols, [None, "/r/run/flow.pt", "/r/run/flow_best.pt", "/r/post/awr.pt"])
    assert [p.name for p in out] == ["expert", "base_flow", "base_flow:run/flow_best", "awr"]
    assert out[2].label == "Base Flow (run/flow_best)"
