"""Helpers for the format-core tests: deterministic episodes and surgery on dataset files."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata.format.features import REQUIRED_FEATURES
from locodata.format.files import sha256_bytes
from locodata.format.models import FeatureSpec

#: A scalar user feature holding ``episode_index * 1000 + frame_index`` (exact in float32).
TAG = FeatureSpec(dtype="float32", shape=[], unit="", description="test tag", kind="info")


def episode_arrays(seed: int, length: int, features: dict[str, FeatureSpec] | None = None,
                   tag_base: float | None = None) -> dict[str, np.ndarray]:
    """Random but reproducible frames for every feature (``tag`` = tag_base + frame)."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, spec in (features or REQUIRED_FEATURES).items():
        if name == "tag":
            out[name] = (tag_base or 0.0) + np.arange(length, dtype=np.float32)
            continue
        shape = (length, spec.width) if spec.shape else (length,)
        if spec.dtype == "bool":
            out[name] = rng.random(shape) < 0.5
        elif spec.dtype.startswith("int"):
            out[name] = rng.integers(-5, 5, shape).astype(spec.dtype)
        else:
            out[name] = rng.normal(0.0, 1.0, shape).astype(spec.dtype)
    return out


def copy_dataset(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def load_manifest_json(root: Path) -> dict[str, Any]:
    return json.loads((root / "locodata.json").read_text())


def rewrite_manifest(root: Path, mutate: Callable[[dict[str, Any]], None]) -> None:
    """Edit locodata.json in place (no checksums to fix: the manifest is the root of trust)."""
    obj = load_manifest_json(root)
    mutate(obj)
    (root / "locodata.json").write_text(json.dumps(obj, indent=2))


def _parquet(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue().to_pybytes()


def rewrite_shard(root: Path, index: int, mutate: Callable[[pa.Table], pa.Table],
                  *, fix_manifest: bool = True, keep_metadata: bool = True) -> None:
    """Replace shard ``index`` with ``mutate(table)``; by default keep the manifest consistent
    (rows, bytes, sha256) and the embedded episode records, so only the rule under test fires."""
    obj = load_manifest_json(root)
    info = obj["shards"][index]
    path = root / info["path"]
    table = pq.read_table(path)
    new = mutate(table).replace_schema_metadata(table.schema.metadata if keep_metadata else None)
    data = _parquet(new)
    path.write_bytes(data)
    if fix_manifest:
        info.update(rows=len(new), bytes=len(data), sha256=sha256_bytes(data))
        (root / "locodata.json").write_text(json.dumps(obj, indent=2))


def rewrite_episodes(root: Path, mutate: Callable[[pa.Table], pa.Table],
                     *, fix_manifest: bool = True) -> None:
    """Replace episodes.parquet with ``mutate(table)`` (manifest entry updated by default)."""
    obj = load_manifest_json(root)
    path = root / obj["episodes_file"]["path"]
    new = mutate(pq.read_table(path))
    data = _parquet(new)
    path.write_bytes(data)
    if fix_manifest:
        obj["episodes_file"].update(rows=len(new), bytes=len(data), sha256=sha256_bytes(data))
        (root / "locodata.json").write_text(json.dumps(obj, indent=2))


def set_column(table: pa.Table, name: str, values: Any) -> pa.Table:
    """``table`` with column ``name`` replaced (same arrow type)."""
    i = table.schema.get_field_index(name)
    field = table.schema.field(i)
    return table.set_column(i, field, pa.array(values, type=field.type))


def errors(problems) -> list:
    return [p for p in problems if p.severity == "error"]


def warnings_of(problems) -> list:
    return [p for p in problems if p.severity == "warning"]
