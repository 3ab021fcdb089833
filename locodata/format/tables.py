"""Arrow schemas of the episodes table and the frame shards, and conversions to/from numpy."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from locodata.errors import FormatError
from locodata.format.features import FRAME_COLUMNS
from locodata.format.models import FeatureSpec

_PA_DTYPES = {
    "float32": pa.float32(),
    "float64": pa.float64(),
    "int64": pa.int64(),
    "int32": pa.int32(),
    "bool": pa.bool_(),
}

EPISODE_COLUMNS: dict[str, pa.DataType] = {
    "episode_index": pa.int64(),
    "robot_id": pa.string(),
    "terrain": pa.string(),
    "terrain_params": pa.string(),
    "skill": pa.string(),
    "expert": pa.string(),
    "command": pa.list_(pa.float32(), 3),
    "seed": pa.int64(),
    "length": pa.int64(),
    "success": pa.bool_(),
    "termination": pa.string(),
    "shard": pa.int32(),
    "row_offset": pa.int64(),
    "perturbation": pa.string(),
    "extra": pa.string(),
}
EPISODE_SCHEMA = pa.schema(
    [pa.field(k, v, nullable=(k == "seed")) for k, v in EPISODE_COLUMNS.items()]
)
SHARD_EPISODES_KEY = b"locodata.episodes"


def check_episode_columns(table: pa.Table, where: str) -> None:
    """Refuse an episodes table that lacks a column of :data:`EPISODE_COLUMNS` or holds nulls
    in one that :data:`EPISODE_SCHEMA` does not let be null (only ``seed`` may).

    Raises:
        FormatError: ``{where}: missing column(s) ...`` or ``{where}: null values in
            column(s) ...``.
    """
    missing = [c for c in EPISODE_COLUMNS if c not in table.column_names]
    if missing:
        raise FormatError(f"{where}: missing column(s) {', '.join(missing)}")
    nulls = [c for c in EPISODE_COLUMNS
             if not EPISODE_SCHEMA.field(c).nullable and table[c].null_count]
    if nulls:
        raise FormatError(f"{where}: null values in column(s) {', '.join(nulls)}")


def arrow_type(spec: FeatureSpec) -> pa.DataType:
    """Arrow type of a feature: scalars plain, vectors as fixed-size lists."""
    base = _PA_DTYPES[spec.dtype]
    return pa.list_(base, spec.shape[0]) if spec.shape else base


def conformed(column: pa.ChunkedArray, spec: FeatureSpec) -> pa.ChunkedArray | None:
    """``column`` as :func:`arrow_type` of ``spec``, or None when it is not a form of it.

    Besides the exact type, a vector feature may be stored as any Parquet list of its dtype
    (``list``, ``large_list``, or ``fixed_size_list`` with non-null elements): what a writer
    without Arrow's schema footer produces. Every list must then hold exactly ``shape[0]``
    non-null values.
    """
    want = arrow_type(spec)
    if column.type == want:
        return column
    kind = column.type
    is_list = (pa.types.is_list(kind) or pa.types.is_large_list(kind)
               or pa.types.is_fixed_size_list(kind))
    if not spec.shape or not is_list or kind.value_type != want.value_type:
        return None
    lengths = pc.list_value_length(column)
    if column.null_count or pc.any(pc.not_equal(lengths, spec.shape[0])).as_py():
        return None
    if sum(chunk.flatten().null_count for chunk in column.chunks):
        return None
    return column.cast(want)


def frame_schema(features: Mapping[str, FeatureSpec]) -> pa.Schema:
    fields = [pa.field(n, arrow_type(s), nullable=False) for n, s in FRAME_COLUMNS.items()]
    fields += [pa.field(n, arrow_type(s), nullable=False) for n, s in features.items()]
    return pa.schema(fields)


def numpy_to_arrow(values: np.ndarray, spec: FeatureSpec) -> pa.Array:
    """[N] or [N, d] numpy -> arrow array for this feature (zero-copy where possible)."""
    dtype = np.dtype(spec.dtype)
    values = np.ascontiguousarray(values, dtype=dtype)
    if not spec.shape:
        return pa.array(values)
    flat = pa.array(values.reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, spec.shape[0])


_NUMPY_OF_ARROW = {
    pa.float32(): np.dtype(np.float32),
    pa.float64(): np.dtype(np.float64),
    pa.int64(): np.dtype(np.int64),
    pa.int32(): np.dtype(np.int32),
    pa.int16(): np.dtype(np.int16),
    pa.int8(): np.dtype(np.int8),
    pa.uint64(): np.dtype(np.uint64),
    pa.uint32(): np.dtype(np.uint32),
    pa.uint16(): np.dtype(np.uint16),
    pa.uint8(): np.dtype(np.uint8),
}


def primitive_numpy(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """A numeric arrow column as numpy: a zero-copy (read-only) view of its buffer when it has
    one chunk and no nulls. Unlike ``to_numpy`` this never imports pandas (~40 MB resident)."""
    if isinstance(column, pa.ChunkedArray):
        if column.num_chunks != 1:
            dtype = _NUMPY_OF_ARROW.get(column.type)
            if column.num_chunks == 0 and dtype is not None:
                return np.zeros(0, dtype)
            return np.concatenate([primitive_numpy(c) for c in column.chunks])
        column = column.chunk(0)
    dtype = _NUMPY_OF_ARROW.get(column.type)
    if dtype is None or column.null_count:
        return column.to_numpy(zero_copy_only=False)
    if len(column) == 0:
        return np.zeros(0, dtype)
    return np.frombuffer(column.buffers()[1], dtype=dtype, count=len(column),
                         offset=column.offset * dtype.itemsize)


def arrow_to_numpy(column: pa.ChunkedArray | pa.Array, spec: FeatureSpec) -> np.ndarray:
    """Arrow column -> [N] or [N, d] numpy (zero-copy for a single chunk without nulls)."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks() if column.num_chunks != 1 else column.chunk(0)
    if not spec.shape:
        return primitive_numpy(column)
    width = spec.shape[0]
    if isinstance(column, pa.ListArray | pa.LargeListArray):
        column = column.cast(pa.list_(column.type.value_type, width))
    values = column.values
    if column.null_count:
        values = column.flatten()
    elif column.offset or len(values) != len(column) * width:  # a slice: only its own values
        values = values.slice(column.offset * width, len(column) * width)
    arr = primitive_numpy(values)
    return arr.reshape(-1, width)


def episode_rows_to_table(rows: list[dict[str, Any]]) -> pa.Table:
    """Build the episodes table from dict rows (``command`` a 3-list; JSON columns as dicts)."""
    cols: dict[str, list[Any]] = {k: [] for k in EPISODE_COLUMNS}
    for row in rows:
        for k in EPISODE_COLUMNS:
            v = row.get(k)
            if k in ("perturbation", "extra", "terrain_params") and not isinstance(v, str):
                v = json.dumps(v or {}, sort_keys=True)
            if k == "command":
                v = [float(x) for x in v]
            cols[k].append(v)
    return pa.Table.from_pydict(cols, schema=EPISODE_SCHEMA)


def table_to_episode_rows(table: pa.Table) -> list[dict[str, Any]]:
    return table.select(list(EPISODE_COLUMNS)).to_pylist()
