"""Open and check a LeRobot v3.0 dataset folder; every problem is one FormatError line.

Example:
    >>> src = open_lerobot("their-lerobot-ds/")          # doctest: +SKIP
    >>> src.fps, src.total_frames, list(src.features)[:3] # doctest: +SKIP
"""

from __future__ import annotations

import os
import string
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata.converters.lerobot.spec import (
    EPISODE_META_COLUMNS,
    EPISODES_DIR,
    INFO_PATH,
    LOCODATA_META_PATH,
    TASKS_PATH,
    read_json,
)
from locodata.errors import FormatError, require

INFO_KEYS = ("codebase_version", "fps", "features", "total_episodes", "total_frames", "data_path")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def read_parquet(path: Path, what: str, columns: list[str] | None = None) -> pa.Table:
    """Read a parquet file; a missing, truncated or corrupt file is one FormatError line."""
    try:
        table = pq.read_table(path, columns=columns)
        table.validate(full=True)  # e.g. strings that are not UTF-8
        return table
    except FileNotFoundError:
        raise FormatError(f"{path}: {what} is missing") from None
    except (pa.ArrowException, OSError, ValueError) as exc:  # ValueError: bad UTF-8 names
        raise FormatError(f"{path}: unreadable {what} ({_one_line(exc)})") from None


@dataclass
class LeRobotSource:
    """A checked LeRobot v3.0 dataset on disk.

    Attributes:
        root: the dataset folder.
        info: ``meta/info.json``.
        episodes: the ``meta/episodes`` table (stats columns dropped), one row per episode.
        tasks: task strings by task_index.
        locodata: ``meta/locodata.json`` when the dataset was exported by locodata, else None.
    """

    root: Path
    info: dict[str, Any]
    episodes: pa.Table
    tasks: list[str]
    locodata: dict[str, Any] | None

    @property
    def fps(self) -> float:
        return float(self.info["fps"])

    @property
    def features(self) -> dict[str, dict[str, Any]]:
        return self.info["features"]

    @property
    def total_frames(self) -> int:
        return int(self.info["total_frames"])

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    def width(self, key: str) -> int:
        shape = self.features[key]["shape"]
        return int(np.prod(shape)) if shape else 1

    def data_path(self, chunk: int, file: int) -> Path:
        return self.root / self.info["data_path"].format(chunk_index=chunk, file_index=file)

    def iter_files(
        self, columns: list[str]
    ) -> Iterator[tuple[Path, dict[str, np.ndarray], list[int]]]:
        """Yield ``(path, {key: [rows, width] array}, episode positions)`` per data file.

        Checks each file's rows against the episodes table (count, ``index`` = global row
        number, ``episode_index``) and each column's width against info.json.
        """
        chunk_col = self.episodes["data/chunk_index"].to_numpy()
        file_col = self.episodes["data/file_index"].to_numpy()
        starts = self.episodes["dataset_from_index"].to_numpy()
        lengths = self.episodes["length"].to_numpy()
        order: list[tuple[int, int]] = []
        for c, f in zip(chunk_col.tolist(), file_col.tolist(), strict=True):
            if not order or order[-1] != (c, f):
                order.append((c, f))
        for c, f in order:
            eps = np.nonzero((chunk_col == c) & (file_col == f))[0]
            path = self.data_path(c, f)
            wanted = list(dict.fromkeys(["index", "episode_index", *columns]))
            table = read_parquet(path, "data file", wanted)
            expected = int(lengths[eps].sum())
            if len(table) != expected:
                raise FormatError(
                    f"{path}: {len(table)} rows, the episodes table puts {expected} frames in it"
                )
            for key in ("index", "episode_index"):
                if not pa.types.is_integer(table.schema.field(key).type) or table[key].null_count:
                    raise FormatError(f"{path}: column '{key}' must hold integers without nulls")
            index = table["index"].to_numpy()
            first = int(starts[eps[0]])
            if not np.array_equal(index, np.arange(first, first + len(table))):
                raise FormatError(
                    f"{path}: column 'index' is not the global row number"
                    f" {first}..{first + len(table) - 1}"
                )
            ep_col = table["episode_index"].to_numpy()
            if not np.array_equal(ep_col, np.repeat(eps, lengths[eps])):
                raise FormatError(f"{path}: column 'episode_index' does not match meta/episodes")
            arrays = {k: self._column(path, table, k) for k in columns}
            yield path, arrays, eps.tolist()

    def _column(self, path: Path, table: pa.Table, key: str) -> np.ndarray:
        col = table[key].combine_chunks()
        width = self.width(key)
        typ = col.type
        if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ) or pa.types.is_large_list(typ):
            flat = col.flatten()
            if len(flat) != len(col) * width or (
                pa.types.is_fixed_size_list(typ) and typ.list_size != width
            ):
                raise FormatError(
                    f"{path}: column '{key}' does not have shape [{width}] in every row"
                )
            return flat.to_numpy(zero_copy_only=False).reshape(len(col), width)
        if width != 1:
            raise FormatError(
                f"{path}: column '{key}' holds scalars, info.json says shape [{width}]"
            )
        return col.to_numpy(zero_copy_only=False).reshape(len(col), 1)


