"""Tiny synthetic datasets (N = 96 points) for the dataset-tool tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from datagen.dataset.manifest import robot_info_from_file
from datagen.dataset.mcap_writer import SphereModel
from datagen.dataset.synthetic import make_synthetic_rows, synthetic_scenes, write_synthetic_scene_store
from datagen.dataset.writer import DatasetWriter, WriteOptions
from planner.robot import load_robot

ROBOT_FILE = Path(__file__).resolve().parents[3] / "planner" / "robots" / "z1_tracer.toml"
DIMS = {"N": 96}
SIZES = {"il": 12, "rl": 16, "seen": 4, "unseen": 4}
SCENES = synthetic_scenes(2) + synthetic_scenes(1, "unseen")


def split_rows(seed: int, prefix: str = "", sizes: dict = SIZES) -> dict[str, list[dict]]:
    rng = np.random.default_rng(seed)
    return {s: make_synthetic_rows(n, s, rng, dims=DIMS, id_prefix=prefix,
                                   scene_ids=["unseen-000"] if s == "unseen" else ["room-000", "room-001"])
            for s, n in sizes.items()}


def write_dataset(root: Path, shards: list[dict[str, list[dict]]], config: dict | None = None) -> dict:
    """One shard per entry of ``shards`` for each split; returns the manifest."""
    w = DatasetWriter(root, config or {"seed": 0}, robot_info_from_file(ROBOT_FILE), SCENES, dims=DIMS,
                      seeds={"base": 0}, spheres=SphereModel.from_robot(load_robot(ROBOT_FILE)),
                      options=WriteOptions(row_group_rows=4))
    for k, rows in enumerate(shards):
        for split, r in rows.items():
            w.write_shard(split, k, r)
    write_synthetic_scene_store(root, SCENES)
    return w.finalize()


@pytest.fixture(scope="session")
def good_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("good") / "ds"
    rows = split_rows(0)
    half = {s: r[: len(r) // 2] for s, r in rows.items()}
    rest = {s: r[len(r) // 2:] for s, r in rows.items()}
    write_dataset(root, [half, rest])
    return root


@pytest.fixture
def dataset_copy(good_dataset, tmp_path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(good_dataset, dst)
    return dst
