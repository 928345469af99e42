"""``planner``: the robot model check and single-task planning."""

from __future__ import annotations

from rlmm_core.cli import main_for

#: name -> (module, help). ``plan`` lives in ``datagen.commands`` beside the scenes it loads
#: (procedural ids, scene stores): the planner package imports nothing above it, and this
#: table names the module by string, imported only when the command runs.
COMMANDS = {
    "robot": ("planner.commands.robot", "print the robot summary; --check verifies FK and spheres; --fit-spheres refits"),
    "plan": ("datagen.commands.plan", "plan one task in one scene and draw it"),
}


def main(argv=None) -> int:
    return main_for("planner", "REMANI-style whole-body planner for the Z1 on a Tracer base", COMMANDS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
