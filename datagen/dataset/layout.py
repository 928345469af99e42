"""Where every file of a dataset lives, and how files get there safely.

The on-disk layout is a set of constants (as LeRobot's ``INFO_PATH``) so that the writer,
the validator, the merger and the loaders agree without talking to each other:

    manifest.json            written last: a directory without it is not a finished dataset
    stats.json               per-feature statistics and the reward normalization
    scenes.parquet           the scene table
    README.md                the dataset card
    data/<split>/shard-00000.parquet
    mcap/<split>/shard-00000.mcap
    scenes/<scene id>/       the geometry of every scene a row names (scene.json + .npz)
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from pathlib import Path

from datagen.errors import DatagenError
from datagen.resources import resource_dir

#: Folder of the format definition files (data files, not a Python package).
SCHEMA_DIR = resource_dir("datasets/schema")
FORMAT_VERSION = (SCHEMA_DIR / "VERSION").read_text().strip()

MANIFEST_PATH = "manifest.json"
STATS_PATH = "stats.json"
SCENES_PATH = "scenes.parquet"
CARD_PATH = "README.md"
DATA_DIR = "data"
MCAP_DIR = "mcap"
#: The scene store the rows were labelled on (``<dataset>/scenes/<scene id>/``, see
#: ``datagen.scenes.store``): geometry travels with the dataset, imported scans included.
SCENE_STORE_DIR = "scenes"
SHARD_NAME = "shard-{index:05d}"
SHARD_RE = re.compile(r"^shard-(\d{5})\.(parquet|mcap)$")

#: Splits in their canonical order (manifest, statistics and merge iterate in this order).
SPLITS = ("il", "rl", "seen", "unseen", "real")


def parquet_path(split: str, index: int) -> str:
    """Relative path of a Parquet shard, e.g. ``data/il/shard-00003.parquet``."""
    return f"{DATA_DIR}/{split}/{SHARD_NAME.format(index=index)}.parquet"


def mcap_path(split: str, index: int) -> str:
    """Relative path of the MCAP that mirrors a Parquet shard."""
    return f"{MCAP_DIR}/{split}/{SHARD_NAME.format(index=index)}.mcap"


def list_shards(root: Path, split: str, kind: str = "parquet") -> list[int]:
    """Shard indices of one split found on disk, sorted (temp files are ignored)."""
    folder = root / (DATA_DIR if kind == "parquet" else MCAP_DIR) / split
    if not folder.is_dir():
        return []
    out = []
    for p in folder.iterdir():
        m = SHARD_RE.match(p.name)
        if m and m.group(2) == kind:
            out.append(int(m.group(1)))
    return sorted(out)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so a reader sees the old file or the new one, never half."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


class atomic_path:
    """Context manager yielding a temp path beside ``path``; on success it is fsynced and
    renamed over ``path`` (``os.replace`` is atomic on POSIX); on error it is removed."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(name)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.tmp.unlink(missing_ok=True)
            return
        with open(self.tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(self.tmp, 0o644)  # mkstemp makes 0600; datasets are meant to be shared
        os.replace(self.tmp, self.path)


def write_json(path: Path, obj) -> None:
    """Atomic, stable (sorted keys, no NaN) JSON: the same content gives the same bytes."""
    atomic_write_bytes(Path(path), (json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n").encode())


def read_json(path: Path) -> dict:
    """Read a JSON file of a dataset; a missing or corrupt file is a one-line DatagenError."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatagenError(f"missing {path.name} in {path.parent} (not a finished dataset?)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatagenError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(obj, dict):
        raise DatagenError(f"{path} must hold a JSON object")
    return obj


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in 1 MiB chunks (shards can be hundreds of MB)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def cleanup_temp_files(root: Path) -> int:
    """Remove temp files a killed writer left behind; returns how many."""
    n = 0
    for p in Path(root).rglob(".*.tmp"):
        p.unlink(missing_ok=True)
        n += 1
    return n
