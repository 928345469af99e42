"""Shared fixtures: the robot, the repository root, the real scenes, a small procedural scene."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent

#: files whose tests run longest (the overfit check ~3.5 min, the Ray clusters and the
#: watchdog tests ~1.5 min each): pytest-xdist hands out files in collection order, so these
#: go first, one per worker, and the short files fill in around them instead of trailing
#: behind a long file that started last (``pytest -q`` runs on two workers: pyproject.toml)
RUN_FIRST = ("tests/training/test_overfit.py", "tests/datagen/generate/test_ray.py", "tests/datagen/generate/test_faults.py",
             "tests/datagen/dataset/test_merge_and_writer.py", "tests/benchmarks/test_bench_planner_smoke.py")


def pytest_collection_modifyitems(config, items):
    rank = {f: i for i, f in enumerate(RUN_FIRST)}
    items.sort(key=lambda it: rank.get(it.nodeid.split("::", 1)[0], len(rank)))  # stable: the rest keep their order


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_scenes_dir() -> Path:
    """``../shared/scenes`` beside the repository; tests using it skip where it is absent."""
    d = REPO_ROOT.parent / "shared" / "scenes"
    if not d.is_dir():
        pytest.skip(f"real scenes not available: {d} does not exist (CI places shared/ beside the repo)")
    return d


@pytest.fixture(scope="session")
def robot():
    from planner.robot import load_robot

    return load_robot(require_spheres=False)


@pytest.fixture(scope="session")
def robot_collision(robot):
    from planner.world.collision import RobotCollisionModel

    return RobotCollisionModel(robot)


@pytest.fixture(scope="session")
def proc_scene():
    """A procedural scene (seed 3), built once per session."""
    from datagen.scenes import generate

    return generate(3)
