"""The one strict config loader (``rlmm_core.config``): types, ranges and related fields
checked for every config, one line naming the key and the value on error."""

from __future__ import annotations

import pytest

from datagen.errors import DatagenError
from planner.config import PlannerConfig, from_dict
from planner.errors import PlannerUserError
from planner.tasks import TaskConfig


def _cli_error(capsys, tmp_path, toml: str, out: str = "ds") -> str:
    from datagen.cli import main

    cfg = tmp_path / "p.toml"
    cfg.write_text(toml)
    assert main(["generate", "--config", str(cfg), "--out", str(tmp_path / out)]) == 2
    assert not (tmp_path / out).exists(), "a bad config must fail before anything is written"
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


def test_a_string_for_an_integer_is_one_line_naming_key_and_value(tmp_path, capsys):
    err = _cli_error(capsys, tmp_path, '[planner]\nknots = "24"\n')
    assert "planner.knots = '24'" in err and "integer" in err


@pytest.mark.parametrize("toml, names", [
    ("[tasks]\nmax_attempts = -3\n", "tasks.max_attempts = -3"),
    ("[tasks]\nstart_distance_m = [7, 2]\n", "tasks.start_distance_m = [7.0, 2.0]"),
    ("[generate]\nscenes = 1.5\n", "generate.scenes = 1.5"),
    ("[generate.per_scene]\nil = true\n", "generate.per_scene.il = True"),
    ("[planner.weights]\ngoal = -1\n", "planner.weights.goal = -1.0"),
    ("[scenes.grid]\nesdf_resolution_m = \"fine\"\n", "scenes.grid.esdf_resolution_m = 'fine'"),
    ("[real]\nfiles = [3]\n", "real.files"),
])
def test_every_table_checks_types_and_ranges(tmp_path, capsys, toml, names):
    assert names in _cli_error(capsys, tmp_path, toml)


def test_constructors_check_too():
    with pytest.raises(PlannerUserError, match=r"tasks.start_distance_m = \[7.0, 2.0\]"):
        TaskConfig(start_distance_m=[7, 2], max_attempts=-3)
    with pytest.raises(PlannerUserError, match="tasks.max_attempts = -3"):
        TaskConfig(max_attempts=-3)
    with pytest.raises(PlannerUserError, match="planner.knots = 2.5: expected an integer"):
        PlannerConfig(knots=2.5)
    from datagen.generate.config import GenerateConfig

    with pytest.raises(DatagenError, match=r"generate.workspace_box\[3\] = .1.: expected a number"):
        GenerateConfig(workspace_box=(0, 0, 0, "1", 1, 1))


def test_valid_values_are_normalized():
    cfg = from_dict(PlannerConfig, {"knots": 12, "goal_tolerance_m": 1, "relaxed": {"weight_scale": [0, 1]}})
    assert cfg.knots == 12 and isinstance(cfg.goal_tolerance_m, float) and cfg.relaxed.weight_scale == (0.0, 1.0)
    assert TaskConfig(start_distance_m=[2, 7]).start_distance_m == (2.0, 7.0)


def test_training_configs_use_the_same_loader():
    from training.configs import TrainingConfig
    from training.errors import ConfigError

    with pytest.raises(ConfigError, match=r"cfg.pretrain.batch_size = '8': expected an integer"):
        TrainingConfig.from_dict({"pretrain": {"batch_size": "8"}}, "cfg")
    with pytest.raises(ConfigError, match=r"cfg.model.stage_points\[1\] = 1.5"):
        TrainingConfig.from_dict({"model": {"stage_points": [4, 1.5]}}, "cfg")
