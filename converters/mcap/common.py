"""Pieces shared by the MCAP exporter and importers: errors, metadata names, file lists, time.

Outputs are staged with :mod:`locodata.converters.staging` (temp folder, then rename).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from locodata.errors import FormatError, LocoDataError, require

#: Metadata record names (MCAP ``Metadata`` records, string → string maps).
META_DATASET = "locodata.dataset"
META_ROBOT = "locodata.robot"
META_EPISODE = "locodata.episode"
#: Value of the ``format`` key in every locodata metadata record.
EXPORT_FORMAT = "locodata-mcap"
EXPORT_VERSION = "1"
LIBRARY = "locodata"


class McapConversionError(FormatError):
    """An MCAP file, a topic mapping or a conversion request is unusable."""


def require_mcap() -> None:
    """Fail with the extra to install when ``mcap`` or ``mcap-ros2-support`` is missing."""
    require("mcap", "mcap")
    require("mcap_ros2", "mcap")


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


@contextlib.contextmanager
def reading(path: Path) -> Iterator[None]:
    """Turn any failure of the MCAP libraries while reading ``path`` into one clear line."""
    try:
        yield
    except LocoDataError:
        raise
    except Exception as exc:  # noqa: BLE001 - mcap/zstd/struct raise many unrelated types
        raise McapConversionError(
            f"{path}: unreadable MCAP (truncated or corrupt? {one_line(exc)})"
        ) from None


def mcap_files(src: str | os.PathLike) -> list[Path]:
    """One ``.mcap`` file, or every ``.mcap`` in a folder (sorted by name)."""
    p = Path(src)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix == ".mcap" and f.is_file())
        if not files:
            raise McapConversionError(f"{p}: no .mcap files in this folder")
        return files
    if not p.exists():
        raise McapConversionError(f"{p}: no such file or folder")
    if p.suffix != ".mcap":
        raise McapConversionError(f"{p}: not an .mcap file")
    return [p]


def frame_stamps(n: int, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nanosecond times of frames ``0..n-1`` from the episode start, and their (sec, nsec)."""
    t_ns = np.round(np.arange(n, dtype=np.float64) * (1e9 / fps)).astype(np.int64)
    return t_ns, t_ns // 1_000_000_000, t_ns % 1_000_000_000
