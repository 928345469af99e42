"""``datagen``: make scenes, generate datasets, inspect, validate and merge them."""

from __future__ import annotations

from rlmm_core.cli import main_for

COMMANDS = {
    "scenes": ("datagen.commands.scenes", "make procedural scenes (or import real ones) into a scene store"),
    "generate": ("datagen.commands.generate", "generate a dataset: scenes, tasks, expert plans, rows, shards"),
    "stats": ("datagen.commands.stats", "summarize a dataset: counts, rewards, planner, metrics"),
    "validate": ("datagen.commands.validate", "check a received dataset against its schema, checksums and statistics"),
    "merge": ("datagen.commands.merge", "merge compatible datasets with statistics recomputed from the rows"),
}


def main(argv=None) -> int:
    return main_for("datagen", "make scenes, generate datasets, inspect, validate and merge them", COMMANDS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
