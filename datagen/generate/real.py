"""Imported real maps in a generate run: the scenes of the ``real`` evaluation split.

The paper's third evaluation (Appendix B) runs zero-shot in real point-cloud maps. Here a
run takes such maps (``[real] files`` of the pipeline, or ``datagen generate --real``),
imports each once into the run's scene store with the pipeline's ``[real.import]``
settings (``datagen.scenes.importers``: the same code as ``datagen scenes --import``), and
gives them to the ``real`` stream only, so they never reach ``il``, ``rl`` or ``seen``. A
map is keyed by its sha256 in the scene table: a resumed run re-imports nothing, and
another file under the same name is another scene. Imported scenes cannot be regenerated
from a seed the way procedural ones are, so workers load them from the store (a missing
one is an error, not a silently different scene).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from datagen.dataset.layout import write_json
from datagen.generate.config import Pipeline
from datagen.generate.units import SceneRef

REAL_KEY_PREFIX = "real:"


def import_real_scenes(pipeline: Pipeline, store, table: dict, table_path: Path, entry: Callable[[object], dict],
                       progress: bool = False) -> list[SceneRef]:
    """Import (or find) every real map of ``pipeline``; returns their refs, in file order."""
    from datagen.scenes.importers import import_any

    cfg = pipeline.real.scene_import_config()
    refs = []
    for i, src in enumerate(pipeline.real.sources()):
        key = REAL_KEY_PREFIX + src["sha256"]
        if key not in table or table[key]["scene_id"] not in store:
            scene = import_any(Path(src["path"]), cfg, progress=progress)
            scene.params["sha256"] = src["sha256"]
            store.save(scene)
            table[key] = dict(entry(scene), source=src["name"], sha256=src["sha256"])
            write_json(table_path, table)
        refs.append(SceneRef(i, table[key]["scene_id"], -1, "real"))
    return refs


def table_order(key: str) -> tuple[int, int, str]:
    """Scene-table keys in a fixed order: procedural seeds by value, then real maps."""
    return (1, 0, key) if key.startswith(REAL_KEY_PREFIX) else (0, int(key), "")
