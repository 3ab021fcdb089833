"""What the LeRobot dataset format v3.0 (as read by lerobot 0.4.4) looks like, and how locodata
maps onto it. Shared by :mod:`lerobot_export` and :mod:`lerobot_import`; needs no lerobot.

Layout of an exported dataset::

    meta/info.json                         codebase_version "v3.0", fps, totals, features
    meta/tasks.parquet                     task string (pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode (boundaries, file, tasks)
    meta/stats.json                        min/max/mean/std/count/q01/q10/q50/q90/q99 per feature
    meta/locodata.json                     the full locodata manifest + key map (lossless import)
    meta/locodata_episodes.parquet         the locodata episodes table
    data/chunk-000/file-000.parquet        frame rows, ``index`` = global row number

Feature keys: ``observation.state`` is the observation layout vector (``groq57`` by default),
``action`` the action label; every other locodata feature ``x`` becomes ``observation.x``
(observation kind), ``privileged.x`` or ``info.x``. Privileged and info signals are kept out of the
``observation.*`` namespace on purpose: lerobot feeds every ``observation.*`` key to a policy.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from locodata.errors import FormatError
from locodata.format.models import FeatureSpec
from locodata.format.terrain import TerrainSpec

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 200
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
LOCODATA_META_PATH = "meta/locodata.json"
LOCODATA_EPISODES_PATH = "meta/locodata_episodes.parquet"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
LOCODATA_EXPORT_FORMAT = "locodata-lerobot"
LOCODATA_EXPORT_VERSION = 1

DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
#: Per-frame end-of-episode flags (``next.done`` is lerobot's convention).
FLAG_FEATURES: dict[str, dict[str, Any]] = {
    "next.done": {"dtype": "bool", "shape": [1], "names": None},
    "next.terminated": {"dtype": "bool", "shape": [1], "names": None},
    "next.truncated": {"dtype": "bool", "shape": [1], "names": None},
}
EPISODE_META_COLUMNS = (
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
)
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_SAMPLE = 200_000
RESERVED_KEYS = set(DEFAULT_FEATURES) | set(FLAG_FEATURES) | {STATE_KEY, ACTION_KEY}


def data_file(chunk_index: int, file_index: int) -> str:
    return DATA_PATH.format(chunk_index=chunk_index, file_index=file_index)


def chunk_and_file(counter: int, chunks_size: int = CHUNKS_SIZE) -> tuple[int, int]:
    """The (chunk, file) indices of the ``counter``-th file (a chunk fills, then the next)."""
    return counter // chunks_size, counter % chunks_size


def lerobot_key(name: str, spec: FeatureSpec) -> str:
    """The LeRobot feature key of a locodata feature (see the module docstring)."""
    if "/" in name:
        raise FormatError(f"feature '{name}': LeRobot feature names cannot contain '/'")
    if name == "action":
        return ACTION_KEY
    prefix = {"observation": "observation", "privileged": "privileged"}.get(spec.kind, "info")
    key = f"{prefix}.{name}"
    if key in RESERVED_KEYS:
        raise FormatError(f"feature '{name}': its LeRobot key '{key}' is reserved")
    return key


def lerobot_feature(spec: FeatureSpec) -> dict[str, Any]:
    """``{dtype, shape, names}`` of a locodata feature in info.json (scalars have shape [1])."""
    return {
        "dtype": spec.dtype,
        "shape": [spec.width],
        "names": list(spec.names) if spec.names else None,
    }


def _fmt(x: float) -> str:
    return f"{x:.4f}".rstrip("0").rstrip(".")


def task_text(terrain: str, skill: str) -> str:
    """A natural-language task from the terrain and skill, e.g. ``climb stairs 0.17 m``.

    Example:
        >>> task_text("stairs:0.17", "stair")
        'climb stairs 0.17 m'
        >>> task_text("flat", "recovery")
        'recovery: walk on flat ground'
    """
    t = TerrainSpec.parse(terrain)
    if t.kind == "stairs":
        text = f"climb stairs {_fmt(t.params['step_height'])} m"
    elif t.kind == "slope":
        text = f"walk on a {_fmt(t.params['degrees'])} degree slope"
    elif t.kind == "rough-slope":
        text = f"walk on a rough {_fmt(t.params['degrees'])} degree slope"
    else:
        text = "walk on flat ground"
    extras = str(t).split(":")[2 if t.kind != "flat" else 1 :]
    if extras:
        text += f" ({', '.join(extras)})"
    if skill and skill != t.skill:
        text = f"{skill}: {text}"
    return text


class StatsAccumulator:
    """Exact count/mean/std/min/max and sample-based quantiles of one feature, chunk by chunk."""

    def __init__(self, width: int, expected_rows: int) -> None:
        self.n = 0
        self.sum = np.zeros(width)
        self.sumsq = np.zeros(width)
        self.min = np.full(width, np.inf)
        self.max = np.full(width, -np.inf)
        self.stride = max(1, expected_rows // QUANTILE_SAMPLE)
        self._seen = 0
        self._sample: list[np.ndarray] = []

    def add(self, values: np.ndarray) -> None:
        if len(values) == 0:
            return
        x = np.asarray(values, np.float64).reshape(len(values), -1)
        self.n += len(x)
        self.sum += x.sum(0)
        self.sumsq += np.square(x).sum(0)
        self.min = np.minimum(self.min, x.min(0))
        self.max = np.maximum(self.max, x.max(0))
        self._sample.append(x[(-self._seen) % self.stride :: self.stride])
        self._seen += len(x)

    def result(self) -> dict[str, list[float]]:
        n = max(self.n, 1)
        mean = self.sum / n
        std = np.sqrt(np.maximum(self.sumsq / n - mean**2, 0.0))
        sample = np.concatenate(self._sample) if self._sample else np.zeros((1, len(mean)))
        qs = np.quantile(sample, QUANTILES, axis=0)
        out = {
            "min": self.min.tolist(),
            "max": self.max.tolist(),
            "mean": mean.tolist(),
            "std": std.tolist(),
            "count": [int(self.n)],
        }
        for q, row in zip(QUANTILES, qs, strict=True):
            out[f"q{int(round(q * 100)):02d}"] = row.tolist()
        return out


def read_json(path: Path, what: str) -> Any:
    """Read a JSON file, turning every failure into one FormatError line."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FormatError(f"{path}: {what} is missing") from None
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise FormatError(
            f"{path}: {what} is not valid JSON ({' '.join(str(exc).split())[:200]})"
        ) from None
    except OSError as exc:
        raise FormatError(f"{path}: cannot read {what} ({exc.strerror})") from None
