"""Mutations for fuzzing readers: bytes, JSON documents and parquet tables.

Every mutation is a pure function of its input and a ``random.Random``, so a case is fully
described by (template, file, kind, seed) and can be replayed. Hypothesis picks those four; the
functions here turn them into bytes on disk.
"""

from __future__ import annotations

import io
import json
import math
import random
from collections.abc import Callable
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

#: Values that break type assumptions (wrong types, huge and negative sizes, NaN/inf).
ODD_VALUES: list[Any] = [
    None, True, False, 0, -1, -(2**63) - 1, 2**63, 2**64 + 7, 10**30, -(10**30), 1e308, -1e308,
    float("nan"), float("inf"), float("-inf"), 0.5, "", "x", "0", "-1", "NaN", "1e999", [], {},
    [1, 2, 3], {"a": 1}, "\u0000", "ééé", "a" * 5000,
]
#: Strings that try to leave a dataset folder.
ESCAPES = [
    "../outside.parquet", "/etc/passwd", "data/../../escape.parquet", "..", "~/x.parquet",
    "C:\\x.parquet", "data\\..\\..\\x.parquet", "file:///etc/passwd", "s3://bucket/x.parquet",
    "", "data/", ".", "data", "data/./../../x", "\u0000data", "//double/slash",
]
DEEP_TOKEN = "__LOCODATA_DEEP_NESTING__"
JSON_KINDS = ("delete", "wrong_type", "huge", "negative", "nan_inf", "duplicate", "reorder",
              "escape", "deep", "unknown_key", "rename_key", "empty_container")
BYTES_KINDS = ("truncate", "bitflip", "overwrite", "insert", "delete_span", "random", "empty",
               "append", "swap_halves")
TABLE_KINDS = ("dup_rows", "reorder_rows", "drop_rows", "drop_column", "cast_column",
               "odd_value", "null_value", "extra_column", "rename_column", "metadata",
               "strip_metadata", "empty_table")


