"""The ``planner`` CLI: ``planner robot`` and ``planner plan`` through ``main``, mistakes as
one line and exit 2."""

from __future__ import annotations

import json

import pytest

from planner.cli import main


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("planner "), err
    return err


def test_robot_prints_the_summary(capsys):
    assert main(["robot"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("robot z1_tracer v") and "spheres" in out


def test_robot_mistakes_are_one_line(capsys, tmp_path):
    assert "--configs must be >= 1" in _one_line_error(capsys, ["robot", "--configs", "0"])
    assert "not found" in _one_line_error(capsys, ["robot", "--robot", str(tmp_path / "none.toml")])
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[arm\n")
    assert "not valid TOML" in _one_line_error(capsys, ["robot", "--robot", str(bad)])


def test_plan_mistakes_are_one_line(capsys, tmp_path):
    assert "use proc-<seed>" in _one_line_error(capsys, ["plan", "--scene", "kitchen"])
    assert "is not a directory" in _one_line_error(capsys, ["plan", "--store", str(tmp_path / "none")])
    assert "no pipeline file" in _one_line_error(capsys, ["plan", "--config", str(tmp_path / "none.toml")])
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner]\nknots = 3\n")
    assert "knots must be >= 6" in _one_line_error(capsys, ["plan", "--config", str(bad)])
    bad.write_text("[planner]\napproach_knots = 30\n")
    assert "approach_knots must be in [1, knots - 3]" in _one_line_error(capsys, ["plan", "--config", str(bad)])
    assert not (tmp_path / "plan.png").exists()


@pytest.mark.slow
def test_plan_plans_labels_and_draws(capsys, tmp_path):
    png = tmp_path / "plan.png"
    assert main(["plan", "--scene", "proc-3", "--seed", "0", "--png", str(png), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scene"] == "proc-3" and out["quality"] in ("high", "suboptimal")
    assert "joint_limit_violation_rad" in out["metrics"] and png.stat().st_size > 0


@pytest.mark.slow
def test_plan_labels_the_chunk_and_repairs_as_the_generator_does(capsys, tmp_path, repo_root):
    """With a pipeline whose [planner.repair] is on, ``plan`` runs the ladder on the stored
    chunk's label, as ``datagen generate`` does. proc-11 seed 2 is a task whose first plan the
    label rejects (a collision), so the ladder must have started; it either ends on an accepted
    plan or has tried every step it was given."""
    cfg = tmp_path / "repair.toml"
    cfg.write_text((repo_root / "pipelines" / "tiny.toml").read_text() + "\n[planner.repair]\nattempts = 3\ntime_budget_s = 60.0\n")
    assert main(["plan", "--scene", "proc-11", "--seed", "2", "--config", str(cfg), "--png", str(tmp_path / "p.png"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["config"] == "repair" and out["repair"][:1] == ["plan"], out["repair"]
    assert (out["quality"] == "high" and not out["defects"]) or len(out["repair"]) == 1 + 3, out
