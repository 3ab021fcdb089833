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
from collections.abc import Iterable, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import ValidationError

from locodata.errors import FormatError, SelectionError, VersionError
from locodata.features import FRAME_COLUMNS
from locodata.io import EPISODES_NAME, MANIFEST_NAME, STATS_NAME, check_relative, split_uri
from locodata.models import FORMAT_NAME, FORMAT_VERSION, Manifest, RobotSpec
from locodata.tables import EPISODE_COLUMNS, arrow_to_numpy

MAX_MANIFEST_BYTES = 64 * 1024 * 1024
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
            raise FormatError(f"{where}: shard '{s.path}' names source {s.source}, which is not listed")
    check_relative(manifest.episodes_file.path, what=f"{where}: episodes_file")
    if manifest.stats is not None:
        check_relative(manifest.stats.path, what=f"{where}: stats")
    return manifest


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
        self._shard_cache: dict[int, pa.Table] = {}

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
        return self.episodes["episode_index"].to_numpy()

    @cached_property
    def lengths(self) -> np.ndarray:
        return self.episodes["length"].to_numpy()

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
                r[k] = json.loads(r[k]) if r[k] else {}
        return rows

    @cached_property
    def stats(self) -> dict[str, Any] | None:
        """The parsed stats.json (None when the dataset has none yet)."""
        path = self.manifest.stats.path if self.manifest.stats else STATS_NAME
        try:
            with self.fs.open(f"{self.root}/{path}", "rb") as f:
                return json.loads(f.read())
        except FileNotFoundError:
            return None
        except ValueError as exc:
            raise FormatError(f"{self.root}/{path}: not valid JSON ({exc})") from None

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
        """Read one shard (cached), verifying it against the manifest's row count."""
        key = shard
        if key not in self._shard_cache:
            info = self.manifest.shards[shard]
            table = self._shard_locator.read(shard, info)
            if len(table) != info.rows:
                raise FormatError(
                    f"{info.path}: {len(table)} rows, the manifest says {info.rows}"
                )
            self._shard_cache[key] = table
        table = self._shard_cache[key]
        return table.select(list(columns)) if columns is not None else table

    def episode(self, episode_index: int, features: Sequence[str] | None = None) -> dict[str, np.ndarray]:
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
            if out["episode_index"][0] != self.episode_indices[row] and self.manifest.shards[shard].source is None:
                raise FormatError(
                    f"{self.manifest.shards[shard].path}: rows at offset {offset} belong to episode "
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
        specs = {**FRAME_COLUMNS, **self.features}
        for n in features:
            if n not in specs:
                raise SelectionError(
                    f"{self.uri}: the dataset has no feature '{n}' (have: {list(self.features)})"
                )
        shards = self.episodes["shard"].to_numpy()
        offsets = self.episodes["row_offset"].to_numpy()
        lengths = self.lengths
        starts = np.zeros(len(lengths) + 1, np.int64)
        np.cumsum(lengths, out=starts[1:])
        total = int(starts[-1])
        out = {n: np.empty((total, specs[n].width) if specs[n].shape else (total,),
                           np.dtype(specs[n].dtype)) for n in features}
        for shard in np.unique(shards):
            rows = np.nonzero(shards == shard)[0]
            table = self.shard_table(int(shard), features)
            for n in features:
                col = arrow_to_numpy(table[n], specs[n])
                src = np.concatenate([np.arange(offsets[r], offsets[r] + lengths[r]) for r in rows])
                dst = np.concatenate([np.arange(starts[r], starts[r + 1]) for r in rows])
                out[n][dst] = col[src]
        return out, starts

    def release(self) -> None:
        """Drop cached shard tables."""
        self._shard_cache.clear()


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
            self._source_roots[info.source] = resolve_source(self.ds.root, src.uri)
        fs, root = self._source_roots[info.source]
        return fs, f"{root}/{info.path}"

    def read(self, shard: int, info) -> pa.Table:
        fs, path = self.path(info)
        try:
            with fs.open(path, "rb") as f:
                return pq.read_table(f)
        except FileNotFoundError:
            raise FormatError(f"{path}: shard listed in the manifest is missing") from None
        except (pa.ArrowInvalid, OSError) as exc:
            raise FormatError(f"{path}: unreadable shard ({' '.join(str(exc).split())})") from None


def resolve_source(view_root: str, uri: str) -> tuple[Any, str]:
    """A view's source URI: absolute/URL as is, relative paths against the view's folder."""
    if "://" in uri or os.path.isabs(uri):
        return split_uri(uri)
    return split_uri(os.path.normpath(os.path.join(view_root, uri)))


def open_dataset(uri: str | os.PathLike, *, cache_dir: str | os.PathLike | None = None) -> Dataset:
    """Open a dataset from a local directory or any fsspec URL.

    Remote URLs (``hf://``, ``s3://`` …) read the manifest and episodes table first and fetch
    shards only when a selection needs them.
    """
    text = os.fspath(uri)
    remote = "://" in text and not text.startswith("file://")
    if remote:
        from locodata.remote import open_remote

        return open_remote(text, cache_dir=cache_dir)
    fs, root = split_uri(text[len("file://"):] if text.startswith("file://") else text)
    manifest_path = f"{root}/{MANIFEST_NAME}"
    if not fs.exists(manifest_path):
        raise FormatError(f"{manifest_path}: no locodata manifest here")
    with fs.open(manifest_path, "rb") as f:
        manifest = parse_manifest(f.read(), manifest_path)
    episodes = read_episodes_table(fs, f"{root}/{manifest.episodes_file.path}", manifest)
    return Dataset(text, fs, root, manifest, episodes)


def read_episodes_table(fs: Any, path: str, manifest: Manifest) -> pa.Table:
    """Read and sanity-check the episodes table against the manifest."""
    try:
        with fs.open(path, "rb") as f:
            table = pq.read_table(f)
    except FileNotFoundError:
        raise FormatError(f"{path}: episodes table is missing") from None
    except (pa.ArrowInvalid, OSError) as exc:
        raise FormatError(f"{path}: unreadable episodes table ({' '.join(str(exc).split())})") from None
    missing = [c for c in EPISODE_COLUMNS if c not in table.column_names]
    if missing:
        raise FormatError(f"{path}: missing column(s) {missing}")
    if len(table) != manifest.counts.episodes:
        raise FormatError(
            f"{path}: {len(table)} episodes, the manifest says {manifest.counts.episodes}"
            " (interrupted commit? reopen with DatasetWriter(mode='append') to repair)"
        )
    for col, typ in EPISODE_COLUMNS.items():
        if table[col].type != typ:
            try:
                table = table.set_column(table.schema.get_field_index(col), col, table[col].cast(typ))
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                raise FormatError(f"{path}: column '{col}' has type {table[col].type}, expected {typ}") from None
    shards = table["shard"].to_numpy()
    if len(shards) and (shards.min() < 0 or shards.max() >= len(manifest.shards)):
        raise FormatError(f"{path}: an episode points at a shard the manifest does not list")
    lengths = table["length"].to_numpy()
    offsets = table["row_offset"].to_numpy()
    if len(lengths) and (lengths.min() <= 0 or offsets.min() < 0):
        raise FormatError(f"{path}: episode lengths must be positive and row offsets non-negative")
    rows = np.array([s.rows for s in manifest.shards], np.int64)
    if len(lengths) and np.any(offsets + lengths > rows[shards]):
        bad = int(table["episode_index"][int(np.argmax(offsets + lengths > rows[shards]))].as_py())
        raise FormatError(f"{path}: episode {bad} extends past the end of its shard")
    return table
