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
    assert not (tmp_path / "plan.png").exists()


@pytest.mark.slow
def test_plan_plans_labels_and_draws(capsys, tmp_path):
    png = tmp_path / "plan.png"
    assert main(["plan", "--scene", "proc-3", "--seed", "0", "--png", str(png), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scene"] == "proc-3" and out["quality"] in ("high", "suboptimal")
    assert "joint_limit_violation_rad" in out["metrics"] and png.stat().st_size > 0
