"""The committed files of a dataset directory and the operations on them.

Every commit writes the episodes table, then the manifest (each atomically, see
:mod:`locodata.format.files`), under the dataset lock. :func:`repair`, :func:`compact` and
:func:`finalize` bring an interrupted dataset back to its last commit, merge small shards, and
write stats.json and the dataset card; :class:`locodata.DatasetWriter` runs them (call them
with :func:`dataset_lock` held).

Example:
    >>> with dataset_lock(Path("pool")):                     # doctest: +SKIP
    ...     manifest = repair(Path("pool"))
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import fsspec
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata.dataset.opener import open_dataset
from locodata.dataset.stats import compute_stats
from locodata.format.card import render_card
from locodata.format.episodes import episodes_from_shards
from locodata.format.features import FRAME_COLUMNS
from locodata.format.files import (
    CARD_NAME,
    DATA_DIR,
    EPISODES_NAME,
    MANIFEST_NAME,
    STATS_NAME,
    atomic_write_bytes,
    atomic_write_json,
    sha256_bytes,
    sha256_file,
    storage_error,
)
from locodata.format.manifest import load_manifest
from locodata.format.models import (
    FORMAT_VERSION,
    Counts,
    FeatureSpec,
    FileInfo,
    Manifest,
    RobotSpec,
    ShardInfo,
    StatsInfo,
)
from locodata.format.tables import EPISODE_SCHEMA, SHARD_EPISODES_KEY
from locodata.version import __version__

LOCK_NAME = ".locodata.lock"


@contextlib.contextmanager
def dataset_lock(root: Path) -> Iterator[None]:
    """Exclusive inter-process lock on a dataset directory (flock on ``.locodata.lock``)."""
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd = os.open(root / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise storage_error(root / LOCK_NAME, exc) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _shard_number(path: str) -> int:
    stem = Path(path).stem
    return int(stem.split("-")[-1]) if stem.startswith("shard-") else -1


def parquet_bytes(table: pa.Table) -> bytes:
    """A shard or episodes table as Parquet bytes (zstd, statistics on the index columns).

    Dictionary encoding is used only for columns that are not floating point: on recorded
    float frames it never pays (measured on a 8866-frame shard: 4.56 MB and 63 ms to write
    with it, 2.91 MB and 20 ms without, reads equally fast).
    """
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", row_group_size=256 * 1024,
                   use_dictionary=dictionary_columns(table.schema),
                   write_statistics=["episode_index", "frame_index"])
    return sink.getvalue().to_pybytes()


def dictionary_columns(schema: pa.Schema) -> list[str]:
    """The columns of ``schema`` whose values (or list elements) are not floating point."""
    names = []
    for f in schema:
        value_type = f.type
        while pa.types.is_list(value_type) or pa.types.is_fixed_size_list(value_type):
            value_type = value_type.value_type
        if not pa.types.is_floating(value_type):
            names.append(f.name)
    return names


def read_manifest(root: Path) -> Manifest:
    """The manifest of the dataset directory ``root``."""
    return load_manifest(root / MANIFEST_NAME)


def next_shard_number(root: Path, manifest: Manifest) -> int:
    """A shard number above every one the manifest lists or ``data/`` holds."""
    numbers = [_shard_number(s.path) for s in manifest.shards if s.source is None]
    data = root / DATA_DIR
    if data.exists():
        numbers += [_shard_number(p.name) for p in data.glob("shard-*.parquet")]
    return max(numbers, default=-1) + 1


def write_episodes_and_manifest(
    root: Path,
    previous: Manifest | None,
    episodes: pa.Table,
    shards: list[ShardInfo],
    *,
    robots: Mapping[str, RobotSpec],
    meta: Mapping[str, Any],
    features: Mapping[str, FeatureSpec],
    stats: StatsInfo | None = None,
) -> Manifest:
    """Write episodes.parquet then the manifest (both atomically); return the manifest."""
    ep_bytes = parquet_bytes(episodes.cast(EPISODE_SCHEMA))
    atomic_write_bytes(root / EPISODES_NAME, ep_bytes)
    frames = int(pa.compute.sum(episodes["length"]).as_py() or 0) if len(episodes) else 0
    manifest = Manifest(
        name=meta["name"],
        description=meta.get("description", ""),
        license=meta.get("license", "CC-BY-4.0"),
        created=meta["created"],
        generator=f"locodata {__version__}",
        fps=_fps_of(previous, meta),
        features=dict(features),
        robots=dict(robots),
        counts=Counts(episodes=len(episodes), frames=frames),
        episodes_file=FileInfo(
            path=EPISODES_NAME, rows=len(episodes), bytes=len(ep_bytes),
            sha256=sha256_bytes(ep_bytes),
        ),
        shards=list(shards),
        stats=stats if stats is not None else (previous.stats if previous else None),
        provenance=meta.get("provenance"),
        roles=meta.get("roles"),
        setting=meta.get("setting"),
        extra=dict(meta.get("extra") or {}),
    )
    write_manifest(root, manifest)
    return manifest


def _fps_of(previous: Manifest | None, meta: Mapping[str, Any]) -> float:
    if previous is not None:
        return previous.fps
    return float(meta.get("fps", 50.0))


def write_manifest(root: Path, manifest: Manifest) -> bytes:
    """Write ``locodata.json`` atomically (the last file of every commit).

    pydantic's own serialiser writes the indented JSON (about 10x faster than ``json.dumps``
    with ``indent``, which falls back to the pure-Python encoder; the manifest is rewritten on
    every commit).
    """
    data = (manifest.model_dump_json(indent=2, exclude_none=False) + "\n").encode()
    atomic_write_bytes(root / MANIFEST_NAME, data)
    return data


def repair(root: Path) -> Manifest:
    """Bring a dataset interrupted mid-commit back to its last committed state.

    Removes temp files and shards no manifest references, and rebuilds ``episodes.parquet``
    from the shards' embedded episode records when it does not match the manifest. Call with
    the dataset lock held.
    """

    manifest = read_manifest(root)
    for tmp in list(root.glob(".*.tmp")) + list((root / DATA_DIR).glob(".*.tmp")):
        tmp.unlink(missing_ok=True)
    referenced = {s.path for s in manifest.shards if s.source is None}
    for shard in (root / DATA_DIR).glob("shard-*.parquet"):
        if f"{DATA_DIR}/{shard.name}" not in referenced:
            shard.unlink()
    ep_path = root / manifest.episodes_file.path
    if not ep_path.exists() or sha256_file(ep_path) != manifest.episodes_file.sha256:
        table = episodes_from_shards(fsspec.filesystem("file"), str(root), manifest)
        ep_bytes = parquet_bytes(table)
        atomic_write_bytes(ep_path, ep_bytes)
        info = FileInfo(path=manifest.episodes_file.path, rows=len(table), bytes=len(ep_bytes),
                        sha256=sha256_bytes(ep_bytes))
        if info != manifest.episodes_file:
            manifest = manifest.model_copy(update={"episodes_file": info})
            write_manifest(root, manifest)
    return manifest


def compact(root: Path, shard_size_bytes: int) -> Manifest:
    """Merge runs of small local shards into shards of at most ``shard_size_bytes``.

    Old shards are removed only after the new manifest is in place. Call with the lock held.
    """
    manifest = read_manifest(root)
    local = [s for s in manifest.shards if s.source is None]
    if len(local) <= 1 or any(s.source is not None for s in manifest.shards):
        return manifest
    episodes = pq.read_table(root / EPISODES_NAME)
    by_shard: dict[int, list[int]] = {}
    for row_i, shard in enumerate(episodes["shard"].to_pylist()):
        by_shard.setdefault(shard, []).append(row_i)
    plan: list[list[int]] = [[]]
    size = 0
    row_bytes = frame_row_bytes(manifest.features)
    for i, s in enumerate(manifest.shards):
        cost = shard_cost(s, row_bytes)
        if plan[-1] and size + cost > shard_size_bytes:
            plan.append([])
            size = 0
        plan[-1].append(i)
        size += cost
    if all(len(g) == 1 for g in plan):
        return manifest
    next_number = next_shard_number(root, manifest)
    new_shards: list[ShardInfo] = []
    shard_col = episodes["shard"].to_numpy().copy()
    offset_col = episodes["row_offset"].to_numpy().copy()
    for group in plan:
        if len(group) == 1:
            old = manifest.shards[group[0]]
            new_shards.append(old)
            shard_col[by_shard.get(group[0], [])] = len(new_shards) - 1
            continue
        tables = [pq.read_table(root / manifest.shards[i].path) for i in group]
        meta_rows: list[dict[str, Any]] = []
        offset = 0
        for i, t in zip(group, tables, strict=False):
            for row_i in by_shard.get(i, []):
                shard_col[row_i] = len(new_shards)
                offset_col[row_i] = offset_col[row_i] + offset
            meta_rows.extend(json.loads(t.schema.metadata[SHARD_EPISODES_KEY]))
            offset += len(t)
        merged = pa.concat_tables([t.replace_schema_metadata(None) for t in tables])
        for r in meta_rows:
            ep_i = r["episode_index"]
            pos = int(np.searchsorted(episodes["episode_index"].to_numpy(), ep_i))
            r["shard"] = int(shard_col[pos])
            r["row_offset"] = int(offset_col[pos])
        merged = merged.replace_schema_metadata(
            {SHARD_EPISODES_KEY: json.dumps(meta_rows).encode(),
             b"locodata.format_version": FORMAT_VERSION.encode()}
        )
        rel = f"{DATA_DIR}/shard-{next_number:05d}.parquet"
        next_number += 1
        data = parquet_bytes(merged)
        atomic_write_bytes(root / rel, data)
        new_shards.append(ShardInfo(path=rel, rows=len(merged), bytes=len(data),
                                    sha256=sha256_bytes(data)))
    episodes = episodes.set_column(
        episodes.schema.get_field_index("shard"), "shard", pa.array(shard_col, pa.int32())
    ).set_column(
        episodes.schema.get_field_index("row_offset"), "row_offset",
        pa.array(offset_col, pa.int64()),
    )
    new_manifest = write_episodes_and_manifest(
        root, manifest, episodes, new_shards, robots=manifest.robots,
        meta=dataset_meta(manifest), features=manifest.features,
    )
    keep = {s.path for s in new_shards}
    for s in local:
        if s.path not in keep:
            (root / s.path).unlink(missing_ok=True)
    return new_manifest


def frame_row_bytes(features: Mapping[str, FeatureSpec]) -> int:
    """Bytes of one frame row in memory (frame columns plus features)."""
    return sum(f.width * np.dtype(f.dtype).itemsize
               for f in {**FRAME_COLUMNS, **features}.values())


def shard_cost(info: ShardInfo, row_bytes: int) -> int:
    """A shard's size for compaction: on disk or in memory, whichever is larger (readers
    load whole shards; well-compressed frames would otherwise merge into shards of many GB)."""
    return max(info.bytes, info.rows * row_bytes)


def dataset_meta(manifest: Manifest) -> dict[str, Any]:
    """The manifest fields a writer carries over to the next commit's manifest."""
    return {
        "name": manifest.name,
        "description": manifest.description,
        "license": manifest.license,
        "created": manifest.created,
        "provenance": manifest.provenance,
        "extra": manifest.extra,
        "roles": manifest.roles,
        "setting": manifest.setting,
    }


def finalize(root: Path) -> Manifest:
    """Recompute stats.json and the dataset card, and record them in the manifest."""

    ds = open_dataset(root)
    stats = compute_stats(ds)
    if ds.manifest.stats is not None:  # a crash below then leaves "no stats", not a mismatch
        write_manifest(root, ds.manifest.model_copy(update={"stats": None}))
    data = atomic_write_json(root / STATS_NAME, stats)
    manifest = ds.manifest.model_copy(
        update={"stats": StatsInfo(path=STATS_NAME, sha256=sha256_bytes(data),
                                   frames=ds.num_frames)}
    )
    write_manifest(root, manifest)
    atomic_write_bytes(root / CARD_NAME, render_card(manifest, ds.episodes).encode())
    return manifest