def open_lerobot(src: str | os.PathLike) -> LeRobotSource:
    """Open a LeRobot v3.0 dataset folder and check its metadata files."""
    root = Path(src)
    if not root.is_dir():
        raise FormatError(f"{root}: no such folder")
    info_path = root / INFO_PATH
    if not info_path.exists():
        raise FormatError(f"{root}: not a LeRobot dataset ({INFO_PATH} is missing)")
    info = read_json(info_path, "info.json")
    if not isinstance(info, dict):
        raise FormatError(f"{info_path}: must be a JSON object")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        hint = (
            " (convert it with lerobot's convert_dataset_v21_to_v30 first)"
            if version.startswith("v2")
            else ""
        )
        raise FormatError(
            f"{info_path}: codebase_version {version or 'missing'!r} is not supported, "
            f"need v3.0{hint}"
        )
    missing = [k for k in INFO_KEYS if k not in info]
    if missing:
        raise FormatError(f"{info_path}: missing key(s) {', '.join(missing)}")
    if not isinstance(info["features"], dict) or not all(
        isinstance(f, dict) and "dtype" in f and "shape" in f for f in info["features"].values()
    ):
        raise FormatError(f"{info_path}: 'features' must map keys to {{dtype, shape, names}}")
    for key in ("index", "episode_index", "frame_index"):
        if key not in info["features"]:
            raise FormatError(f"{info_path}: features lack the default column '{key}'")
    _check_info_values(info_path, info)
    ep_dir = root / EPISODES_DIR
    ep_files = sorted(ep_dir.glob("*/*.parquet"))
    if not ep_files:
        raise FormatError(
            f"{ep_dir}: no episode metadata files (meta/episodes/chunk-*/file-*.parquet)"
        )
    tables = []
    for path in ep_files:
        table = read_parquet(path, "episode metadata")
        lacking = [c for c in EPISODE_META_COLUMNS if c not in table.column_names]
        if lacking:
            raise FormatError(f"{path}: missing column(s) {', '.join(lacking)}")
        for col in EPISODE_META_COLUMNS:
            typ = table.schema.field(col).type
            if col != "tasks" and not pa.types.is_integer(typ) or table[col].null_count:
                raise FormatError(f"{path}: column '{col}' must hold integers without nulls"
                                  f" (has {typ})")
        tables.append(table.select([c for c in table.column_names if not c.startswith("stats/")]))
    try:
        episodes = pa.concat_tables(tables, promote_options="permissive")
    except pa.ArrowException as exc:
        raise FormatError(f"{ep_dir}: episode metadata files disagree ({_one_line(exc)})") from None
    episodes = episodes.sort_by("episode_index")
    _check_episodes(info_path, info, episodes)
    tasks = _read_tasks(root / TASKS_PATH)
    loco_path = root / LOCODATA_META_PATH
    locodata = read_json(loco_path, "locodata metadata") if loco_path.exists() else None
    return LeRobotSource(root=root, info=info, episodes=episodes, tasks=tasks, locodata=locodata)


