"""Reading datasets: ``locodata.open(uri)`` for a local path or any fsspec URL.

Example:
    >>> ds = locodata.open("pool/")                         # doctest: +SKIP
    >>> stairs = ds.select(robot="go1", skill="stair", success=True)   # doctest: +SKIP
    >>> ep = stairs.episode(stairs.episode_indices[0])      # doctest: +SKIP
    >>> ep["joint_pos"].shape                                # doctest: +SKIP
    (1000, 12)

The manifest, episodes-table and shard-reading parts live in :mod:`locodata.format.manifest`,
:mod:`locodata.format.episodes` and :mod:`locodata.dataset.shards`; their public names are
re-exported here.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property
from typing import Any

import numpy as np
import pyarrow as pa

from locodata.dataset.loader import Loader
from locodata.dataset.shards import (
    DirectShardLocator,
    copy_runs,
    merge_runs,
)
from locodata.errors import FormatError, SelectionError
from locodata.format.episodes import (
    load_episodes,
)
from locodata.format.features import FRAME_COLUMNS
from locodata.format.files import MANIFEST_NAME, STATS_NAME, sha256_bytes, split_uri
from locodata.format.manifest import (
    parse_manifest,
)
from locodata.format.models import FeatureSpec, Manifest, RobotSpec
from locodata.format.tables import (
    EPISODE_COLUMNS,
    arrow_to_numpy,
    arrow_type,
    conformed,
    primitive_numpy,
)
from locodata.format.terrain import TerrainSpec

#: Whole shard tables kept in memory by ``Dataset.shard_table`` (least recently used dropped).
SHARD_CACHE_SIZE = 2
OPEN_RETRIES = 8


class Dataset:
    """An opened dataset, or a selection of its episodes (``select`` returns a new one).

    Attributes:
        uri: where it was opened from.
        manifest: the parsed ``locodata.json``.
        episodes: the episodes table (pyarrow) of the selected episodes.
    """

    def loader(self, **kwargs: Any) -> Loader:
        """Padded training batches of this dataset: ``Loader(self, **kwargs)``."""
        return Loader(self, **kwargs)

    def __init__(
        self,
        uri: str,
        fs: Any,
        root: str,
        manifest: Manifest,
        episodes: pa.Table,
        *,
        shard_locator: Any = None,
    ) -> None:
        self.uri = uri
        self.fs = fs
        self.root = root
        self.manifest = manifest
        self.episodes = episodes
        self._shard_locator = shard_locator or DirectShardLocator(self)
        self._shard_cache: OrderedDict[int, pa.Table] = OrderedDict()

    # ---------------------------------------------------------------------------- metadata
    @property
    def fps(self) -> float:
        return self.manifest.fps

    @property
    def features(self):
        return self.manifest.features

    @property
    def robots(self) -> dict[str, RobotSpec]:
        return self.manifest.robots

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return int(np.sum(self.lengths)) if len(self.episodes) else 0

    @cached_property
    def episode_indices(self) -> np.ndarray:
        return primitive_numpy(self.episodes["episode_index"])

    @cached_property
    def lengths(self) -> np.ndarray:
        return primitive_numpy(self.episodes["length"])

    @cached_property
    def robot_ids(self) -> np.ndarray:
        return np.asarray(self.episodes["robot_id"].to_pylist(), dtype=object)

    def __len__(self) -> int:
        return self.num_episodes

    def __repr__(self) -> str:
        return (
            f"Dataset({self.uri!r}, episodes={self.num_episodes}, frames={self.num_frames}, "
            f"robots={sorted(set(self.robot_ids))})"
        )

    def episode_rows(self) -> list[dict[str, Any]]:
        """The selected episode records as dicts (JSON columns decoded)."""
        rows = self.episodes.select(list(EPISODE_COLUMNS)).to_pylist()
        for r in rows:
            for k in ("terrain_params", "perturbation", "extra"):
                try:
                    r[k] = json.loads(r[k]) if r[k] else {}
                except (ValueError, RecursionError):
                    raise FormatError(f"{self.root}/{self.manifest.episodes_file.path}: episode"
                                      f" {r['episode_index']}: '{k}' is not valid JSON") from None
        return rows

    @cached_property
    def stats(self) -> dict[str, Any] | None:
        """The parsed stats.json (None when the dataset has none yet).

        Warns (``RuntimeWarning``) when the file does not match the manifest's sha256 or was
        computed over fewer frames than the dataset holds (an interrupted writer).
        """
        info = self.manifest.stats
        path = info.path if info else STATS_NAME
        try:
            with self.fs.open(f"{self.root}/{path}", "rb") as f:
                data = f.read()
        except FileNotFoundError:
            return None
        except OSError as exc:  # e.g. a folder where the file should be
            raise FormatError(f"{self.root}/{path}: cannot read ({exc.strerror})") from None
        if info is not None and sha256_bytes(data) != info.sha256:
            warnings.warn(f"{self.root}/{path}: does not match the manifest's sha256 (modified, or"
                          " an interrupted close); recompute it by closing a writer in append mode",
                          RuntimeWarning, stacklevel=2)
        elif info is not None and info.frames != self.manifest.counts.frames:
            warnings.warn(f"{self.root}/{path}: stale, computed over {info.frames} of"
                          f" {self.manifest.counts.frames} frames", RuntimeWarning, stacklevel=2)
        try:
            stats = json.loads(data)
        except (ValueError, RecursionError) as exc:
            first = " ".join(str(exc).split())[:200]
            raise FormatError(f"{self.root}/{path}: not valid JSON ({first})") from None
        if not isinstance(stats, dict) or not isinstance(stats.get("global", {}), dict):
            raise FormatError(f"{self.root}/{path}: not a stats document (an object with"
                              " 'global' feature entries)")
        return stats

    # --------------------------------------------------------------------------- selection
    def select(
        self,
        *,
        robot: str | Iterable[str] | None = None,
        terrain: str | Iterable[str] | None = None,
        skill: str | Iterable[str] | None = None,
        success: bool | None = None,
        episodes: Iterable[int] | None = None,
        terrain_kind: str | Iterable[str] | None = None,
    ) -> Dataset:
        """A new Dataset holding only the matching episodes (no data is read)."""
        mask = np.ones(len(self.episodes), bool)

        def match(column: str, value: str | Iterable[str]) -> np.ndarray:
            values = {value} if isinstance(value, str) else set(value)
            col = np.asarray(self.episodes[column].to_pylist(), dtype=object)
            return np.isin(col, list(values))

        if robot is not None:
            mask &= match("robot_id", robot)
        if terrain is not None:

            names = [terrain] if isinstance(terrain, str) else list(terrain)
            mask &= match("terrain", [str(TerrainSpec.parse(t)) for t in names])
        if terrain_kind is not None:
            kinds = {terrain_kind} if isinstance(terrain_kind, str) else set(terrain_kind)
            col = [t.split(":")[0] for t in self.episodes["terrain"].to_pylist()]
            mask &= np.isin(np.asarray(col, dtype=object), list(kinds))
        if skill is not None:
            mask &= match("skill", skill)
        if success is not None:
            mask &= self.episodes["success"].to_numpy(zero_copy_only=False) == bool(success)
        if episodes is not None:
            mask &= np.isin(self.episode_indices, np.fromiter(episodes, np.int64))
        sub = Dataset(
            self.uri, self.fs, self.root, self.manifest, self.episodes.filter(pa.array(mask)),
            shard_locator=self._shard_locator,
        )
        sub._shard_cache = self._shard_cache
        if "stats" in self.__dict__:  # stats.json describes the dataset: share, don't re-read
            sub.__dict__["stats"] = self.__dict__["stats"]
        return sub

    def split(self, fraction: float, *, seed: int = 0) -> tuple[Dataset, Dataset]:
        """Split episodes into two disjoint random selections (e.g. train / held-out)."""
        rng = np.random.default_rng(seed)
        idx = rng.permutation(self.episode_indices)
        k = int(round(len(idx) * fraction))
        return self.select(episodes=idx[:k]), self.select(episodes=idx[k:])

    # -------------------------------------------------------------------------------- data
    def _row(self, episode_index: int) -> int:
        pos = np.nonzero(self.episode_indices == episode_index)[0]
        if len(pos) == 0:
            raise SelectionError(f"{self.uri}: episode {episode_index} is not in this selection")
        return int(pos[0])

    def shard_table(self, shard: int, columns: Sequence[str] | None = None) -> pa.Table:
        """Read one whole shard, verifying its row count against the manifest.

        The last :data:`SHARD_CACHE_SIZE` shards read are kept (shared with selections);
        ``columns`` selects from the cached table.
        """
        cache = self._shard_cache
        if shard in cache:
            cache.move_to_end(shard)
        else:
            info = self.manifest.shards[shard]
            cache[shard] = self._checked_rows(self._shard_locator.read(shard, info), info, None)
            while len(cache) > SHARD_CACHE_SIZE:
                cache.popitem(last=False)
        table = cache[shard]
        return table.select(list(columns)) if columns is not None else table

    def shard_columns(self, shard: int, columns: Sequence[str]) -> pa.Table:
        """Only ``columns`` of one shard: from the cache if it holds the shard, else read
        (uncached) through the locator's ``read_columns`` when it has one."""
        if shard in self._shard_cache:
            return self._shard_cache[shard].select(list(columns))
        info = self.manifest.shards[shard]
        read_columns = getattr(self._shard_locator, "read_columns", None)
        if read_columns is not None:
            table = read_columns(shard, info, list(columns))
        else:
            table = self._shard_locator.read(shard, info).select(list(columns))
        return self._checked_rows(table, info, columns)

    def _checked_rows(self, table: pa.Table, info: Any, columns: Sequence[str] | None) -> pa.Table:
        """Refuse a shard whose row count, columns or column types differ from the manifest
        (``columns``: the ones that must be there; None = every frame column and feature)."""
        if len(table) != info.rows:
            raise FormatError(f"{info.path}: {len(table)} rows, the manifest says {info.rows}")
        specs = {**FRAME_COLUMNS, **self.features}
        for name in specs if columns is None else columns:
            if name not in specs:
                continue
            if name not in table.column_names:
                raise FormatError(f"{info.path}: column '{name}' is missing")
            column = table[name]
            if column.null_count:
                raise FormatError(f"{info.path}: column '{name}' has null values")
            same = conformed(column, specs[name])
            if same is None:
                raise FormatError(f"{info.path}: column '{name}' has type {column.type},"
                                  f" the manifest says {arrow_type(specs[name])}")
            if same is not column:  # a list form of the feature's fixed-size list
                table = table.set_column(table.column_names.index(name), name, same)
        return table

    def episode(
        self, episode_index: int, features: Sequence[str] | None = None
    ) -> dict[str, np.ndarray]:
        """All frames of one episode as numpy arrays (``[L, width]`` or ``[L]``)."""
        row = self._row(episode_index)
        shard = int(self.episodes["shard"][row].as_py())
        offset = int(self.episodes["row_offset"][row].as_py())
        length = int(self.episodes["length"][row].as_py())
        names = list(FRAME_COLUMNS) + list(self.features) if features is None else list(features)
        table = self.shard_table(shard).slice(offset, length)
        specs = {**FRAME_COLUMNS, **self.features}
        out = {}
        for n in names:
            if n not in specs:
                raise SelectionError(f"{self.uri}: no feature '{n}' (have: {list(self.features)})")
            out[n] = arrow_to_numpy(table[n], specs[n])
        if len(out.get("episode_index", [episode_index])) and "episode_index" in out:
            info = self.manifest.shards[shard]
            if out["episode_index"][0] != self.episode_indices[row] and info.source is None:
                raise FormatError(
                    f"{info.path}: rows at offset {offset} belong to episode "
                    f"{out['episode_index'][0]}, the episodes table says {episode_index}"
                )
        return out

    def iter_episodes(self, features: Sequence[str] | None = None):
        """Yield ``(record, arrays)`` for every selected episode, shard by shard."""
        rows = self.episode_rows()
        order = sorted(range(len(rows)), key=lambda i: (rows[i]["shard"], rows[i]["row_offset"]))
        for i in order:
            yield rows[i], self.episode(rows[i]["episode_index"], features)

    def columns(self, features: Sequence[str]) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Concatenate features of all selected episodes: ``({name: [N, w]}, starts)``.

        Frames are ordered as the episodes table; ``starts[i]`` is the first flat row of the
        i-th selected episode (``starts[-1] == N``).
        """
        specs = self._specs(features)
        total = self.num_frames
        out = {n: np.empty((total, specs[n].width) if specs[n].shape else (total,),
                           np.dtype(specs[n].dtype)) for n in features}
        return out, self.fill_columns(out)

    def fill_columns(self, targets: Mapping[str, np.ndarray]) -> np.ndarray:
        """Copy features of all selected episodes into caller-owned arrays; returns ``starts``.

        ``targets[name]`` is an array (or a view, e.g. columns of one packed matrix) with at
        least N rows of the feature's width; rows ``starts[i]:starts[i+1]`` receive the i-th
        selected episode. Shards are read one at a time, only the requested columns, and runs
        of consecutive frames are copied straight from arrow's buffers (no per-frame work).
        """
        specs = self._specs(targets)
        lengths = self.lengths.astype(np.int64)
        starts = np.zeros(len(lengths) + 1, np.int64)
        np.cumsum(lengths, out=starts[1:])
        if not len(lengths):
            return starts
        shards = primitive_numpy(self.episodes["shard"])
        offsets = primitive_numpy(self.episodes["row_offset"]).astype(np.int64)
        order = np.argsort(shards, kind="stable")
        split_at = np.flatnonzero(np.diff(shards[order])) + 1
        per_column = hasattr(self._shard_locator, "read_columns")  # else one read per shard
        for rows in np.split(order, split_at):
            shard = int(shards[rows[0]])
            src, dst, n = merge_runs(offsets[rows], starts[rows], lengths[rows])
            table = None if per_column else self.shard_columns(shard, list(targets))
            for name, target in targets.items():
                column = (table if table is not None else self.shard_columns(shard, [name]))[name]
                copy_runs(column, specs[name], src, dst, n, target)
                del column
                if table is not None:
                    table = table.drop_columns([name])
        return starts

    def _specs(self, features: Iterable[str]) -> dict[str, FeatureSpec]:
        specs = {**FRAME_COLUMNS, **self.features}
        for n in features:
            if n not in specs:
                raise SelectionError(
                    f"{self.uri}: the dataset has no feature '{n}' (have: {list(self.features)})"
                )
        return specs

    def release(self) -> None:
        """Drop cached shard tables."""
        self._shard_cache.clear()


def open_local(uri: str | os.PathLike) -> Dataset:
    """Open a dataset in a local folder (or a ``file://`` URL); remote URLs go through
    :func:`locodata.dataset.opener.open_dataset`.

    The manifest and the episodes table are read as a consistent pair: when a writer commits
    between the two reads, the new pair is read instead.
    """
    text = os.fspath(uri)
    fs, root = split_uri(text[len("file://"):] if text.startswith("file://") else text)
    manifest_path = f"{root}/{MANIFEST_NAME}"
    if not fs.exists(manifest_path):
        raise FormatError(f"{manifest_path}: no locodata manifest here")
    for attempt in range(OPEN_RETRIES):
        raw = _read_manifest_bytes(fs, manifest_path)
        manifest = parse_manifest(raw, manifest_path)
        try:
            episodes, problem = load_episodes(fs, root, manifest)
        except FormatError:
            problem, episodes = "unreadable", None
        if problem is None or attempt == OPEN_RETRIES - 1:
            break
        # A writer may have committed between our manifest and episodes reads: if the
        # manifest moved on, read the new pair instead of repairing a stale view.
        if _read_manifest_bytes(fs, manifest_path) == raw:
            break
        time.sleep(0.02 * (attempt + 1))
    if episodes is None:
        episodes, problem = load_episodes(fs, root, manifest)
    if problem is not None:
        warnings.warn(f"{root}/{manifest.episodes_file.path}: {problem}; using the episode records"
                      " embedded in the shards instead (DatasetWriter(path, mode='append')"
                      " repairs the file)", RuntimeWarning, stacklevel=2)
    return Dataset(text, fs, root, manifest, episodes)


def _read_manifest_bytes(fs: Any, manifest_path: str) -> bytes:
    try:
        with fs.open(manifest_path, "rb") as f:
            return f.read()
    except FileNotFoundError:
        raise FormatError(f"{manifest_path}: no locodata manifest here") from None
    except OSError as exc:
        raise FormatError(f"{manifest_path}: cannot read ({exc.strerror or exc})") from None


def manifest_sha256(ds: Dataset) -> str:
    """The sha256 of the dataset's ``locodata.json`` as it is stored now (what a run or a view
    records to notice later that the dataset changed)."""
    return sha256_bytes(ds.fs.cat_file(f"{ds.root}/{MANIFEST_NAME}"))
