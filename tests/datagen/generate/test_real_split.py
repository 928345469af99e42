"""The ``real`` split: imported maps from the pipeline TOML or ``--real``, tasks only there,
geometry in the dataset's scene store, ``validate`` passing (synthetic planner: seconds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datagen.cli import main as datagen_main
from datagen.dataset.layout import read_json
from datagen.dataset.validate import validate
from datagen.generate import generate, load_pipeline
from datagen.scenes.store import SceneStore
from datagen.scenes.variants import lidar_points, write_pcd
from tests.datagen.scenes.test_real_maps import _furnished_room

pytestmark = pytest.mark.slow  # generates a dataset with an imported scan (about 10 s of setup under load)

SYNTH = """
[generate]
scenes = 1
unseen_scenes = 1
batch_size = 2
workers = 1
planner = "tests.datagen.generate.synthetic_planner:SyntheticPlanner"
labeller = "tests.datagen.generate.synthetic_planner:label"
[generate.per_scene]
il = 2
rl = 2
seen = 1
unseen = 1
real = 3
"""


@pytest.fixture(scope="module")
def scan(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("maps")
    pts = lidar_points(_furnished_room(), [(-1.0, -1.0, 1.0), (1.0, 0.5, 1.0)], azimuths=540)
    return write_pcd(d / "office.pcd", pts - [0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, scan) -> Path:
    tmp = tmp_path_factory.mktemp("real")
    toml = tmp / "synth.toml"
    toml.write_text(SYNTH + f'[real]\nfiles = ["{scan.name}"]\n')  # relative: resolved beside the TOML
    (tmp / scan.name).write_bytes(scan.read_bytes())
    generate(load_pipeline(toml), tmp / "ds", progress=False)
    return tmp / "ds"


def _split(root: Path, split: str) -> pa.Table:
    return pa.concat_tables([pq.read_table(p) for p in sorted((root / "data" / split).glob("*.parquet"))])


def test_real_rows_live_in_the_imported_map_only(dataset):
    real = _split(dataset, "real")
    assert real.num_rows == 3 and set(real.column("split").to_pylist()) == {"real"}
    assert set(real.column("scene_id").to_pylist()) == {"pcd-office"}
    for s in ("il", "rl", "seen", "unseen"):
        assert "pcd-office" not in set(_split(dataset, s).column("scene_id").to_pylist())
    assert real.schema.names == _split(dataset, "seen").schema.names  # the same columns as every split
    m = read_json(dataset / "manifest.json")
    assert m["splits"]["real"]["rows"] == 3 and m["seeds"]["real_scenes"][0]["source"] == "office.pcd"
    assert m["config"]["real"]["maps"][0]["sha256"] == m["seeds"]["real_scenes"][0]["sha256"]


def test_real_scene_geometry_travels_and_validates(dataset):
    s = SceneStore(dataset / "scenes").load("pcd-office")
    assert s.kind == "pointcloud" and s.boxes is not None and len(s.regions) > 0
    assert "level" in s.params and s.params["sha256"]
    checks = validate(dataset)
    assert all(c.ok for c in checks), [(c.name, c.problems) for c in checks if not c.ok]
    assert "real" in (dataset / "README.md").read_text()


def test_cli_real_overrides_and_missing_map_is_one_line(tmp_path, capsys, scan):
    toml = tmp_path / "synth.toml"
    toml.write_text(SYNTH)
    rc = datagen_main(["generate", "--config", str(toml), "--out", str(tmp_path / "ds"), "--real", str(tmp_path / "nope.pcd"),
                       "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "no such file" in err
    assert not (tmp_path / "ds").exists() and not (tmp_path / "ds.work").exists()
    pipe = load_pipeline(toml).with_real([str(scan)])
    assert pipe.generate.totals(1)["real"] == 3 and pipe.identity()["real"]["maps"][0]["name"] == "office.pcd"
    assert "real" not in load_pipeline(toml).identity()  # no maps: identity as before real maps existed
    assert np.isfinite(pipe.generate.quota("real"))


def test_training_evaluate_reports_the_real_split(dataset, tmp_path):
    """The real split's chunks are executed in the imported map's geometry and reported in the
    paper's Table 2 layout beside seen / unseen (whatever the synthetic planner's success)."""
    import csv

    from training.cli import main as training_main

    out = tmp_path / "eval"
    assert training_main(["evaluate", str(dataset), "--out", str(out)]) == 0
    text = (out / "results.md").read_text()
    assert "## Table 1 layout" in text and "## Table 2 layout (real maps)" in text and "| real Succ. (%)" in text
    rows = [r for r in csv.DictReader((out / "rollouts.csv").open()) if r["split"] == "real"]
    assert len(rows) == 3 and {r["scene_id"] for r in rows} == {"pcd-office"}
