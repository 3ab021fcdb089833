"""LeRobot dataset v3.0 -> locodata.

Two cases:

- an export made by :func:`to_lerobot` (it has ``meta/locodata.json``): restored losslessly, the
  manifest, robots, episode records and every feature array equal to the original;
- any other LeRobot v3.0 dataset: its keys are mapped onto locodata features by a small mapping
  file (YAML or JSON, see docs/converters.md). A mapping that leaves a required feature or the
  robot unmapped is refused with one line listing everything that is missing.

Example mapping::

    robot: go1
    features:
      joint_pos: observation.state[0:12]
      joint_vel: observation.state[12:24]
      projected_gravity: observation.imu[3:6]
      base_ang_vel: observation.imu[0:3]
      command: [0.5, 0.0, 0.0]
      action: action
    terrain: flat
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from pydantic import ValidationError

from locodata import robots as registry
from locodata.converters.lerobot.source import LeRobotSource, open_lerobot, read_parquet
from locodata.converters.lerobot.spec import (
    LOCODATA_EXPORT_FORMAT,
    LOCODATA_META_PATH,
    lerobot_key,
)
from locodata.converters.staging import staged_output
from locodata.dataset.commit import write_manifest
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset
from locodata.dataset.writer import DatasetWriter
from locodata.errors import FormatError, LocoDataError
from locodata.format.features import OPTIONAL_FEATURES, REQUIRED_FEATURES
from locodata.format.files import check_relative, read_config_file
from locodata.format.models import FeatureSpec, Manifest, RobotSpec
from locodata.format.tables import EPISODE_COLUMNS, EPISODE_SCHEMA, check_episode_columns
from locodata.format.terrain import TerrainSpec

MAPPING_KEYS = {
    "robot",
    "features",
    "terrain",
    "terrain_by_task",
    "skill",
    "expert",
    "success",
    "name",
    "description",
}
_REF = re.compile(r"^\s*([^\[\]]+?)\s*(?:\[\s*([0-9:,\s]*)\s*\])?\s*$")


class MappingError(LocoDataError):
    """A LeRobot mapping file is malformed or does not cover what locodata needs."""


@dataclass(frozen=True)
class FeatureSource:
    """Where one locodata feature comes from: a LeRobot key (all or some elements) or a constant."""

    key: str | None
    select: slice | tuple[int, ...] | None = None
    constant: tuple[float, ...] | None = None

    @classmethod
    def parse(cls, value: Any, where: str) -> FeatureSource:
        """Parse ``key``, ``key[a:b]``, ``key[i,j,...]`` or a list of numbers (a constant)."""
        if isinstance(value, list | tuple):
            try:
                return cls(None, constant=tuple(float(v) for v in value))
            except (TypeError, ValueError):
                raise MappingError(f"{where}: a constant must be a list of numbers") from None
        if not isinstance(value, str) or not (m := _REF.match(value)):
            raise MappingError(f"{where}: use 'key', 'key[a:b]', 'key[i,j,...]' or a number list")
        key, sel = m.group(1), m.group(2)
        if sel is None:
            return cls(key)
        try:
            if ":" in sel:
                start, stop = (int(x) if x.strip() else None for x in sel.split(":"))
                return cls(key, select=slice(start, stop))
            return cls(key, select=tuple(int(x) for x in sel.split(",") if x.strip()))
        except ValueError:
            raise MappingError(f"{where}: bad element selection '[{sel}]'") from None

    def columns(self, width: int) -> np.ndarray | None:
        """Element indices into a key of ``width`` values (None = all of them)."""
        if self.select is None:
            return None
        if isinstance(self.select, slice):
            return np.arange(width)[self.select]
        return np.asarray(self.select, np.int64)


@dataclass
class LeRobotMapping:
    """How the keys of a plain LeRobot dataset become locodata features and episode records."""

    features: dict[str, FeatureSource]
    robot: str | None = None
    terrain: str = "flat"
    terrain_by_task: dict[str, str] = field(default_factory=dict)
    skill: str | None = None
    expert: str | None = None
    success: bool = True
    name: str | None = None
    description: str = ""
    where: str = "mapping"
    base_dir: Path = field(default_factory=Path.cwd)

    @classmethod
    def from_dict(
        cls, data: Any, where: str = "mapping", base_dir: Path | None = None
    ) -> LeRobotMapping:
        if not isinstance(data, dict):
            raise MappingError(
                f"{where}: the mapping must be an object with 'robot' and 'features'"
            )
        unknown = sorted(set(data) - MAPPING_KEYS)
        if unknown:
            raise MappingError(
                f"{where}: unknown key(s) {', '.join(unknown)}"
                f" (known: {', '.join(sorted(MAPPING_KEYS))})"
            )
        feats = data.get("features") or {}
        if not isinstance(feats, dict):
            raise MappingError(f"{where}: 'features' must map locodata feature names to sources")
        known = {**REQUIRED_FEATURES, **OPTIONAL_FEATURES}
        bad = [k for k in feats if k not in known]
        if bad:
            raise MappingError(
                f"{where}: unknown locodata feature(s) {', '.join(bad)} (known: {', '.join(known)})"
            )
        by_task = data.get("terrain_by_task") or {}
        if not isinstance(by_task, dict):
            raise MappingError(f"{where}: 'terrain_by_task' must map task strings to terrains")
        for terrain in [data.get("terrain", "flat"), *by_task.values()]:
            try:
                TerrainSpec.parse(str(terrain))
            except LocoDataError as exc:
                raise MappingError(f"{where}: {exc}") from None
        return cls(
            features={
                k: FeatureSource.parse(v, f"{where}: features.{k}") for k, v in feats.items()
            },
            robot=None if data.get("robot") is None else str(data["robot"]),
            terrain=str(data.get("terrain", "flat")),
            terrain_by_task={str(k): str(v) for k, v in by_task.items()},
            skill=data.get("skill"),
            expert=data.get("expert"),
            success=bool(data.get("success", True)),
            name=data.get("name"),
            description=str(data.get("description", "")),
            where=where,
            base_dir=base_dir or Path.cwd(),
        )

    def robot_spec(self) -> RobotSpec:

        assert self.robot is not None
        path = self.base_dir / self.robot
        if self.robot.endswith((".json", ".yaml", ".yml")):
            return RobotSpec.from_file(path if path.exists() else self.robot)
        return registry.get(self.robot)

    def check(self, src: LeRobotSource) -> None:
        """Raise one MappingError listing everything missing or inconsistent for ``src``."""
        problems = []
        missing = [k for k in REQUIRED_FEATURES if k not in self.features]
        if missing:
            problems.append(f"missing required feature(s) {', '.join(missing)} under 'features:'")
        if self.robot is None:
            problems.append("missing 'robot' (a registered robot id or a RobotSpec file)")
        for name, fs in self.features.items():
            want = (REQUIRED_FEATURES | OPTIONAL_FEATURES)[name].width
            if fs.key is None:
                if len(fs.constant or ()) != want:
                    problems.append(
                        f"features.{name}: constant has {len(fs.constant or ())} values,"
                        f" needs {want}"
                    )
                continue
            if fs.key not in src.features:
                problems.append(f"features.{name}: key '{fs.key}' is not in the dataset")
                continue
            if src.features[fs.key]["dtype"] in ("image", "video", "string"):
                problems.append(
                    f"features.{name}: key '{fs.key}' is {src.features[fs.key]['dtype']},"
                    " not numeric"
                )
                continue
            width = src.width(fs.key)
            cols = fs.columns(width)
            if cols is not None and (len(cols) == 0 or cols.min() < 0 or cols.max() >= width):
                problems.append(
                    f"features.{name}: selection is outside '{fs.key}' ({width} values)"
                )
            elif (len(cols) if cols is not None else width) != want:
                got = len(cols) if cols is not None else width
                problems.append(
                    f"features.{name}: '{fs.key}' gives {got} values, {name} needs {want}"
                )
        if problems:
            have = ", ".join(
                f"{k}{list(v['shape'])}"
                for k, v in src.features.items()
                if k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")
            )
            raise MappingError(
                f"{self.where}: cannot import {src.root}: "
                + "; ".join(problems)
                + f" (the dataset has: {have})"
            )


def load_mapping(mapping: str | os.PathLike | dict | LeRobotMapping) -> LeRobotMapping:
    """Read a mapping from a YAML/JSON file (or pass a dict / mapping through)."""
    if isinstance(mapping, LeRobotMapping):
        return mapping
    if isinstance(mapping, dict):
        return LeRobotMapping.from_dict(mapping)
    path = Path(mapping)
    data = read_config_file(path, what="mapping file", error=MappingError)
    return LeRobotMapping.from_dict(data, str(path), path.parent)


def from_lerobot(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    mapping: str | os.PathLike | dict | LeRobotMapping | None = None,
    overwrite: bool = False,
) -> Dataset:
    """Import a LeRobot v3.0 dataset into a new locodata dataset at ``out``.

    Args:
        src: the LeRobot dataset folder (``meta/info.json`` inside).
        out: the locodata dataset folder to create (written in a temp folder, then renamed).
        mapping: needed for datasets not exported by locodata (path, dict or LeRobotMapping);
            when given it is used even if ``meta/locodata.json`` exists.
        overwrite: replace an existing non-empty ``out``.

    Returns:
        The imported dataset, opened.
    """
    source = open_lerobot(src)
    if mapping is None and source.locodata is None:
        raise MappingError(
            f"{source.root}: has no {LOCODATA_META_PATH} (not exported by locodata); pass a "
            "mapping file (--mapping FILE) that maps its keys to joint_pos, joint_vel, "
            "projected_gravity, base_ang_vel, command, action and names the robot"
        )
    with staged_output(out, overwrite=overwrite) as tmp:
        if mapping is not None:
            _import_mapped(source, load_mapping(mapping), tmp)
        else:
            _import_locodata(source, tmp)
    return open_dataset(out)


# ------------------------------------------------------------------------------ locodata export
def _import_locodata(src: LeRobotSource, root: Path) -> None:
    meta = src.locodata or {}
    where = src.root / LOCODATA_META_PATH
    if meta.get("format") != LOCODATA_EXPORT_FORMAT or "manifest" not in meta:
        raise FormatError(f"{where}: not a locodata export record (format={meta.get('format')!r})")
    try:
        manifest = Manifest.model_validate(meta["manifest"])
    except ValidationError as exc:
        err = exc.errors()[0]
        raise FormatError(
            f"{where}: manifest field '{'.'.join(map(str, err['loc']))}': {err['msg']}"
        ) from None
    keys = {name: lerobot_key(name, spec) for name, spec in manifest.features.items()}
    for name, spec in manifest.features.items():
        key = keys[name]
        if key not in src.features:
            raise FormatError(f"{src.root / 'meta/info.json'}: feature '{key}' ({name}) is missing")
        if src.width(key) != spec.width:
            raise FormatError(
                f"{src.root / 'meta/info.json'}: feature '{key}' has shape"
                f" {list(src.features[key]['shape'])},"
                f" the locodata manifest says [{spec.width}]"
            )
    rel = meta.get("episodes_file", "meta/locodata_episodes.parquet")
    if not isinstance(rel, str):
        raise FormatError(f"{where}: 'episodes_file' must be a path inside the dataset")
    ep_path = src.root / check_relative(rel, what=f"{where}: episodes_file")
    episodes = read_parquet(ep_path, "locodata episodes table")
    rows = _episode_records(ep_path, episodes)
    undefined = sorted({r["robot_id"] for r in rows} - set(manifest.robots))
    if undefined:
        raise FormatError(f"{ep_path}: episodes name robot(s) {undefined} that"
                          f" {LOCODATA_META_PATH} does not define")
    lengths = src.episodes["length"].to_numpy()
    if len(rows) != src.num_episodes or any(
        int(r["length"]) != int(n) for r, n in zip(rows, lengths, strict=True)
    ):
        raise FormatError(
            f"{ep_path}: episode records do not match meta/episodes (count or lengths)"
        )
    flags = [k for k in ("next.terminated",) if k in src.features]
    writer = DatasetWriter(
        root,
        fps=manifest.fps,
        robots=list(manifest.robots.values()),
        features=dict(manifest.features),
        name=manifest.name,
        description=manifest.description,
        license=manifest.license,
        provenance=manifest.provenance,
        extra=manifest.extra,
        mode="create",
        commit_every=1 << 30,
    )
    with writer:
        for _, arrays, eps in src.iter_files([keys[n] for n in manifest.features] + flags):
            offset = 0
            for pos in eps:
                r, n = rows[pos], int(lengths[pos])
                sl = slice(offset, offset + n)
                offset += n
                signals = {
                    name: _shaped(arrays[keys[name]][sl], spec)
                    for name, spec in manifest.features.items()
                }
                terminated = bool(arrays["next.terminated"][sl][-1, 0]) if flags else None
                try:
                    writer.begin_episode(
                        robot_id=r["robot_id"],
                        terrain=r["terrain"],
                        skill=r["skill"],
                        expert=r["expert"],
                        command=r["command"],
                        seed=r["seed"],
                        perturbation=r["perturbation"],
                        extra=r["extra"],
                    )
                    writer.add_steps(**signals)
                    writer.end_episode(
                        success=r["success"], termination=r["termination"], terminated=terminated
                    )
                except LocoDataError as exc:
                    writer.abort_episode()
                    raise FormatError(f"{src.root}: episode {pos}: {exc}") from None
    restored = open_dataset(root).manifest.model_copy(
        update={"created": manifest.created, "roles": manifest.roles, "setting": manifest.setting}
    )
    write_manifest(root, restored)


def _episode_records(path: Path, table) -> list[dict[str, Any]]:
    check_episode_columns(table, str(path))
    try:
        table = table.select(list(EPISODE_COLUMNS)).cast(EPISODE_SCHEMA)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError) as exc:
        why = " ".join(str(exc).split())[:200]
        raise FormatError(f"{path}: columns have the wrong types ({why})") from None
    rows = table.to_pylist()
    for r in rows:
        for k in ("terrain_params", "perturbation", "extra"):
            try:
                r[k] = json.loads(r[k]) if r[k] else {}
                if not isinstance(r[k], dict):
                    raise ValueError
            except (ValueError, RecursionError):
                raise FormatError(f"{path}: episode {r['episode_index']}: '{k}' is not a JSON"
                                  " object") from None
    return rows


def _shaped(values: np.ndarray, spec: FeatureSpec) -> np.ndarray:
    values = np.asarray(values, dtype=np.dtype(spec.dtype))
    return (
        values.reshape(len(values)) if not spec.shape else values.reshape(len(values), spec.width)
    )


# ------------------------------------------------------------------------------------- mapped
def _import_mapped(src: LeRobotSource, mapping: LeRobotMapping, root: Path) -> None:
    mapping.check(src)
    spec = mapping.robot_spec()
    table = {**REQUIRED_FEATURES, **OPTIONAL_FEATURES}
    optional = {k: table[k] for k in mapping.features if k in OPTIONAL_FEATURES}
    keys = sorted({fs.key for fs in mapping.features.values() if fs.key is not None})
    flags = [k for k in ("next.terminated",) if k in src.features]
    lengths = src.episodes["length"].to_numpy()
    task_col = src.episodes["tasks"].to_pylist() if "tasks" in src.episodes.column_names else None
    expert = mapping.expert if mapping.expert is not None else f"lerobot:{src.root.name}"
    with DatasetWriter(
        root,
        fps=src.fps,
        robots=[spec],
        features=optional or None,
        name=mapping.name or src.root.name,
        description=mapping.description,
        mode="create",
        commit_every=1 << 30,
        extra={
            "lerobot": {"source": str(src.root), "codebase_version": src.info["codebase_version"]}
        },
    ) as writer:
        for _, arrays, eps in src.iter_files(keys + flags):
            offset = 0
            for pos in eps:
                n = int(lengths[pos])
                sl = slice(offset, offset + n)
                offset += n
                signals = {}
                for name, fs in mapping.features.items():
                    if fs.key is None:
                        signals[name] = np.tile(np.asarray(fs.constant, np.float32), (n, 1))
                    else:
                        vals = arrays[fs.key][sl]
                        cols = fs.columns(vals.shape[1])
                        signals[name] = (vals if cols is None else vals[:, cols]).astype(np.float32)
                tasks = (task_col[pos] or []) if task_col else []
                task = tasks[0] if tasks else ""
                terrain = mapping.terrain_by_task.get(task, mapping.terrain)
                writer.begin_episode(
                    robot_id=spec.id,
                    terrain=terrain,
                    skill=mapping.skill,
                    expert=expert,
                    command=signals["command"][0],
                    extra={"lerobot_episode_index": int(pos), "task": task},
                )
                try:
                    writer.add_steps(**signals)
                except LocoDataError as exc:
                    raise FormatError(f"{src.root}: episode {pos}: {exc}") from None
                terminated = bool(arrays["next.terminated"][sl][-1, 0]) if flags else False
                writer.end_episode(
                    success=mapping.success,
                    termination="terminated" if terminated else "time_limit",
                )
