"""``datagen scenes``: make procedural scenes, or import a real one, into a scene store.

Each scene is written to ``--out`` (``SceneStore``) with a top-down PNG beside its files
(``<out>/<id>.png``). Everything is built and checked before anything is written, so a bad
input (an empty or unreadable mesh, a point cloud with NaNs, a scene in the wrong units)
stops with one line and leaves ``--out`` as it was.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

NAME = "scenes"
HELP = "make procedural scenes (or import real ones) into a scene store"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, type=Path, help="scene store directory")
    p.add_argument("--count", type=int, default=1, help="number of procedural scenes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="run seed: picks the procedural seeds (default 0)")
    p.add_argument("--split", choices=["train", "unseen"], default="train", help="seed set; the two never overlap")
    p.add_argument("--import", dest="import_path", type=Path, help="import a mesh (OBJ/GLB/PLY/STL) or point cloud (PCD/PLY) instead")
    p.add_argument("--units", choices=["m", "cm", "mm"], default="m", help="units of the imported file")
    p.add_argument("--up", choices=["z", "y"], default="z", help="up axis of the imported file")
    p.add_argument("--name", help="name of the imported scene (default: file stem)")
    p.add_argument("--reconstruction", choices=["auto", "yes", "no"], default="auto",
                   help="mesh is one fused room surface (kept as exact triangles, never decomposed); auto: detect")
    p.add_argument("--crop-radius", type=float, default=None, help="point clouds: keep points within this xy radius of the scanner (m; 0: all; default 5)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-png", action="store_true", help="skip the top-down PNGs")


def run(args: argparse.Namespace) -> int:
    from datagen.errors import DatagenError
    from datagen.scenes.render import render_top_down
    from datagen.scenes.store import SceneStore, scene_seeds

    if args.count < 1:
        raise DatagenError(f"--count must be >= 1, got {args.count}")
    store = SceneStore(args.out)
    if args.import_path is not None:
        from datagen.scenes.config import ImportConfig
        from datagen.scenes.importers import import_any

        extra = {} if args.crop_radius is None else {"crop_radius_m": args.crop_radius}
        cfg = ImportConfig(units=args.units, up=args.up, reconstruction=args.reconstruction, **extra)
        scenes_iter = iter([import_any(args.import_path, cfg, args.name, progress=not args.no_progress)])
        total = 1
    else:
        from datagen.scenes.procedural import generate

        seeds = scene_seeds(args.split, args.count, args.seed)
        scenes_iter = (generate(s) for s in seeds)
        total = len(seeds)
    if total > 1:
        from tqdm import tqdm

        scenes_iter = tqdm(scenes_iter, total=total, desc="scenes", unit="scene")
    written = []
    for scene in scenes_iter:  # each scene is complete before its first byte is written
        store.save(scene)
        if not args.no_png:
            fd, tmp = tempfile.mkstemp(dir=store.root, prefix=".tmp-", suffix=".png")
            os.close(fd)
            render_top_down(scene, Path(tmp))
            os.replace(tmp, store.root / f"{scene.id}.png")
        written.append(scene)
        print(f"{scene.id}: {scene.kind}, {len(scene.furniture)} objects, {len(scene.regions)} regions, "
              f"free floor {scene.floor.free_area_m2():.1f} m^2 -> {store.path(scene.id)}")  # fmt: skip
    return 0
