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

The committed files (manifest, episodes table, lock) and the repair / compact / finalize
operations live in :mod:`locodata.dataset.commit`, the checks on incoming episodes in
:mod:`locodata.dataset.episode_fields`; their public names are re-exported here.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import shutil
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata import robots as registry
from locodata.dataset.commit import (
    compact,
    dataset_lock,
    dataset_meta,
    finalize,
    frame_row_bytes,
    next_shard_number,
    parquet_bytes,
    repair,
    shard_cost,
    write_episodes_and_manifest,
)
from locodata.dataset.episode_fields import cast_checked, check_episode_fields
from locodata.errors import RobotError, WriterError
from locodata.format.features import FRAME_COLUMNS, feature_table
from locodata.format.files import DATA_DIR, MANIFEST_NAME, atomic_write_bytes, sha256_bytes
from locodata.format.manifest import check_appendable
from locodata.format.models import (
    FORMAT_VERSION,
    FeatureSpec,
    Manifest,
    Provenance,
    RobotSpec,
    Role,
    ShardInfo,
)
from locodata.format.tables import (
    EPISODE_SCHEMA,
    SHARD_EPISODES_KEY,
    episode_rows_to_table,
    frame_schema,
    numpy_to_arrow,
)
from locodata.format.terrain import TerrainSpec

#: A commit that leaves this many small shards merges them (keeps manifests and commits small).
COMPACT_AFTER_SMALL_SHARDS = 64
TERMINAL_REASONS = {"fall", "success", "terminated", "contact", "tilt", "error", "off_course"}
WriteMode = Literal["create", "append", "overwrite"]


@dataclass
class _Episode:
    record: dict[str, Any]
    columns: dict[str, list[np.ndarray]] = field(default_factory=dict)
    length: int = 0


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


class DatasetWriter:
    """Write episodes into a locodata dataset directory.

    Args:
        path: dataset directory (local).
        fps: control rate of the frames (Hz); default 50 for a new dataset, the stored rate
            when appending (a different value is refused).
        robots: RobotSpecs or registered ids of every robot that will appear.
        features: optional feature names (see ``locodata.format.features.OPTIONAL_FEATURES``) or a
            full ``{name: FeatureSpec}`` table added to the required ones.
        mode: ``create`` (fail if a dataset exists), ``append`` (continue an existing one,
            repairing an interrupted commit) or ``overwrite``.
        shard_size_mb: target maximum shard size after compaction.
        commit_every: commit after this many finished episodes (1 = lose at most the episode
            in flight).
        provenance, extra: how the dataset was made; free-form metadata.
        roles, setting, created: a composed dataset's roles and setting, and a creation time
            other than now (a new dataset only).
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
        roles: dict[str, Role] | None = None,
        setting: str | None = None,
        created: str | None = None,
    ) -> None:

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
                check_appendable(self.root / MANIFEST_NAME)
                self._adopt(repair(self.root), specs, new_features, fps)
            else:
                self.fps = float(fps or 50.0)
                self.features = new_features or feature_table(None)
                self.robots = specs
                self._meta = {
                    "name": name or self.root.name,
                    "description": description,
                    "license": license,
                    "created": created or _now(),
                    "provenance": provenance,
                    "extra": dict(extra or {}),
                    "roles": roles,
                    "setting": setting,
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
        self._meta = dataset_meta(manifest)

    # ----------------------------------------------------------------------------- episodes
    def add_robot(self, spec: RobotSpec | str) -> RobotSpec:
        """Declare another robot before writing its episodes."""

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
        check_episode_fields(skill, expert, seed, perturbation, extra)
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
            checked[name] = cast_checked(arr, np.dtype(spec.dtype), name, ep.length)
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
            next_shard = next_shard_number(self.root, manifest)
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
            manifest = write_episodes_and_manifest(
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
            {SHARD_EPISODES_KEY: json.dumps(meta_rows).encode(),
             b"locodata.format_version": FORMAT_VERSION.encode()}
        )
        rel = f"{DATA_DIR}/shard-{number:05d}.parquet"
        data = parquet_bytes(table)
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
        write_episodes_and_manifest(self.root, manifest, empty, [], robots=self.robots,
                                    meta=self._meta, features=self.features)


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
