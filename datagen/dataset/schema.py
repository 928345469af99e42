"""The row schema, read from ``datasets/schema/row_schema.json`` (the one definition).

Tensors are nested fixed-size lists (``[N, 3]`` float32 is
``fixed_size_list<fixed_size_list<float32, 3>, N>``) with the shape, unit and meaning in
the field metadata: pyarrow, Polars and Hugging Face ``datasets`` read them back as
fixed-shape arrays and DuckDB as nested lists, with no code of ours.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Iterable

import numpy as np
import pyarrow as pa

from datagen.dataset.layout import FORMAT_VERSION, SCHEMA_DIR
from datagen.errors import DatagenError

_SCALARS = {
    "float32": (pa.float32(), np.float32),
    "float64": (pa.float64(), np.float64),
    "int32": (pa.int32(), np.int32),
    "int64": (pa.int64(), np.int64),
    "uint8": (pa.uint8(), np.uint8),
    "bool": (pa.bool_(), np.bool_),
}


@dataclass(frozen=True)
class Column:
    """One column of a table as the schema file states it (shape may name dims: "N")."""

    name: str
    dtype: str
    shape: tuple
    unit: str
    description: str
    group: str
    enum: tuple | None = None
    channel_stats: bool = False
    extra: dict = field(default_factory=dict, compare=False)

    def concrete_shape(self, dims: dict[str, int]) -> tuple[int, ...]:
        return tuple(int(dims[d]) if isinstance(d, str) else int(d) for d in self.shape)

    @property
    def is_numeric(self) -> bool:
        return self.dtype in _SCALARS

    @property
    def numpy_dtype(self):
        return _SCALARS[self.dtype][1]

    def arrow_type(self, dims: dict[str, int]) -> pa.DataType:
        if self.dtype == "string":
            return pa.string()
        if self.dtype == "list<string>":
            return pa.list_(pa.string())
        if self.dtype == "list<float64[7]>":
            return pa.list_(pa.list_(pa.float64(), 7))
        t = _SCALARS[self.dtype][0]
        for d in reversed(self.concrete_shape(dims)):
            t = pa.list_(t, d)
        return t

    def arrow_field(self, dims: dict[str, int]) -> pa.Field:
        meta = {"unit": self.unit, "description": self.description, "group": self.group}
        if self.shape:
            meta["shape"] = json.dumps(list(self.concrete_shape(dims)))
        if self.enum:
            meta["enum"] = json.dumps(list(self.enum))
        return pa.field(self.name, self.arrow_type(dims), nullable=False, metadata=meta)


@dataclass(frozen=True)
class TableSchema:
    """All columns of one table file plus the schema file's own header.

    ``format_version`` is ``datasets/schema/VERSION`` (the files hold no version of their own),
    so every Parquet footer carries the same version as the manifest, stats and MCAP.
    """

    format_version: str
    columns: tuple[Column, ...]
    header: dict

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    def column(self, name: str) -> Column:
        for c in self.columns:
            if c.name == name:
                return c
        raise KeyError(name)

    def default_dims(self) -> dict[str, int]:
        return {k: int(v["default"]) for k, v in self.header.get("dims", {}).items()}

    def arrow_schema(self, dims: dict[str, int] | None = None) -> pa.Schema:
        dims = dims or self.default_dims()
        meta = {"format_version": self.format_version, "dims": json.dumps(dims, sort_keys=True)}
        return pa.schema([c.arrow_field(dims) for c in self.columns], metadata=meta)


def _load(file: str) -> TableSchema:
    doc = json.loads((SCHEMA_DIR / file).read_text())
    keys = {"name", "dtype", "shape", "unit", "description", "group", "enum", "channel_stats"}
    cols = tuple(
        Column(
            name=c["name"], dtype=c["dtype"], shape=tuple(c["shape"]), unit=c["unit"],
            description=c["description"], group=c["group"],
            enum=tuple(c["enum"]) if "enum" in c else None, channel_stats=bool(c.get("channel_stats", False)),
            extra={k: v for k, v in c.items() if k not in keys},
        )
        for c in doc["columns"]
    )
    return TableSchema(FORMAT_VERSION, cols, {k: v for k, v in doc.items() if k != "columns"})


@lru_cache(maxsize=None)
def row_schema() -> TableSchema:
    """The row schema (``row_schema.json``)."""
    return _load("row_schema.json")


def metric_columns(numeric_only: bool = False) -> list[str]:
    """The row schema's ``metrics`` group (Appendix B), in schema order: the one list the row
    builder, ``datagen stats`` and the readers use. ``numeric_only`` drops the flags."""
    return [c.name for c in row_schema().columns if c.group == "metrics" and not (numeric_only and c.dtype == "bool")]


@lru_cache(maxsize=None)
def scene_schema() -> TableSchema:
    """The scene-table schema (``scene_schema.json``)."""
    return _load("scene_schema.json")


# ----------------------------------------------------------------------------- arrays <-> arrow
def tensor_to_arrow(values: np.ndarray, col: Column, dims: dict[str, int]) -> pa.Array:
    """[R, *shape] numpy -> nested fixed-size list array (zero-copy for contiguous input)."""
    shape = col.concrete_shape(dims)
    arr = np.ascontiguousarray(values, dtype=col.numpy_dtype)
    if arr.shape[1:] != shape:
        raise DatagenError(f"column {col.name}: shape {list(arr.shape[1:])} per row, schema says {list(shape)}")
    out: pa.Array = pa.array(arr.reshape(-1), type=_SCALARS[col.dtype][0])
    for d in reversed(shape):
        out = pa.FixedSizeListArray.from_arrays(out, d)
    return out


def column_to_numpy(array: pa.Array | pa.ChunkedArray, col: Column, dims: dict[str, int]) -> np.ndarray:
    """Arrow column (any chunking) -> [R, *shape] numpy with the schema's dtype."""
    if isinstance(array, pa.ChunkedArray):
        array = array.combine_chunks() if array.num_chunks != 1 else array.chunk(0)
    shape = col.concrete_shape(dims)
    flat = array
    for _ in shape:
        flat = flat.flatten()
    if col.dtype == "bool":
        vals = flat.to_numpy(zero_copy_only=False).astype(np.bool_)
    else:
        vals = flat.to_numpy(zero_copy_only=False)
    if vals.size != len(array) * int(np.prod(shape, dtype=np.int64)):
        raise DatagenError(f"column {col.name}: {vals.size} values for {len(array)} rows of shape {list(shape)}")
    return vals.reshape((len(array),) + shape)


