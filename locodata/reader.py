"""Reading datasets: ``locodata.open(uri)`` for a local path or any fsspec URL.

Example:
    >>> ds = locodata.open("pool/")                         # doctest: +SKIP
    >>> stairs = ds.select(robot="go1", skill="stair", success=True)   # doctest: +SKIP
    >>> ep = stairs.episode(stairs.episode_indices[0])      # doctest: +SKIP
    >>> ep["joint_pos"].shape                                # doctest: +SKIP
    (1000, 12)
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import ValidationError

from locodata.errors import FormatError, SelectionError, VersionError
from locodata.features import FRAME_COLUMNS
from locodata.io import (
    MANIFEST_NAME,
    STATS_NAME,
    check_relative,
    sha256_bytes,
    split_uri,
)
from locodata.models import FORMAT_NAME, FORMAT_VERSION, FeatureSpec, Manifest, RobotSpec
from locodata.tables import (
    EPISODE_COLUMNS,
    SHARD_EPISODES_KEY,
    arrow_to_numpy,
    arrow_type,
    episode_rows_to_table,
    primitive_numpy,
)

MAX_MANIFEST_BYTES = 64 * 1024 * 1024
#: Whole shard tables kept in memory by ``Dataset.shard_table`` (least recently used dropped).
SHARD_CACHE_SIZE = 2
SUPPORTED_MAJOR = int(FORMAT_VERSION.split(".")[0])


def parse_manifest(data: bytes, where: str) -> Manifest:
    """Parse and check manifest bytes; errors name ``where`` and the first problem."""
    if len(data) > MAX_MANIFEST_BYTES:
        raise FormatError(f"{where}: manifest is larger than {MAX_MANIFEST_BYTES} bytes")
    try:
        obj = json.loads(data)
    except (ValueError, RecursionError, UnicodeDecodeError) as exc:
        raise FormatError(f"{where}: not valid JSON ({' '.join(str(exc).split())})") from None
    if not isinstance(obj, dict):
        raise FormatError(f"{where}: the manifest must be a JSON object")
    if obj.get("format") != FORMAT_NAME:
        raise FormatError(f"{where}: not a locodata manifest (format={obj.get('format')!r})")
    version = obj.get("format_version")
    if isinstance(version, str) and version.split(".")[0].isdigit():
        major = int(version.split(".")[0])
        if major > SUPPORTED_MAJOR:
            raise VersionError(
                f"{where}: format_version {version} is newer than this locodata supports "
                f"({FORMAT_VERSION}); upgrade locodata (pip install -U locodata)"
            )
    if newer_minor(version):  # a 1.y reader reads any 1.z: fields added later are ignored
        obj = json.loads(data)
        unknown_fields(obj, Manifest, prune=True)
    try:
        manifest = Manifest.model_validate(obj)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise FormatError(f"{where}: manifest field '{loc}': {err['msg']}") from None
    except RecursionError:
        raise FormatError(f"{where}: manifest is nested too deeply") from None
    for s in manifest.shards:
        check_relative(s.path, what=f"{where}: shard")
        if s.source is not None and (
            manifest.provenance is None or s.source >= len(manifest.provenance.sources)
        ):
            raise FormatError(
                f"{where}: shard '{s.path}' names source {s.source}, which is not listed"
            )
    check_relative(manifest.episodes_file.path, what=f"{where}: episodes_file")
    if manifest.stats is not None:
        check_relative(manifest.stats.path, what=f"{where}: stats")
    return manifest


def newer_minor(version: Any) -> bool:
    """True for ``MAJOR.MINOR`` of this major version with a newer minor than this locodata's."""
    parts = version.split(".") if isinstance(version, str) else []
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        return False
    mine = [int(p) for p in FORMAT_VERSION.split(".")]
    return int(parts[0]) == mine[0] and int(parts[1]) > mine[1]


