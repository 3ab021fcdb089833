"""DatasetWriter: refuses bad data at the door and never leaves a broken dataset behind.

Durability model (see docs/format.md, "Writing"): finished episodes are committed in small
shards (by default after every episode) under an exclusive lock, each commit writing the
shard, then the episodes table, then the manifest, every file via temp + fsync + rename. A
process killed at any moment therefore loses at most the episode in flight. On close, small
shards are compacted into shards of up to ``shard_size_mb`` and stats/card are written.

Example:
    >>> import numpy as np, locodata
    >>> with locodata.DatasetWriter("/tmp/doc-ds", robots=["go1"], mode="overwrite") as w:
    ...     w.begin_episode(robot_id="go1", terrain="flat", command=(0.5, 0, 0), seed=0)
    ...     w.add_steps(**{k: np.zeros((10, f.width), np.float32)
    ...                    for k, f in w.features.items()})
    ...     _ = w.end_episode(success=True, termination="time_limit")
    >>> locodata.open("/tmp/doc-ds").num_episodes
    1
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import shutil
import uuid
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata import __version__
from locodata.errors import RobotError, WriterError
from locodata.features import FRAME_COLUMNS, feature_table
from locodata.io import (
    CARD_NAME,
    DATA_DIR,
    EPISODES_NAME,
    MANIFEST_NAME,
    STATS_NAME,
    atomic_write_bytes,
    atomic_write_json,
    sha256_bytes,
    sha256_file,
)
from locodata.models import (
    Counts,
    FeatureSpec,
    FileInfo,
    Manifest,
    Provenance,
    RobotSpec,
    ShardInfo,
    StatsInfo,
)
from locodata.tables import (
    EPISODE_SCHEMA,
    SHARD_EPISODES_KEY,
    episode_rows_to_table,
    frame_schema,
    numpy_to_arrow,
)
from locodata.terrain import TerrainSpec

LOCK_NAME = ".locodata.lock"
#: A commit that leaves this many small shards merges them (keeps manifests and commits small).
COMPACT_AFTER_SMALL_SHARDS = 64
TERMINAL_REASONS = {"fall", "success", "terminated", "contact", "tilt", "error"}
WriteMode = Literal["create", "append", "overwrite"]


@contextlib.contextmanager
def dataset_lock(root: Path) -> Iterator[None]:
    """Exclusive inter-process lock on a dataset directory (flock on ``.locodata.lock``)."""
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd = os.open(root / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        from locodata.io import storage_error

        raise storage_error(root / LOCK_NAME, exc) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@dataclass
class _Episode:
    record: dict[str, Any]
    columns: dict[str, list[np.ndarray]] = field(default_factory=dict)
    length: int = 0


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def _shard_number(path: str) -> int:
    stem = Path(path).stem
    return int(stem.split("-")[-1]) if stem.startswith("shard-") else -1


class DatasetWriter:
    """Write episodes into a locodata dataset directory.

    Args:
        path: dataset directory (local).
        fps: control rate of the frames (Hz); default 50 for a new dataset, the stored rate
            when appending (a different value is refused).
        robots: RobotSpecs or registered ids of every robot that will appear.
        features: optional feature names (see ``locodata.features.OPTIONAL_FEATURES``) or a
            full ``{name: FeatureSpec}`` table added to the required ones.
        mode: ``create`` (fail if a dataset exists), ``append`` (continue an existing one,
            repairing an interrupted commit) or ``overwrite``.
        shard_size_mb: target maximum shard size after compaction.
        commit_every: commit after this many finished episodes (1 = lose at most the episode
            in flight).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        fps: float | None = None,
        robots: Iterable[RobotSpec | str] = (),
        features: Iterable[str] | Mapping[str, FeatureSpec] | None = None,
        name: str | None = None,
        description: str = "",
        license: str = "CC-BY-4.0",
        mode: WriteMode = "create",
        shard_size_mb: float = 100.0,
        commit_every: int = 1,
        provenance: Provenance | None = None,
        extra: dict[str, Any] | None = None,
        compact_on_close: bool = True,
        compute_stats: bool = True,
    ) -> None:
        from locodata import robots as registry

        self.root = Path(path)
        self.mode = mode
        self.shard_size_bytes = int(shard_size_mb * 1e6)
        self.commit_every = max(1, int(commit_every))
        self.compact_on_close = compact_on_close
        self.compute_stats = compute_stats
        self._writer_id = uuid.uuid4().hex[:8]
        self._pending: list[_Episode] = []
        self._pending_bytes = 0
        self._current: _Episode | None = None
        self._closed = False
        self._committed_here = 0

        if mode not in ("create", "append", "overwrite"):
            raise WriterError(f"{self.root}: unknown mode '{mode}' (create, append, overwrite)")
        if fps is not None and not (np.isfinite(fps) and fps > 0):
            raise WriterError(f"{self.root}: fps must be a positive number, got {fps}")
        if mode == "create" and (self.root / MANIFEST_NAME).exists():
            raise WriterError(f"{self.root}: a dataset exists already (use mode='append')")
        if mode == "overwrite" and self.root.exists():
            if self.root.is_dir() and not (self.root / MANIFEST_NAME).exists() and any(
                self.root.iterdir()
            ):
                raise WriterError(f"{self.root}: not a locodata dataset; refusing to overwrite it")
            shutil.rmtree(self.root)
        if self.root.exists() and not self.root.is_dir():
            raise WriterError(f"{self.root}: exists and is not a directory")

        specs = {}
        for r in robots:
            spec = r if isinstance(r, RobotSpec) else registry.get(r)
            specs[spec.id] = spec
        new_features = feature_table(features) if features is not None else None
        for fname in new_features or {}:
            if fname in FRAME_COLUMNS or not fname.isidentifier():
                raise WriterError(f"{self.root}: '{fname}' cannot be a feature name (reserved"
                                  " or not an identifier)")
        # decided under the lock, so two processes creating one dataset agree on who made it
        with dataset_lock(self.root):
            if (self.root / MANIFEST_NAME).exists():
                if mode == "create":  # another process created it since the check above
                    raise WriterError(f"{self.root}: a dataset exists already (use mode='append')")
                self._adopt(repair(self.root), specs, new_features, fps)
            else:
                self.fps = float(fps or 50.0)
                self.features = new_features or feature_table(None)
                self.robots = specs
                self._meta = {
                    "name": name or self.root.name,
                    "description": description,
                    "license": license,
                    "created": _now(),
                    "provenance": provenance,
                    "extra": dict(extra or {}),
                    "roles": None,
                    "setting": None,
                    "fps": self.fps,
                }
                self._write_empty()
        self._schema = frame_schema(self.features)

    def _adopt(
        self,
        manifest: Manifest,
        specs: Mapping[str, RobotSpec],
        features: Mapping[str, FeatureSpec] | None,
        fps: float | None,
    ) -> None:
        """Continue an existing dataset: check the requested fps, features and robots."""
        if fps is not None and abs(fps - manifest.fps) > 1e-9:
            raise WriterError(f"{self.root}: fps {fps} differs from the dataset's {manifest.fps}")
        self.fps = manifest.fps
        self.features = dict(manifest.features)
        if features is not None and set(features) != set(self.features):
            raise WriterError(
                f"{self.root}: features {sorted(features)} differ from the dataset's"
                f" {sorted(self.features)}"
            )
        self.robots = dict(manifest.robots)
        for rid, spec in specs.items():
            if rid in self.robots and self.robots[rid] != spec:
                raise RobotError(f"{self.root}: robot '{rid}' differs from the stored spec")
            self.robots[rid] = spec
        self._meta = _meta_of(manifest)

    # ----------------------------------------------------------------------------- episodes
    def add_robot(self, spec: RobotSpec | str) -> RobotSpec:
        """Declare another robot before writing its episodes."""
        from locodata import robots as registry

        spec = spec if isinstance(spec, RobotSpec) else registry.get(spec)
        if spec.id in self.robots and self.robots[spec.id] != spec:
            raise RobotError(f"robot '{spec.id}' already declared with a different spec")
        self.robots[spec.id] = spec
        return spec

    def begin_episode(
        self,
        *,
        robot_id: str,
        terrain: str | TerrainSpec = "flat",
        skill: str | None = None,
        expert: str = "",
        command: Iterable[float] = (0.0, 0.0, 0.0),
        seed: int | None = None,
        perturbation: dict[str, Any] | None = None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        """Start an episode. Raises if one is already open or the robot is undeclared."""
        self._check_open()
        if self._current is not None:
            raise WriterError("begin_episode: the previous episode was not ended")
        if robot_id not in self.robots:
            raise WriterError(
                f"begin_episode: robot '{robot_id}' is not declared (add_robot it first)"
            )
        t = terrain if isinstance(terrain, TerrainSpec) else TerrainSpec.parse(terrain)
        try:
            cmd = [float(c) for c in command]
        except (TypeError, ValueError):
            raise WriterError(f"begin_episode: command must be 3 finite numbers, got"
                              f" {command!r:.60}") from None
        if len(cmd) != 3 or not all(np.isfinite(cmd)):
            raise WriterError(f"begin_episode: command must be 3 finite numbers, got {cmd}")
        _check_episode_fields(skill, expert, seed, perturbation, extra)
        self._current = _Episode(
            record={
                "robot_id": robot_id,
                "terrain": str(t),
                "terrain_params": t.to_json(),
                "skill": skill or t.skill,
                "expert": expert,
                "command": cmd,
                "seed": None if seed is None else int(seed),
                "perturbation": perturbation or {},
                "extra": extra or {},
            },
            columns={k: [] for k in self.features},
        )

    def add_step(self, **signals: Any) -> None:
        """Add one frame: each feature as a 1-D array (or scalar)."""
        self.add_steps(**{k: np.asarray(v)[None, ...] for k, v in signals.items()})

    def add_steps(self, **signals: Any) -> None:
        """Add frames: each feature as a ``[T, width]`` array (``[T]`` for scalars)."""
        ep = self._require_episode("add_steps")
        missing = [k for k in self.features if k not in signals]
        unknown = [k for k in signals if k not in self.features]
        if unknown:
            raise WriterError(f"add_steps at step {ep.length}: unknown feature(s) {unknown}"
                              f" (declared: {list(self.features)})")
        if missing:
            raise WriterError(f"add_steps at step {ep.length}: missing feature(s) {missing}")
        n = None
        checked = {}
        for name, spec in self.features.items():
            try:
                arr = np.asarray(signals[name])
            except (ValueError, TypeError) as exc:
                raise WriterError(f"feature '{name}' at step {ep.length}: not an array"
                                  f" ({' '.join(str(exc).split())})") from None
            if arr.dtype.kind not in "fiub":
                raise WriterError(
                    f"feature '{name}' at step {ep.length}: dtype {arr.dtype} is not numeric"
                )
            if spec.dtype != "bool" and arr.dtype.kind == "b":
                arr = arr.astype(np.float32)
            want = tuple(spec.shape)
            if arr.ndim == len(want):
                arr = arr[None, ...]
            if arr.shape[1:] != want:
                raise WriterError(
                    f"feature '{name}' at step {ep.length}: shape {arr.shape[1:]}, expected {want}"
                )
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise WriterError(
                    f"add_steps: feature '{name}' has {arr.shape[0]} steps, others have {n}"
                )
            checked[name] = _cast_checked(arr, np.dtype(spec.dtype), name, ep.length)
        for name, arr in checked.items():
            ep.columns[name].append(arr)
        ep.length += int(n or 0)

    def end_episode(
        self,
        *,
        success: bool,
        termination: str = "time_limit",
        terminated: bool | None = None,
    ) -> int:
        """Finish the episode; returns how many episodes this writer has finished so far."""
        ep = self._require_episode("end_episode")
        if ep.length == 0:
            self._current = None
            raise WriterError("end_episode: the episode has no steps")
        ep.record.update(
            success=bool(success),
            termination=str(termination),
            length=ep.length,
        )
        if terminated is None:
            terminated = termination in TERMINAL_REASONS
        ep.record["_terminated"] = bool(terminated)
        ep.columns = {k: [np.concatenate(v, axis=0)] for k, v in ep.columns.items()}
        self._pending.append(ep)
        self._pending_bytes += sum(a[0].nbytes for a in ep.columns.values())
        self._current = None
        if len(self._pending) >= self.commit_every or self._pending_bytes >= self.shard_size_bytes:
            self.commit()
        return self._committed_here + len(self._pending)

    def abort_episode(self) -> None:
        """Drop the episode in flight (nothing of it is written)."""
        self._current = None

    # ------------------------------------------------------------------------------- commit
    def commit(self) -> None:
        """Make every finished episode durable (shard, episodes table, manifest)."""
        if not self._pending:
            return
        with dataset_lock(self.root):
            manifest = repair(self.root)  # another writer may have died mid-commit
            ep_file = self.root / manifest.episodes_file.path
            episodes = pq.read_table(ep_file) if manifest.counts.episodes else None
            next_ep = manifest.counts.episodes
            next_shard = _next_shard_number(self.root, manifest)
            groups = _group_by_size(self._pending, self.shard_size_bytes)
            new_rows: list[dict[str, Any]] = []
            new_shards: list[ShardInfo] = []
            for group in groups:
                shard_idx = len(manifest.shards) + len(new_shards)
                rows, info = self._write_shard(group, next_ep, next_shard, shard_idx)
                next_ep += len(group)
                next_shard += 1
                new_rows.extend(rows)
                new_shards.append(info)
            table = episode_rows_to_table(new_rows)
            if episodes is not None:
                old = episodes.select(EPISODE_SCHEMA.names).cast(EPISODE_SCHEMA)
                table = pa.concat_tables([old, table])
            robots = dict(manifest.robots)
            robots.update(self.robots)
            manifest = _write_tables(
                self.root,
                manifest,
                table,
                manifest.shards + new_shards,
                robots=robots,
                meta=self._meta,
                features=self.features,
            )
            row_bytes = frame_row_bytes(manifest.features)
            small = sum(s.source is None and shard_cost(s, row_bytes) < self.shard_size_bytes // 2
                        for s in manifest.shards)
            if self.compact_on_close and small >= COMPACT_AFTER_SMALL_SHARDS:
                compact(self.root, self.shard_size_bytes)
        self._committed_here += len(self._pending)
        self._pending = []
        self._pending_bytes = 0

    def _write_shard(
        self, group: list[_Episode], first_ep: int, number: int, shard_idx: int
    ) -> tuple[list[dict[str, Any]], ShardInfo]:
        names = list(FRAME_COLUMNS) + list(self.features)
        arrays: dict[str, list[np.ndarray]] = {k: [] for k in names}
        rows = []
        offset = 0
        for i, ep in enumerate(group):
            L = ep.length
            idx = first_ep + i
            arrays["episode_index"].append(np.full(L, idx, np.int64))
            frame = np.arange(L, dtype=np.int64)
            arrays["frame_index"].append(frame)
            arrays["timestamp"].append(frame / self.fps)
            term = np.zeros(L, bool)
            trunc = np.zeros(L, bool)
            (term if ep.record["_terminated"] else trunc)[-1] = True
            arrays["terminated"].append(term)
            arrays["truncated"].append(trunc)
            for k in self.features:
                arrays[k].append(ep.columns[k][0])
            rec = {k: v for k, v in ep.record.items() if not k.startswith("_")}
            rec.update(episode_index=idx, shard=shard_idx, row_offset=offset)
            rows.append(rec)
            offset += L
        specs = {**FRAME_COLUMNS, **self.features}
        columns = [numpy_to_arrow(np.concatenate(arrays[k]), specs[k]) for k in self._schema.names]
        meta_rows = episode_rows_to_table(rows).to_pylist()
        table = pa.Table.from_arrays(columns, schema=self._schema).replace_schema_metadata(
            {SHARD_EPISODES_KEY: json.dumps(meta_rows).encode(), b"locodata.format_version": b"1.0"}
        )
        rel = f"{DATA_DIR}/shard-{number:05d}.parquet"
        data = _parquet_bytes(table)
        atomic_write_bytes(self.root / rel, data)
        return rows, ShardInfo(path=rel, rows=offset, bytes=len(data), sha256=sha256_bytes(data))

    # -------------------------------------------------------------------------------- close
    def close(self) -> None:
        """Commit, compact small shards, compute stats and write the dataset card."""
        if self._closed:
            return
        self._current = None
        self.commit()
        with dataset_lock(self.root):
            if self.compact_on_close:
                compact(self.root, self.shard_size_bytes)
            if self.compute_stats:
                finalize(self.root)
        self._closed = True

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort_episode()
            if issubclass(exc_type, KeyboardInterrupt | WriterError):
                with contextlib.suppress(Exception):
                    self.commit()
                self._closed = True
                return
        self.close()

    # ------------------------------------------------------------------------------ helpers
    def _check_open(self) -> None:
        if self._closed:
            raise WriterError("the writer is closed")

    def _require_episode(self, what: str) -> _Episode:
        self._check_open()
        if self._current is None:
            raise WriterError(f"{what}: no episode in progress (call begin_episode first)")
        return self._current

    def _write_empty(self) -> None:
        empty = episode_rows_to_table([])
        manifest = None
        _write_tables(self.root, manifest, empty, [], robots=self.robots, meta=self._meta,
                      features=self.features)


# ----------------------------------------------------------------------------- module level
def _check_episode_fields(skill: Any, expert: Any, seed: Any, perturbation: Any,
                          extra: Any) -> None:
    """Refuse episode metadata the episodes table cannot store, naming the field."""
    if skill is not None and not isinstance(skill, str):
        raise WriterError(f"begin_episode: skill must be a string, got {type(skill).__name__}")
    if not isinstance(expert, str):
        raise WriterError(f"begin_episode: expert must be a string, got {type(expert).__name__}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
                             or not -(2**63) <= int(seed) < 2**63):
        raise WriterError(f"begin_episode: seed must be a 64-bit integer or None, got {seed!r:.40}")
    for name, value in (("perturbation", perturbation), ("extra", extra)):
        if value is None:
            continue
        try:
            if not isinstance(value, dict):
                raise TypeError
            json.dumps(value)
        except (TypeError, ValueError, RecursionError):
            raise WriterError(f"begin_episode: {name} must be a JSON object") from None


def _cast_checked(arr: np.ndarray, dtype: np.dtype, name: str, first_step: int) -> np.ndarray:
    """Cast ``[T, ...]`` values to the feature's dtype, refusing non-finite floats and values
    the cast would change (fractions or out-of-range numbers into ints, overflow to inf)."""
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.ascontiguousarray(arr, dtype=dtype)
        if dtype.kind == "f":
            bad = ~np.isfinite(out)
        elif dtype.kind in "iu":
            bad = out != arr
        else:
            return out
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        value = arr[where]
        if dtype.kind in "iu":
            problem = f"is not representable as {dtype}"
        else:
            problem = "is not finite" if not np.isfinite(value) else f"overflows {dtype}"
        elem = f" element {where[1]}" if len(where) > 1 else ""
        raise WriterError(
            f"feature '{name}' at step {first_step + where[0]}{elem}: value {value} {problem}"
        )
    return out


def _parquet_bytes(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", row_group_size=256 * 1024,
                   write_statistics=["episode_index", "frame_index"])
    return sink.getvalue().to_pybytes()


def _group_by_size(episodes: list[_Episode], limit: int) -> list[list[_Episode]]:
    groups: list[list[_Episode]] = [[]]
    size = 0
    for ep in episodes:
        nbytes = sum(a[0].nbytes for a in ep.columns.values())
        if groups[-1] and size + nbytes > limit:
            groups.append([])
            size = 0
        groups[-1].append(ep)
        size += nbytes
    return groups


def _read_manifest(root: Path) -> Manifest:
    from locodata.reader import load_manifest

    return load_manifest(root / MANIFEST_NAME)


def _next_shard_number(root: Path, manifest: Manifest) -> int:
    numbers = [_shard_number(s.path) for s in manifest.shards if s.source is None]
    data = root / DATA_DIR
    if data.exists():
        numbers += [_shard_number(p.name) for p in data.glob("shard-*.parquet")]
    return max(numbers, default=-1) + 1


def _write_tables(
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
    ep_bytes = _parquet_bytes(episodes.cast(EPISODE_SCHEMA))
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
    """Write ``locodata.json`` atomically (the last file of every commit)."""
    obj = manifest.model_dump(mode="json", exclude_none=False)
    return atomic_write_json(root / MANIFEST_NAME, obj)


def repair(root: Path) -> Manifest:
    """Bring a dataset interrupted mid-commit back to its last committed state.

    Removes temp files and shards no manifest references, and rebuilds ``episodes.parquet``
    from the shards' embedded episode records when it does not match the manifest. Call with
    the dataset lock held.
    """
    import fsspec

    from locodata.reader import episodes_from_shards

    manifest = _read_manifest(root)
    for tmp in list(root.glob(".*.tmp")) + list((root / DATA_DIR).glob(".*.tmp")):
        tmp.unlink(missing_ok=True)
    referenced = {s.path for s in manifest.shards if s.source is None}
    for shard in (root / DATA_DIR).glob("shard-*.parquet"):
        if f"{DATA_DIR}/{shard.name}" not in referenced:
            shard.unlink()
    ep_path = root / manifest.episodes_file.path
    if not ep_path.exists() or sha256_file(ep_path) != manifest.episodes_file.sha256:
        table = episodes_from_shards(fsspec.filesystem("file"), str(root), manifest)
        ep_bytes = _parquet_bytes(table)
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
    manifest = _read_manifest(root)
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
    next_number = _next_shard_number(root, manifest)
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
            {SHARD_EPISODES_KEY: json.dumps(meta_rows).encode(), b"locodata.format_version": b"1.0"}
        )
        rel = f"{DATA_DIR}/shard-{next_number:05d}.parquet"
        next_number += 1
        data = _parquet_bytes(merged)
        atomic_write_bytes(root / rel, data)
        new_shards.append(ShardInfo(path=rel, rows=len(merged), bytes=len(data),
                                    sha256=sha256_bytes(data)))
    episodes = episodes.set_column(
        episodes.schema.get_field_index("shard"), "shard", pa.array(shard_col, pa.int32())
    ).set_column(
        episodes.schema.get_field_index("row_offset"), "row_offset",
        pa.array(offset_col, pa.int64()),
    )
    new_manifest = _write_tables(
        root, manifest, episodes, new_shards, robots=manifest.robots,
        meta=_meta_of(manifest), features=manifest.features,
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


def _meta_of(manifest: Manifest) -> dict[str, Any]:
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
    from locodata.card import render_card
    from locodata.reader import open_dataset
    from locodata.stats import compute_stats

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