# ----------------------------------------------------------------------------------- bytes
def mutate_bytes(data: bytes, kind: str, rng: random.Random) -> bytes:
    """Damage raw bytes: truncation, bit flips, random spans, garbage."""
    n = len(data)
    pos = rng.randrange(n + 1) if n else 0
    if kind == "truncate":
        return data[: rng.randrange(n)] if n else data
    if kind == "bitflip":
        out = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            if out:
                i = rng.randrange(len(out))
                out[i] ^= 1 << rng.randrange(8)
        return bytes(out)
    if kind == "overwrite":
        span = rng.randint(1, 64)
        return data[:pos] + rng.randbytes(span) + data[pos + span:]
    if kind == "insert":
        return data[:pos] + rng.randbytes(rng.randint(1, 64)) + data[pos:]
    if kind == "delete_span":
        return data[:pos] + data[pos + rng.randint(1, 64):]
    if kind == "random":
        return rng.randbytes(rng.choice([1, 8, 64, 4096, max(1, n)]))
    if kind == "empty":
        return b""
    if kind == "append":
        return data + rng.randbytes(rng.randint(1, 256))
    if kind == "swap_halves":
        return data[n // 2:] + data[: n // 2]
    raise ValueError(kind)


# ------------------------------------------------------------------------------------ JSON
def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys/indices) inside a JSON value, the root included."""
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, prefix + (i,))
    return out


def _get(obj: Any, path: tuple) -> Any:
    for p in path:
        obj = obj[p]
    return obj


def _set(obj: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    _get(obj, path[:-1])[path[-1]] = value
    return obj


def _pick(obj: Any, rng: random.Random, want: Callable[[Any], bool]) -> tuple | None:
    paths = [p for p in _paths(obj) if want(_get(obj, p))]
    return rng.choice(paths) if paths else None


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def mutate_json(obj: Any, kind: str, rng: random.Random) -> Any:
    """One structural mutation of a parsed JSON document (returns the new document)."""
    obj = json.loads(json.dumps(obj))
    if kind == "delete":
        path = _pick(obj, rng, lambda v: True)
        if path:  # the root () is never deleted, only emptied
            del _get(obj, path[:-1])[path[-1]]
            return obj
        return {}
    if kind == "wrong_type":
        return _set(obj, rng.choice(_paths(obj)), rng.choice(ODD_VALUES))
    if kind in ("huge", "negative", "nan_inf"):
        path = _pick(obj, rng, _is_num)
        if path is None:
            return _set(obj, rng.choice(_paths(obj)), rng.choice(ODD_VALUES))
        v = _get(obj, path)
        new = {
            "huge": rng.choice([2**62, 2**63 - 1, 10**18, 1e300, 2**31, v * 10**9 + 1]),
            "negative": rng.choice([-1, -v - 1, -(2**62), -1e-300]),
            "nan_inf": rng.choice([math.nan, math.inf, -math.inf]),
        }[kind]
        return _set(obj, path, new)
    if kind in ("duplicate", "reorder", "empty_container"):
        path = _pick(obj, rng, lambda v: isinstance(v, list | dict) and len(v) > 0)
        if path is None:
            return obj
        c = _get(obj, path)
        if kind == "empty_container":
            return _set(obj, path, type(c)())
        if isinstance(c, dict):
            items = list(c.items())
            if kind == "reorder":
                rng.shuffle(items)
                return _set(obj, path, dict(items))
            k, v = rng.choice(items)  # a "duplicate" key: the same value under a second key
            c[f"{k}_dup"] = v
            return obj
        if kind == "duplicate":
            i = rng.randrange(len(c))
            c.insert(rng.randrange(len(c) + 1), json.loads(json.dumps(c[i])))
        else:
            rng.shuffle(c)
            if len(c) > 1 and rng.random() < 0.5:
                c.reverse()
        return obj
    if kind == "escape":
        path = _pick(obj, rng, lambda v: isinstance(v, str))
        if path is None:
            return rng.choice(ESCAPES)
        return _set(obj, path, rng.choice(ESCAPES))
    if kind == "deep":
        return _set(obj, rng.choice(_paths(obj)), DEEP_TOKEN)
    if kind in ("unknown_key", "rename_key"):
        path = _pick(obj, rng, lambda v: isinstance(v, dict))
        if path is None:
            return {"unknown": obj}
        d = _get(obj, path)
        if kind == "unknown_key" or not d:
            d[rng.choice(["zzz", "__proto__", "format", "shards", "", "é"])] = rng.choice(
                ODD_VALUES)
            return obj
        k = rng.choice(list(d))
        d[k + rng.choice(["_", "X", " "])] = d.pop(k)
        return obj
    raise ValueError(kind)


def dump_json(obj: Any, rng: random.Random) -> bytes:
    """Serialise (NaN/Infinity tokens allowed) and expand a deep-nesting token if present."""
    text = json.dumps(obj, allow_nan=True, indent=rng.choice([None, 2]))
    if DEEP_TOKEN in text:
        depth = rng.choice([200, 1000, 5000, 100_000])
        opener, closer = rng.choice([("[", "]"), ('{"a":', "}")])
        text = text.replace(f'"{DEEP_TOKEN}"', opener * depth + "1" + closer * depth, 1)
    return text.encode()


# ---------------------------------------------------------------------------------- tables
def read_parquet_bytes(data: bytes) -> pa.Table:
    return pq.read_table(pa.BufferReader(data))


def table_bytes(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue()


def _odd_scalar(typ: pa.DataType, rng: random.Random) -> Any:
    if pa.types.is_floating(typ):
        return rng.choice([math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4e38])
    if pa.types.is_integer(typ):
        bits = typ.bit_width
        lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if pa.types.is_signed_integer(typ) \
            else (0, 2**bits - 1)
        return rng.choice([lo, hi, -1 if lo < 0 else 0, 0, 10**6, hi // 2])
    if pa.types.is_boolean(typ):
        return rng.random() < 0.5
    if pa.types.is_string(typ) or pa.types.is_large_string(typ):
        return rng.choice(["", "{", "null", "[1]", '{"a": NaN}', "../x", "stairs:-1", "x" * 300,
                           "flat", "nope"])
    return None


def _replace_value(col: pa.ChunkedArray, row: int, rng: random.Random) -> pa.Array:
    values = col.to_pylist()
    typ = col.type
    if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ):
        inner = list(values[row]) if values[row] is not None else []
        if inner:
            inner[rng.randrange(len(inner))] = _odd_scalar(typ.value_type, rng)
        values[row] = inner
    else:
        values[row] = _odd_scalar(typ, rng)
    return pa.array(values, type=typ)


def _other_type(typ: pa.DataType, rng: random.Random) -> pa.DataType:
    if pa.types.is_fixed_size_list(typ):
        return rng.choice([pa.list_(typ.value_type), pa.list_(pa.float64(), typ.list_size),
                           pa.list_(typ.value_type, max(1, typ.list_size - 1)), pa.string()])
    return rng.choice([pa.string(), pa.float64(), pa.int8(), pa.int64(), pa.bool_(),
                       pa.list_(pa.float32(), 2), pa.float16()])


def _cast(col: pa.ChunkedArray, typ: pa.DataType) -> pa.Array:
    """Convert a column to another type however we can (values may be lost: that is the point)."""
    values = col.to_pylist()
    out = []
    for v in values:
        try:
            if pa.types.is_string(typ):
                out.append(json.dumps(v))
            elif pa.types.is_list(typ) or pa.types.is_fixed_size_list(typ):
                seq = v if isinstance(v, list) else [v]
                size = typ.list_size if pa.types.is_fixed_size_list(typ) else len(seq)
                seq = (list(seq) + [0.0] * size)[:size]
                out.append([float(x) if isinstance(x, int | float) else 0.0 for x in seq])
            elif pa.types.is_boolean(typ):
                out.append(bool(v))
            elif pa.types.is_integer(typ):
                out.append(int(v) % 100 if isinstance(v, int | float) and math.isfinite(v) else 0)
            else:
                out.append(float(v) if isinstance(v, int | float) else 0.0)
        except (TypeError, ValueError, OverflowError):
            out.append(None)
    return pa.array(out, type=typ)


def mutate_table(table: pa.Table, kind: str, rng: random.Random,
                 json_metadata_key: bytes | None = None) -> pa.Table:
    """One mutation of a parquet table (its schema metadata is kept unless mutated)."""
    meta = table.schema.metadata
    n = len(table)
    names = table.column_names
    if kind == "dup_rows" and n:
        i = rng.randrange(n)
        k = rng.randrange(n + 1)
        idx = list(range(k)) + [i] + list(range(k, n))
        return table.take(pa.array(idx))
    if kind == "reorder_rows" and n > 1:
        idx = list(range(n))
        rng.shuffle(idx)
        return table.take(pa.array(idx))
    if kind == "drop_rows" and n:
        keep = [i for i in range(n) if i != rng.randrange(n)]
        return table.take(pa.array(keep, type=pa.int64()))
    if kind == "empty_table":
        return table.slice(0, 0)
    if kind == "drop_column" and names:
        return table.drop_columns([rng.choice(names)])
    if kind == "rename_column" and names:
        i = rng.randrange(len(names))
        new = list(names)
        new[i] = new[i] + rng.choice(["_", "X"])
        return table.rename_columns(new)
    if kind == "extra_column":
        return table.append_column(rng.choice(["zzz", "episode_index_2", "__index_level_0__"]),
                                   pa.array([rng.random() for _ in range(n)], pa.float64()))
    if kind == "cast_column" and names:
        i = rng.randrange(len(names))
        typ = _other_type(table.schema.field(i).type, rng)
        return table.set_column(i, pa.field(names[i], typ), _cast(table.column(i), typ))
    if kind in ("odd_value", "null_value") and n and names:
        i = rng.randrange(len(names))
        field = table.schema.field(i)
        row = rng.randrange(n)
        if kind == "null_value":
            values = table.column(i).to_pylist()
            values[row] = None
            arr = pa.array(values, type=field.type)
            return table.set_column(i, pa.field(field.name, field.type, nullable=True), arr)
        return table.set_column(i, field, _replace_value(table.column(i), row, rng))
    if kind == "metadata" and meta and json_metadata_key in (meta or {}):
        doc = json.loads(meta[json_metadata_key])
        new_doc = mutate_json(doc, rng.choice(JSON_KINDS), rng)
        new_meta = dict(meta)
        new_meta[json_metadata_key] = dump_json(new_doc, rng)
        return table.replace_schema_metadata(new_meta)
    if kind == "strip_metadata":
        return table.replace_schema_metadata(None)
    return table.take(pa.array(list(range(n))[::-1] or [], type=pa.int64())) if n > 1 else table