#: Largest number of values one feature of a frame may hold (a guard against absurd shapes).
MAX_FEATURE_VALUES = 1 << 20


def _check_info_values(info_path: Path, info: dict[str, Any]) -> None:
    """Types and ranges of the info.json values the importer relies on."""
    fps = info["fps"]
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not 0 < fps < float("inf"):
        raise FormatError(f"{info_path}: fps must be a positive number, got {fps!r}")
    for key in ("total_episodes", "total_frames"):
        value = info[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise FormatError(f"{info_path}: {key} must be a non-negative integer, got {value!r}")
    for name, feat in info["features"].items():
        shape = feat["shape"]
        if not isinstance(shape, list | tuple) or not all(
            isinstance(d, int) and not isinstance(d, bool) and d > 0 for d in shape
        ) or int(np.prod(shape, dtype=np.float64)) > MAX_FEATURE_VALUES:
            raise FormatError(f"{info_path}: feature '{name}' has an invalid shape {shape!r}")
        if not isinstance(feat["dtype"], str):
            raise FormatError(f"{info_path}: feature '{name}' has an invalid dtype")
    template = info["data_path"]
    try:
        if not isinstance(template, str):
            raise TypeError
        fields = {f for _, f, _, _ in string.Formatter().parse(template) if f is not None}
        if not fields <= {"chunk_index", "file_index"}:
            raise KeyError
        example = template.format(chunk_index=0, file_index=0)
    except (TypeError, ValueError, KeyError, IndexError):
        raise FormatError(f"{info_path}: data_path {template!r} is not a path template with"
                          " {chunk_index} and {file_index}") from None
    if not example or Path(example).is_absolute() or ".." in Path(example).parts or (
        "\\" in example or "\x00" in example
    ):
        raise FormatError(f"{info_path}: data_path {template!r} leaves the dataset folder")


def _check_episodes(info_path: Path, info: dict[str, Any], episodes: pa.Table) -> None:
    n = len(episodes)
    where = f"{info_path.parent / 'episodes'}"
    if n != int(info["total_episodes"]):
        raise FormatError(
            f"{where}: {n} episodes, info.json says total_episodes={info['total_episodes']}"
        )
    if not np.array_equal(episodes["episode_index"].to_numpy(), np.arange(n)):
        raise FormatError(f"{where}: episode_index must run 0..{n - 1} without gaps")
    lengths = episodes["length"].to_numpy()
    start = episodes["dataset_from_index"].to_numpy()
    stop = episodes["dataset_to_index"].to_numpy()
    if np.any(lengths <= 0) or not np.array_equal(stop - start, lengths):
        raise FormatError(f"{where}: dataset_to_index - dataset_from_index must equal length > 0")
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    if not np.array_equal(start, bounds[:-1]):
        raise FormatError(f"{where}: episodes are not contiguous from global row 0")
    if int(bounds[-1]) != int(info["total_frames"]):
        raise FormatError(
            f"{where}: episodes hold {int(bounds[-1])} frames, info.json says "
            f"total_frames={info['total_frames']}"
        )


def _read_tasks(path: Path) -> list[str]:
    pd = require("pandas", "lerobot")
    if not path.exists():
        raise FormatError(f"{path}: task table is missing")
    try:
        table = pq.read_table(path)
        table.validate(full=True)  # e.g. task strings that are not UTF-8
        frame = table.to_pandas()
    except Exception as exc:  # noqa: BLE001 - pandas/pyarrow raise many types for bad files
        raise FormatError(f"{path}: unreadable task table ({_one_line(exc)})") from None
    if "task_index" not in frame.columns:
        raise FormatError(f"{path}: missing column 'task_index'")
    if not pd.api.types.is_integer_dtype(frame["task_index"]):
        raise FormatError(f"{path}: task_index must hold integers")
    frame = frame.sort_values("task_index")
    if not np.array_equal(frame["task_index"].to_numpy(), np.arange(len(frame))):
        raise FormatError(f"{path}: task_index must run 0..{len(frame) - 1}")
    names = frame["task"].tolist() if "task" in frame.columns else frame.index.tolist()
    return [str(t) for t in names]
