"""One format version: ``datasets/schema/VERSION`` is stamped on every file of a dataset.

The Parquet footers once carried the row schema JSON's own (older) version while the
manifest, stats and MCAP carried VERSION; a reader checking either got a different answer.
"""

from __future__ import annotations

import json

import pyarrow.parquet as pq
from mcap.reader import make_reader

from datagen.dataset.layout import SCHEMA_DIR, read_json


def _footer_version(path) -> str:
    return pq.read_schema(path).metadata[b"format_version"].decode()


def _mcap_versions(path) -> tuple[str, str]:
    with open(path, "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return header.library, meta["dataset"]["format_version"]


def test_every_file_of_a_dataset_states_the_version_file(good_dataset):
    version = (SCHEMA_DIR / "VERSION").read_text().strip()
    man = read_json(good_dataset / "manifest.json")
    assert man["format_version"] == version
    assert read_json(good_dataset / "stats.json")["format_version"] == version
    assert _footer_version(good_dataset / "scenes.parquet") == version
    n = 0
    for split in man["splits"].values():
        for shard in split["shards"]:
            assert _footer_version(good_dataset / shard["parquet"]) == version, shard["parquet"]
            library, meta_version = _mcap_versions(good_dataset / shard["mcap"])
            assert meta_version == version and library.endswith(version), shard["mcap"]
            n += 1
    assert n > 0


def test_schema_files_restate_no_version():
    for name in ("row_schema.json", "scene_schema.json"):
        assert "format_version" not in json.loads((SCHEMA_DIR / name).read_text()), name