def unknown_fields(obj: Any, model: type, *, prune: bool = False, path: str = "") -> list[str]:
    """Dotted paths of keys in ``obj`` that ``model`` (a pydantic model) does not define,
    following nested models, lists and dicts of models; ``prune`` deletes them in place."""
    import typing

    from pydantic import BaseModel

    def models_in(annotation: Any) -> list[tuple[str, type]]:
        origin, args = typing.get_origin(annotation), typing.get_args(annotation)
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            return [("", annotation)]
        if origin in (list, dict):
            inner = args[-1] if args else None
            return [("[]" if origin is list else "{}", m) for _, m in models_in(inner)]
        return [m for a in args for m in models_in(a)]  # Optional / Union

    if not isinstance(obj, dict):
        return []
    found = []
    for key in list(obj):
        field = model.model_fields.get(key)
        where = f"{path}.{key}" if path else key
        if field is None:
            found.append(where)
            if prune:
                del obj[key]
            continue
        for kind, sub in models_in(field.annotation):
            value = obj[key]
            if kind == "[]" and isinstance(value, list):
                items = [(f"{where}[{i}]", v) for i, v in enumerate(value)]
            elif kind == "{}" and isinstance(value, dict):
                items = [(f"{where}.{k}", v) for k, v in value.items()]
            else:
                items = [(where, value)] if kind == "" else []
            for item_path, item in items:
                found += unknown_fields(item, sub, prune=prune, path=item_path)
    return found


def load_manifest(path: str | os.PathLike) -> Manifest:
    """Read ``locodata.json`` from a local path."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{p}: no locodata manifest here") from None
    except OSError as exc:
        raise FormatError(f"{p}: cannot read ({exc.strerror})") from None
    return parse_manifest(data, str(p))


class Dataset:
    """An opened dataset, or a selection of its episodes (``select`` returns a new one).

    Attributes:
        uri: where it was opened from.
        manifest: the parsed ``locodata.json``.
        episodes: the episodes table (pyarrow) of the selected episodes.
    """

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
        self._shard_locator = shard_locator or _DirectShardLocator(self)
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
            from locodata.terrain import TerrainSpec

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
            column, want = table[name], arrow_type(specs[name])
            if column.type != want:
                raise FormatError(f"{info.path}: column '{name}' has type {column.type},"
                                  f" the manifest says {want}")
            if column.null_count:
                raise FormatError(f"{info.path}: column '{name}' has null values")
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
            src, dst, n = _merge_runs(offsets[rows], starts[rows], lengths[rows])
            table = None if per_column else self.shard_columns(shard, list(targets))
            for name, target in targets.items():
                column = (table if table is not None else self.shard_columns(shard, [name]))[name]
                _copy_runs(column, specs[name], src, dst, n, target)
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


def _merge_runs(
    src: np.ndarray, dst: np.ndarray, length: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge row runs ``(src, dst, length)`` that continue each other in both source and
    destination into maximal runs (a whole dataset read in order becomes one run per shard)."""
    if len(src) > 1:
        cont = (src[1:] == src[:-1] + length[:-1]) & (dst[1:] == dst[:-1] + length[:-1])
        heads = np.concatenate([[0], np.flatnonzero(~cont) + 1])
        return src[heads], dst[heads], np.add.reduceat(length, heads)
    return src, dst, length


def _copy_runs(
    column: pa.ChunkedArray | pa.Array,
    spec: FeatureSpec,
    src: np.ndarray,
    dst: np.ndarray,
    length: np.ndarray,
    target: np.ndarray,
) -> None:
    """``target[dst:dst+n] = column[src:src+n]`` for every run, chunk by chunk, zero-copy reads."""
    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    chunks = [c for c in chunks if len(c)]
    bounds = np.zeros(len(chunks) + 1, np.int64)
    np.cumsum([len(c) for c in chunks], out=bounds[1:])
    views: dict[int, np.ndarray] = {}
    for s, d, n in zip(src.tolist(), dst.tolist(), length.tolist(), strict=False):
        k = int(np.searchsorted(bounds, s, side="right")) - 1
        while n > 0:
            if k not in views:
                views[k] = arrow_to_numpy(chunks[k], spec)
            lo = s - int(bounds[k])
            take = min(n, int(bounds[k + 1]) - s)
            target[d : d + take] = views[k][lo : lo + take]
            s, d, n, k = s + take, d + take, n - take, k + 1