def rows_to_table(rows: Iterable[dict[str, Any]], dims: dict[str, int], schema: TableSchema | None = None) -> pa.Table:
    """Python dicts of numpy arrays / scalars -> a table of exactly the schema.

    Checks the keys, shapes, enums and that floats are finite, so that a bad row fails at
    write time with the column named, not when another team trains on it.
    """
    schema = schema or row_schema()
    rows = list(rows)
    names = set(schema.names)
    for i, r in enumerate(rows):
        keys = set(r)
        if keys != names:
            missing, extra = sorted(names - keys), sorted(keys - names)
            raise DatagenError(f"row {i}: missing columns {missing}, unknown columns {extra}")
    arrays = []
    for col in schema.columns:
        vals = [r[col.name] for r in rows]
        if col.is_numeric:
            try:
                stacked = np.stack([np.asarray(v) for v in vals]) if vals else np.zeros((0,) + col.concrete_shape(dims))
            except ValueError as e:
                raise DatagenError(f"column {col.name}: rows of different shapes ({e})") from None
            if col.dtype.startswith("float") and not np.all(np.isfinite(stacked)):
                raise DatagenError(f"column {col.name}: non-finite value in row {int(np.argwhere(~np.isfinite(stacked.reshape(len(vals), -1)))[0, 0])}")
            if col.shape:
                arrays.append(tensor_to_arrow(stacked, col, dims))
            else:
                if stacked.ndim != 1:
                    raise DatagenError(f"column {col.name}: expected a scalar per row, got shape {list(stacked.shape[1:])}")
                arrays.append(pa.array(stacked.astype(col.numpy_dtype), type=_SCALARS[col.dtype][0]))
        else:
            if col.dtype == "list<float64[7]>":
                vals = [np.asarray(v, dtype=np.float64).reshape(-1, 7).tolist() for v in vals]
            elif col.dtype == "list<string>":
                vals = [list(v) for v in vals]
            arrays.append(pa.array(vals, type=col.arrow_type(dims)))
            bad = _enum_violation(col, vals)
            if bad is not None:
                raise DatagenError(f"column {col.name}: value {bad!r} not in {list(col.enum)}")
    return pa.Table.from_arrays(arrays, schema=schema.arrow_schema(dims))


def _enum_violation(col: Column, vals: list) -> Any:
    if not col.enum:
        return None
    allowed = set(col.enum)
    for v in vals:
        for item in v if isinstance(v, list) else [v]:
            if item not in allowed:
                return item
    return None


def table_problems(table: pa.Table, dims: dict[str, int], schema: TableSchema | None = None) -> list[str]:
    """What differs between a table read from disk and the schema (names, types, shape
    metadata, enums); an empty list means it conforms."""
    schema = schema or row_schema()
    problems = []
    got = {f.name: f for f in table.schema}
    for col in schema.columns:
        f = got.get(col.name)
        if f is None:
            problems.append(f"missing column {col.name}")
            continue
        want = col.arrow_type(dims)
        if f.type != want:
            got_shape = _fixed_shape(f.type)
            if col.shape and got_shape and got_shape != list(col.concrete_shape(dims)):
                problems.append(f"column {col.name}: shape {got_shape}, schema says {list(col.concrete_shape(dims))}")
            else:
                problems.append(f"column {col.name}: type {f.type}, schema says {want}")
            continue
        if col.shape:
            meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            if meta.get("shape") != json.dumps(list(col.concrete_shape(dims))):
                problems.append(f"column {col.name}: shape metadata {meta.get('shape')}, schema says {list(col.concrete_shape(dims))}")
        if col.enum:
            vals = table.column(col.name).to_pylist()
            bad = _enum_violation(col, vals)
            if bad is not None:
                problems.append(f"column {col.name}: value {bad!r} not in {list(col.enum)}")
    extra = sorted(set(got) - set(schema.names))
    if extra:
        problems.append(f"unknown columns {extra}")
    return problems


def _fixed_shape(t: pa.DataType) -> list[int]:
    shape = []
    while pa.types.is_fixed_size_list(t):
        shape.append(t.list_size)
        t = t.value_type
    return shape
