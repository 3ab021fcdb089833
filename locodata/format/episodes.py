"""Reading the episodes table (``episodes.parquet``), checked against the manifest, and
rebuilding it from the records every shard embeds when a writer was interrupted mid-commit."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata.errors import FormatError
from locodata.format.files import sha256_bytes
from locodata.format.models import Manifest
from locodata.format.tables import (
    EPISODE_COLUMNS,
    SHARD_EPISODES_KEY,
    check_episode_columns,
    episode_rows_to_table,
    primitive_numpy,
)


def load_episodes(
    fs: Any, root: str, manifest: Manifest, *, strict: bool = True
) -> tuple[pa.Table, str | None]:
    """The committed episodes table and, when ``episodes.parquet`` is missing or does not match
    the manifest's sha256 (a writer interrupted mid-commit), why it was rebuilt from the shards.

    Raises:
        FormatError: the file matches but is inconsistent, or it does not match and cannot be
            recovered.
    """
    path = f"{root}/{manifest.episodes_file.path}"
    try:
        with fs.open(path, "rb") as f:
            matches = sha256_bytes(f.read()) == manifest.episodes_file.sha256
        problem = "sha256 does not match the manifest (modified, or an interrupted commit)"
    except FileNotFoundError:
        matches, problem = False, "episodes table is missing"
    except OSError as exc:  # e.g. a folder where the file should be
        matches, problem = False, f"episodes table is unreadable ({exc.strerror})"
    if matches:
        return read_episodes_table(fs, path, manifest, strict=strict), None
    try:
        return episodes_from_shards(fs, root, manifest, strict=strict), problem
    except FormatError:
        raise FormatError(f"{path}: {problem}") from None


def episodes_from_shards(
    fs: Any, root: str, manifest: Manifest, *, strict: bool = True
) -> pa.Table:
    """Rebuild the episodes table from the records every local shard embeds in its metadata.

    This is how a dataset interrupted between writing ``episodes.parquet`` and the manifest is
    recovered: the manifest and the shards it lists are the committed state. The rebuilt table
    is checked against the manifest's counts and shard row counts.

    Raises:
        FormatError: a view, a shard without embedded records, or records inconsistent with
            the manifest.
    """
    where = f"{root}/{manifest.episodes_file.path}"
    rows: list[dict[str, Any]] = []
    for i, info in enumerate(manifest.shards):
        if info.source is not None:
            raise FormatError(f"{where}: a view's episodes table cannot be rebuilt from shards")
        path = f"{root}/{info.path}"
        try:
            with fs.open(path, "rb") as f:
                metadata = pq.read_schema(f).metadata or {}
            records = json.loads(metadata[SHARD_EPISODES_KEY])
            if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
                raise ValueError("not a list of records")
        except FileNotFoundError:
            raise FormatError(f"{path}: shard listed in the manifest is missing") from None
        except (KeyError, ValueError, RecursionError, OSError, pa.ArrowInvalid):
            raise FormatError(f"{path}: no readable embedded episode records") from None
        for r in records:
            r["shard"] = i  # compaction renumbers shards without rewriting kept ones
        rows.extend(records)
    try:
        rows.sort(key=lambda r: r.get("episode_index", -1))
        table = episode_rows_to_table(rows)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError, KeyError,
            OverflowError) as exc:
        first = " ".join(str(exc).split())[:200]
        raise FormatError(f"{where}: embedded episode records are malformed ({first})") from None
    lengths = primitive_numpy(table["length"])
    covered = np.bincount(primitive_numpy(table["shard"]), weights=lengths,
                          minlength=len(manifest.shards)) if len(table) else np.zeros(0)
    if (
        len(table) != manifest.counts.episodes
        or int(lengths.sum()) != manifest.counts.frames
        or any(int(c) != s.rows for c, s in zip(covered, manifest.shards, strict=False))
    ):
        raise FormatError(
            f"{where}: the shards' embedded episode records do not match the manifest"
        )
    offsets = primitive_numpy(table["row_offset"])
    rows_of = np.array([s.rows for s in manifest.shards], np.int64)[primitive_numpy(table["shard"])]
    if len(table) and (lengths.min() <= 0 or offsets.min() < 0
                       or np.any(lengths > rows_of - offsets)):
        raise FormatError(f"{where}: the shards' embedded episode records place episodes outside"
                          " their shards")
    if strict:
        _check_episode_placement(where, table, manifest, primitive_numpy(table["shard"]),
                                 offsets, lengths)
    return table


def _check_episode_placement(path: str, table: pa.Table, manifest: Manifest, shards: np.ndarray,
                             offsets: np.ndarray, lengths: np.ndarray) -> None:
    """Unique episode indices, defined robots, and no two episodes sharing a shard row."""
    index = primitive_numpy(table["episode_index"])
    if len(np.unique(index)) != len(index):
        raise FormatError(f"{path}: episode_index values are not unique")
    unknown = sorted(set(table["robot_id"].unique().to_pylist()) - set(manifest.robots))
    if unknown:
        raise FormatError(f"{path}: episodes name robot(s) {unknown} that the manifest does not"
                          " define")
    local = np.array([s.source is None for s in manifest.shards], bool)[shards]
    order = np.lexsort((offsets[local], shards[local]))
    s, o, n = shards[local][order], offsets[local][order], lengths[local][order]
    overlap = (s[1:] == s[:-1]) & (o[1:] < o[:-1] + n[:-1])
    if np.any(overlap):
        raise FormatError(f"{path}: episodes share rows of shard"
                          f" '{manifest.shards[int(s[1:][overlap][0])].path}'")


def read_episodes_table(
    fs: Any, path: str, manifest: Manifest, *, verify_sha256: bool = False, strict: bool = True
) -> pa.Table:
    """Read and sanity-check the episodes table against the manifest.

    Args:
        verify_sha256: also compare the file's sha256 with ``manifest.episodes_file``.
        strict: also refuse what would make a reader return wrong frames (duplicate episode
            indices, episodes sharing rows, undefined robots); the validator reads with
            ``strict=False`` and reports those per episode instead.
    """
    try:
        with fs.open(path, "rb") as f:
            data = f.read()
        if verify_sha256 and sha256_bytes(data) != manifest.episodes_file.sha256:
            raise FormatError(f"{path}: sha256 does not match the manifest (modified, or an"
                              " interrupted commit)")
        table = pq.ParquetFile(pa.BufferReader(data)).read(use_threads=False)
        table.validate(full=True)  # e.g. strings that are not UTF-8
    except FileNotFoundError:
        raise FormatError(f"{path}: episodes table is missing") from None
    except (pa.ArrowException, OSError, ValueError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise FormatError(f"{path}: unreadable episodes table ({first})") from None
    check_episode_columns(table, path)
    if len(table) != manifest.counts.episodes:
        raise FormatError(
            f"{path}: {len(table)} episodes, the manifest says {manifest.counts.episodes}"
            " (interrupted commit? reopen with DatasetWriter(mode='append') to repair)"
        )
    for col, typ in EPISODE_COLUMNS.items():
        if table[col].type != typ:
            try:
                cast = table[col].cast(typ)
                table = table.set_column(table.schema.get_field_index(col), col, cast)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                raise FormatError(
                    f"{path}: column '{col}' has type {table[col].type}, expected {typ}"
                ) from None
    shards = primitive_numpy(table["shard"])
    if len(shards) and (shards.min() < 0 or shards.max() >= len(manifest.shards)):
        raise FormatError(f"{path}: an episode points at a shard the manifest does not list")
    lengths = primitive_numpy(table["length"])
    offsets = primitive_numpy(table["row_offset"])
    if len(lengths) and (lengths.min() <= 0 or offsets.min() < 0):
        raise FormatError(f"{path}: episode lengths must be positive and row offsets non-negative")
    rows = np.array([s.rows for s in manifest.shards], np.int64)
    past_end = lengths > rows[shards] - offsets  # not offsets + lengths: that can overflow
    if len(lengths) and np.any(past_end):
        bad = int(table["episode_index"][int(np.argmax(past_end))].as_py())
        raise FormatError(f"{path}: episode {bad} extends past the end of its shard")
    if strict:
        _check_episode_placement(path, table, manifest, shards, offsets, lengths)
    return table
