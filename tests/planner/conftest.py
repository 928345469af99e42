"""Planner fixtures shared by the expert and back-end tests."""

import numpy as np
import pytest

from planner.expert import ExpertPlanner


@pytest.fixture(scope="module")
def planner(robot):
    return ExpertPlanner(robot)


@pytest.fixture(scope="module")
def solved(planner, proc_scene):
    """The first few tasks of the scene, planned in converged mode (deterministic seeds)."""
    out = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        task = planner.make_task(proc_scene, rng, f"t{seed}", seed)
        if task is None:
            continue
        plan = planner.plan(proc_scene, task, "converged", np.random.default_rng(seed))
        out.append((task, plan))
        if sum(p.success for _, p in out) >= 1 and len(out) >= 2:
            break
    return out