class _DirectShardLocator:
    """Reads shards straight from the dataset (or its sources, for views)."""

    def __init__(self, ds: Dataset) -> None:
        self.ds = ds
        self._source_roots: dict[int, tuple[Any, str]] = {}

    def path(self, info) -> tuple[Any, str]:
        if info.source is None:
            return self.ds.fs, f"{self.ds.root}/{info.path}"
        if info.source not in self._source_roots:
            src = self.ds.manifest.provenance.sources[info.source]
            fs, root = resolve_source(self.ds.root, src.uri)
            check_source_unchanged(fs, root, src.uri, src.manifest_sha256, where=self.ds.uri)
            self._source_roots[info.source] = (fs, root)
        fs, root = self._source_roots[info.source]
        return fs, f"{root}/{info.path}"

    def read(self, shard: int, info) -> pa.Table:
        return self.read_columns(shard, info, None)

    def read_columns(self, shard: int, info, columns: Sequence[str] | None) -> pa.Table:
        """The shard's table, only ``columns`` (all when None); local files memory-mapped."""
        fs, path = self.path(info)
        try:  # ParquetFile, not read_table: that would load pyarrow.dataset (~50 MB resident)
            if _is_local_fs(fs):
                parquet = pq.ParquetFile(path, memory_map=True)
                return parquet.read(columns=columns, use_threads=False)
            with fs.open(path, "rb") as f:
                return pq.ParquetFile(f).read(columns=columns, use_threads=False)
        except FileNotFoundError:
            if info.source is None and self._replaced_since_open(info):
                raise FormatError(f"{path}: a writer compacted the dataset after it was opened"
                                  " (its shards were merged); open it again") from None
            raise FormatError(f"{path}: shard listed in the manifest is missing") from None
        except (pa.ArrowException, OSError, KeyError, ValueError) as exc:  # incl. bad UTF-8
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise FormatError(f"{path}: unreadable shard ({first})") from None

    def _replaced_since_open(self, info) -> bool:
        """True when the manifest on disk no longer lists ``info`` (a writer compacted)."""
        try:
            with self.ds.fs.open(f"{self.ds.root}/{MANIFEST_NAME}", "rb") as f:
                current = parse_manifest(f.read(), MANIFEST_NAME)
        except (OSError, FormatError):
            return False
        return info.path not in {s.path for s in current.shards if s.source is None}


def _is_local_fs(fs: Any) -> bool:
    protocol = getattr(fs, "protocol", "")
    protocols = (protocol,) if isinstance(protocol, str) else tuple(protocol)
    return "file" in protocols or "local" in protocols


def check_source_unchanged(fs: Any, root: str, uri: str, sha256: str, *, where: str) -> None:
    """Refuse a view source whose manifest no longer has the hash recorded at composition."""
    from locodata.io import sha256_bytes

    try:
        with fs.open(f"{root}/{MANIFEST_NAME}", "rb") as f:
            data = f.read()
    except (FileNotFoundError, OSError):
        raise FormatError(f"{where}: source {uri} is unreachable (no manifest there)") from None
    if sha256_bytes(data) != sha256:
        raise FormatError(
            f"{where}: source {uri} has changed since this view was composed (manifest hash"
            " mismatch); compose again or use --materialize"
        )


def resolve_source(view_root: str, uri: str) -> tuple[Any, str]:
    """A view's source URI: absolute/URL as is, relative paths against the view's folder."""
    if "://" in uri or os.path.isabs(uri):
        return split_uri(uri)
    return split_uri(os.path.normpath(os.path.join(view_root, uri)))


def open_dataset(
    uri: str | os.PathLike,
    *,
    cache_dir: str | os.PathLike | None = None,
    storage_options: dict[str, Any] | None = None,
) -> Dataset:
    """Open a dataset from a local directory or any fsspec URL.

    Remote URLs (``hf://``, ``s3://`` …) read the manifest and episodes table first and fetch
    shards only when a selection needs them (see :mod:`locodata.remote`); ``storage_options``
    go to the remote filesystem (e.g. ``{"endpoint_url": ...}`` for an S3-compatible store).
    """
    text = os.fspath(uri)
    remote = "://" in text and not text.startswith("file://")
    if remote:
        from locodata.remote import open_remote

        return open_remote(text, cache_dir=cache_dir, storage_options=storage_options)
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


OPEN_RETRIES = 8


def _read_manifest_bytes(fs: Any, manifest_path: str) -> bytes:
    try:
        with fs.open(manifest_path, "rb") as f:
            return f.read()
    except FileNotFoundError:
        raise FormatError(f"{manifest_path}: no locodata manifest here") from None
    except OSError as exc:
        raise FormatError(f"{manifest_path}: cannot read ({exc.strerror or exc})") from None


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
    missing = [c for c in EPISODE_COLUMNS if c not in table.column_names]
    if missing:
        raise FormatError(f"{path}: missing column(s) {missing}")
    nulls = [c for c in EPISODE_COLUMNS if c != "seed" and table[c].null_count]
    if nulls:
        raise FormatError(f"{path}: null values in column(s) {nulls}")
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
