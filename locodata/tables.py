"""Arrow schemas of the episodes table and the frame shards, and conversions to/from numpy."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa

from locodata.features import FRAME_COLUMNS
from locodata.models import FeatureSpec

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
EPISODE_SCHEMA = pa.schema([pa.field(k, v, nullable=(k == "seed")) for k, v in EPISODE_COLUMNS.items()])
SHARD_EPISODES_KEY = b"locodata.episodes"


def arrow_type(spec: FeatureSpec) -> pa.DataType:
    """Arrow type of a feature: scalars plain, vectors as fixed-size lists."""
    base = _PA_DTYPES[spec.dtype]
    return pa.list_(base, spec.shape[0]) if spec.shape else base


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


def arrow_to_numpy(column: pa.ChunkedArray | pa.Array, spec: FeatureSpec) -> np.ndarray:
    """Arrow column -> [N] or [N, d] numpy (zero-copy for a single chunk without nulls)."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks() if column.num_chunks != 1 else column.chunk(0)
    if not spec.shape:
        return column.to_numpy(zero_copy_only=False)
    width = spec.shape[0]
    if isinstance(column, pa.ListArray | pa.LargeListArray):
        column = column.cast(pa.list_(column.type.value_type, width))
    values = column.flatten() if column.offset else column.values
    arr = values.to_numpy(zero_copy_only=False)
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
