"""Scene store: a scene saved once, loaded by id; disjoint train / unseen seeds.

Layout: ``<store>/<scene id>/`` with ``scene.json`` (description), ``pieces.npz`` (convex
pieces; voxel boxes and points for scans; the exact triangles ``mesh_vertices`` /
``mesh_faces`` of a room reconstruction), ``esdf.npz`` and ``floor.npz``. Saving writes a
temporary directory beside the target and renames it into place, so a reader (or a run
killed mid-save) never sees half a scene. The ``.npz`` files are written with a fixed zip
timestamp, so the same scene gives the same bytes (``np.savez`` stamps the clock).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from datagen.errors import DatagenError
from planner.world.esdf import ESDF
from planner.world.floor import FloorGrid

from .pieces import ConvexPieces
from .scene import Furniture, Region, Scene

FORMAT_VERSION = 1
SCENE_JSON, PIECES_NPZ, ESDF_NPZ, FLOOR_NPZ = "scene.json", "pieces.npz", "esdf.npz", "floor.npz"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
#: seeds of the two splits never meet: train seeds are even, unseen seeds odd.
SPLITS = ("train", "unseen")


def scene_seeds(split: str, count: int, run_seed: int = 0) -> list[int]:
    """``count`` procedural seeds for ``split``; "train" and "unseen" are disjoint for any
    ``run_seed`` (train seeds even, unseen odd), and each list is a prefix of a longer one."""
    if split not in SPLITS:
        raise DatagenError(f"split must be one of {SPLITS}, got {split!r}")
    if count < 0:
        raise DatagenError(f"count must be >= 0, got {count}")
    base = 1_000_000 * int(run_seed)
    parity = SPLITS.index(split)
    return [base + 2 * i + parity for i in range(count)]


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Deterministic, compressed ``.npz`` (readable by ``np.load``)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue())


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


class SceneStore:
    """A directory of saved scenes (see the module docstring)."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)

    def ids(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith(".") and (p / SCENE_JSON).exists())

    def path(self, scene_id: str) -> Path:
        return self.root / scene_id

    def __contains__(self, scene_id: str) -> bool:
        return (self.path(scene_id) / SCENE_JSON).exists()

    def save(self, scene: Scene) -> Path:
        """Write ``scene`` atomically (replacing an existing one of the same id)."""
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{scene.id}-", dir=self.root))
        try:
            write_scene_files(scene, tmp)
            final = self.path(scene.id)
            if final.exists():
                old = Path(tempfile.mkdtemp(prefix=f".old-{scene.id}-", dir=self.root))
                os.replace(final, old / "s")
                os.replace(tmp, final)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, final)
            return final
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

    def load(self, scene_id: str) -> Scene:
        d = self.path(scene_id)
        if not (d / SCENE_JSON).exists():
            raise DatagenError(f"scene {scene_id!r} is not in {self.root} (have {len(self.ids())} scenes)")
        return read_scene_files(d)


def write_scene_files(scene: Scene, d: Path) -> None:
    desc = {"format_version": FORMAT_VERSION, **scene.description()}
    (d / SCENE_JSON).write_text(json.dumps(desc, indent=1, sort_keys=True) + "\n")
    pieces = scene.pieces.to_arrays()
    if scene.boxes is not None:
        pieces["boxes"] = np.asarray(scene.boxes, dtype=np.float64)
    if scene.points is not None:
        pieces["points"] = np.asarray(scene.points, dtype=np.float32)
    if scene.mesh is not None:
        pieces["mesh_vertices"] = np.asarray(scene.mesh[0], dtype=np.float64)
        pieces["mesh_faces"] = np.asarray(scene.mesh[1], dtype=np.int32)
    write_npz(d / PIECES_NPZ, pieces)
    e = scene.esdf
    write_npz(d / ESDF_NPZ, {"origin": e.origin, "resolution": np.array(e.resolution), "values": e.values.astype(np.float32)})
    write_npz(d / FLOOR_NPZ, scene.floor.to_arrays())


def read_scene_files(d: Path) -> Scene:
    try:
        desc = json.loads((d / SCENE_JSON).read_text())
        if desc.get("format_version") != FORMAT_VERSION:
            raise DatagenError(f"{d}: scene format {desc.get('format_version')} is not {FORMAT_VERSION}")
        p = _read_npz(d / PIECES_NPZ)
        e = _read_npz(d / ESDF_NPZ)
        f = _read_npz(d / FLOOR_NPZ)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as err:
        raise DatagenError(f"{d}: damaged scene ({type(err).__name__}: {err})") from None
    points = p.pop("points", None)
    mesh_v, mesh_f = p.pop("mesh_vertices", None), p.pop("mesh_faces", None)
    return Scene(
        id=desc["id"],
        kind=desc["kind"],
        seed=desc["seed"],
        params=desc["params"],
        bounds=np.asarray(desc["bounds"]),
        pieces=ConvexPieces.from_arrays(p),
        esdf=ESDF(e["origin"], float(e["resolution"]), e["values"].astype(np.float64)),
        floor=FloorGrid.from_arrays(f),
        regions=[Region.from_dict(r) for r in desc["regions"]],
        furniture=[Furniture.from_dict(x) for x in desc["furniture"]],
        rooms=desc["rooms"],
        boxes=p.get("boxes"),
        points=None if points is None else points.astype(np.float64),
        mesh=None if mesh_v is None else (mesh_v, mesh_f),
    )
