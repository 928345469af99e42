"""Imports only point down: rlmm_core < planner < datagen < training.

Checked on the source (``ast``), so a lazy import inside a function counts too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: package -> the project packages it may import
ALLOWED = {"rlmm_core": set(), "planner": {"rlmm_core"}, "datagen": {"rlmm_core", "planner"},
           "training": {"rlmm_core", "planner", "datagen"}}


def _imports(path: Path) -> set[str]:
    tops = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            tops |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            tops.add(node.module.split(".")[0])
    return tops


def test_imports_point_down():
    bad = []
    for pkg, allowed in ALLOWED.items():
        for f in sorted((ROOT / pkg).rglob("*.py")):
            up = (_imports(f) & set(ALLOWED)) - allowed - {pkg}
            if up:
                bad.append(f"{f.relative_to(ROOT)} imports {sorted(up)}")
    assert not bad, "\n".join(bad)


def test_every_package_error_is_a_user_error():
    from datagen.errors import DatagenError
    from planner.errors import PlannerUserError
    from planner.robot import RobotError
    from rlmm_core.errors import UserError
    from training.errors import TrainingError

    for e in (DatagenError, PlannerUserError, RobotError, TrainingError):
        assert issubclass(e, UserError), e
    assert issubclass(RobotError, ValueError)
