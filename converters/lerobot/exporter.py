"""locodata -> LeRobot dataset v3.0 (the format lerobot 0.4.4 reads), without importing lerobot.

Example:
    >>> from locodata.converters.lerobot import to_lerobot
    >>> to_lerobot("pool/", "pool-lerobot/", repo_id="me/pool")          # doctest: +SKIP
    >>> from lerobot.datasets.lerobot_dataset import LeRobotDataset      # doctest: +SKIP
    >>> LeRobotDataset("me/pool", root="pool-lerobot/")                  # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata.converters.lerobot.spec import (
    ACTION_KEY,
    CHUNKS_SIZE,
    CODEBASE_VERSION,
    DATA_FILE_SIZE_MB,
    DATA_PATH,
    DEFAULT_FEATURES,
    EPISODES_PATH,
    FLAG_FEATURES,
    INFO_PATH,
    LOCODATA_EPISODES_PATH,
    LOCODATA_EXPORT_FORMAT,
    LOCODATA_EXPORT_VERSION,
    LOCODATA_META_PATH,
    STATE_KEY,
    STATS_PATH,
    TASKS_PATH,
    VIDEO_FILE_SIZE_MB,
    StatsAccumulator,
    chunk_and_file,
    data_file,
    lerobot_feature,
    lerobot_key,
    task_text,
)
from locodata.converters.staging import staged_output
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset
from locodata.errors import FormatError, require
from locodata.format.layouts import Layout, get_layout
from locodata.format.tables import numpy_to_arrow


def to_lerobot(
    src: str | os.PathLike | Dataset,
    out: str | os.PathLike,
    *,
    repo_id: str | None = None,
    layout: str | Layout = "groq57",
    overwrite: bool = False,
    data_file_size_mb: float = DATA_FILE_SIZE_MB,
) -> Path:
    """Export a locodata dataset (or a selection of it) as a LeRobot v3.0 dataset.

    Args:
        src: dataset path/URL or an opened :class:`locodata.Dataset` (selections work; their
            episodes are renumbered 0..N-1 in the export, the original numbers are kept).
        out: target folder; written in a temp folder beside it and renamed when complete.
        repo_id: recorded in the dataset card (``LeRobotDataset(repo_id, root=out)`` takes any).
        layout: the observation layout stored as ``observation.state``.
        overwrite: replace an existing non-empty ``out``.
        data_file_size_mb: start a new data file when the current one would pass this size.

    Returns:
        The path of the written dataset.
    """
    ds = src if isinstance(src, Dataset) else open_dataset(src)
    if ds.num_episodes == 0:
        raise FormatError(f"{ds.uri}: the dataset has no episodes to export")
    layout = get_layout(layout)
    layout.widths(ds.features)
    keys = {name: lerobot_key(name, spec) for name, spec in ds.features.items()}
    with staged_output(out, overwrite=overwrite) as tmp:
        _Exporter(ds, tmp, layout, keys, data_file_size_mb).run(repo_id)
    return Path(out)


class _Exporter:
    def __init__(
        self, ds: Dataset, root: Path, layout: Layout, keys: dict[str, str], file_size_mb: float
    ) -> None:
        self.ds = ds
        self.root = root
        self.layout = layout
        self.keys = keys
        self.features = dict(ds.features)
        self.robot_list = sorted(ds.robots)
        self.robot_specs = [ds.robots[r] for r in self.robot_list]
        rows = ds.episode_rows()
        self.rows = rows
        self.tasks: list[str] = []
        self.task_of_episode: list[int] = []
        for r in rows:
            text = task_text(r["terrain"], r["skill"])
            if text not in self.tasks:
                self.tasks.append(text)
            self.task_of_episode.append(self.tasks.index(text))
        state_dim = sum(layout.widths(self.features))
        row_bytes = 4 * 8 + 4 + 3 + 4 * state_dim
        row_bytes += sum(np.dtype(s.dtype).itemsize * s.width for s in self.features.values())
        self.rows_per_file = max(1, int(file_size_mb * 1024**2 / row_bytes))
        total = ds.num_frames
        self.stats = {k: StatsAccumulator(1, total) for k in DEFAULT_FEATURES}
        self.stats[STATE_KEY] = StatsAccumulator(state_dim, total)
        for name, spec in self.features.items():
            if spec.dtype != "bool":
                self.stats[keys[name]] = StatsAccumulator(spec.width, total)

    # ------------------------------------------------------------------------------ frames
    def file_groups(self) -> list[list[int]]:
        """Consecutive episode positions per data file (an episode never spans two files)."""
        groups: list[list[int]] = [[]]
        frames = 0
        for pos, length in enumerate(self.ds.lengths):
            if groups[-1] and frames + int(length) > self.rows_per_file:
                groups.append([])
                frames = 0
            groups[-1].append(pos)
            frames += int(length)
        return groups

    def run(self, repo_id: str | None) -> None:
        ep_meta: list[dict[str, Any]] = []
        global_row = 0
        for counter, group in enumerate(self.file_groups()):
            chunk, file = chunk_and_file(counter)
            table, lengths = self.frames_table(group, global_row)
            path = self.root / data_file(chunk, file)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path, compression="snappy")
            for pos, length in zip(group, lengths, strict=True):
                ep_meta.append(
                    {
                        "episode_index": pos,
                        "tasks": [self.tasks[self.task_of_episode[pos]]],
                        "length": int(length),
                        "data/chunk_index": chunk,
                        "data/file_index": file,
                        "dataset_from_index": global_row,
                        "dataset_to_index": global_row + int(length),
                    }
                )
                global_row += int(length)
        self.write_meta(ep_meta, global_row, repo_id)

    def frames_table(self, group: list[int], first_row: int) -> tuple[pa.Table, np.ndarray]:
        # consecutive rows of the episodes table: select() keeps table order
        sub = self.ds.select(episodes=self.ds.episode_indices[group])
        names = list(self.features) + ["terminated", "truncated"]
        cols, starts = sub.columns(names)
        self.ds.release()
        lengths = np.diff(starts)
        n = int(starts[-1])
        ep_pos = np.repeat(np.asarray(group, np.int64), lengths)
        frame = np.arange(n, dtype=np.int64) - np.repeat(starts[:-1], lengths)
        robot_of_ep = np.array([self.robot_list.index(self.rows[p]["robot_id"]) for p in group])
        state = self.layout.compute(
            cols,
            np.arange(n),
            frame,
            np.repeat(robot_of_ep, lengths),
            self.robot_specs,
            self.features,
        )
        task = np.repeat(np.asarray([self.task_of_episode[p] for p in group], np.int64), lengths)
        timestamp = (frame / self.ds.fps).astype(np.float32)
        index = np.arange(first_row, first_row + n, dtype=np.int64)
        arrays: dict[str, pa.Array] = {
            "index": pa.array(index),
            "episode_index": pa.array(ep_pos),
            "frame_index": pa.array(frame),
            "timestamp": pa.array(timestamp),
            "task_index": pa.array(task),
            STATE_KEY: pa.FixedSizeListArray.from_arrays(
                pa.array(state.reshape(-1)), state.shape[1]
            ),
        }
        for key, values in (
            ("index", index),
            ("episode_index", ep_pos),
            ("frame_index", frame),
            ("timestamp", timestamp),
            ("task_index", task),
            (STATE_KEY, state),
        ):
            self.stats[key].add(values)
        for name, spec in self.features.items():
            values = cols[name]
            key = self.keys[name]
            if spec.width == 1:  # LeRobot stores shape-[1] features as plain scalar columns
                arrays[key] = pa.array(np.ascontiguousarray(values.reshape(-1), spec.dtype))
            else:
                arrays[key] = numpy_to_arrow(values, spec)
            if key in self.stats:
                self.stats[key].add(values)
        term, trunc = cols["terminated"], cols["truncated"]
        arrays["next.done"] = pa.array(term | trunc)
        arrays["next.terminated"] = pa.array(term)
        arrays["next.truncated"] = pa.array(trunc)
        return pa.table(arrays), lengths

    # -------------------------------------------------------------------------------- meta
    def info_features(self) -> dict[str, dict[str, Any]]:
        feats: dict[str, dict[str, Any]] = {k: dict(v) for k, v in DEFAULT_FEATURES.items()}
        feats[STATE_KEY] = {
            "dtype": "float32",
            "shape": [sum(self.layout.widths(self.features))],
            "names": self.layout.names(self.features),
        }
        feats[ACTION_KEY] = lerobot_feature(self.features["action"])
        for name, spec in self.features.items():
            if name != "action":
                feats[self.keys[name]] = lerobot_feature(spec)
        feats.update({k: dict(v) for k, v in FLAG_FEATURES.items()})
        return feats

    def write_meta(
        self, ep_meta: list[dict[str, Any]], total_frames: int, repo_id: str | None
    ) -> None:
        pd = require("pandas", "lerobot")
        meta = self.root / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        fps = float(self.ds.fps)
        robots = sorted({r["robot_id"] for r in self.rows})
        n_eps = len(ep_meta)
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robots[0] if len(robots) == 1 else ",".join(robots),
            "total_episodes": n_eps,
            "total_frames": total_frames,
            "total_tasks": len(self.tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILE_SIZE_MB,
            "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
            "fps": int(fps) if fps.is_integer() else fps,
            "splits": {"train": f"0:{n_eps}"},
            "data_path": DATA_PATH,
            "video_path": None,
            "features": self.info_features(),
        }
        (self.root / INFO_PATH).write_text(json.dumps(info, indent=4) + "\n")
        tasks = pd.DataFrame(
            {"task_index": np.arange(len(self.tasks), dtype=np.int64)}, index=pd.Index(self.tasks)
        )
        tasks.to_parquet(self.root / TASKS_PATH)
        cols: dict[str, list[Any]] = {k: [m[k] for m in ep_meta] for k in ep_meta[0]}
        cols["meta/episodes/chunk_index"] = [0] * n_eps
        cols["meta/episodes/file_index"] = [0] * n_eps
        for k in ("robot_id", "terrain", "skill", "success", "termination"):
            cols[k] = [r[k] for r in self.rows]
        cols["locodata_episode_index"] = [int(r["episode_index"]) for r in self.rows]
        ep_path = self.root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), ep_path)
        stats = {k: acc.result() for k, acc in self.stats.items()}
        (self.root / STATS_PATH).write_text(json.dumps(stats, indent=4) + "\n")
        pq.write_table(self.ds.episodes, self.root / LOCODATA_EPISODES_PATH)
        locodata_meta = {
            "format": LOCODATA_EXPORT_FORMAT,
            "version": LOCODATA_EXPORT_VERSION,
            "source": self.ds.uri,
            "state_layout": self.layout.to_dict(),
            "keys": self.keys,
            "episodes_file": LOCODATA_EPISODES_PATH,
            "manifest": self.ds.manifest.model_dump(mode="json"),
        }
        (self.root / LOCODATA_META_PATH).write_text(json.dumps(locodata_meta, indent=1) + "\n")
        (self.root / "README.md").write_text(_card(repo_id, info, self.ds, robots, self.tasks))


def _card(repo_id: str | None, info: dict, ds: Dataset, robots: list[str], tasks: list[str]) -> str:
    name = repo_id or ds.manifest.name
    lines = [
        "---",
        "license: " + ds.manifest.license.lower(),
        "tags:",
        "- LeRobot",
        "- locodata",
        "- quadruped",
        "- locomotion",
        "configs:",
        "- config_name: default",
        "  data_files:",
        "  - split: train",
        "    path: data/*/*.parquet",
        "---",
        "",
        f"# {name}",
        "",
        f"LeRobot v3.0 export of the locodata dataset `{ds.manifest.name}`: "
        f"{info['total_episodes']} episodes, {info['total_frames']} frames at {info['fps']} Hz, "
        f"robots {', '.join(robots)}.",
        "",
        f"`observation.state` is the `{info['features'][STATE_KEY]['shape'][0]}`-dim observation "
        "layout; `meta/locodata.json` holds the full locodata manifest so "
        "`locodata convert DIR --from lerobot --out OUT` restores the original dataset.",
        "",
        "Tasks: " + "; ".join(tasks),
        "",
    ]
    return "\n".join(lines)
