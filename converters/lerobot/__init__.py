"""LeRobot dataset v3.0 <-> locodata, both ways (the format lerobot 0.4.4 reads and writes).

Neither direction imports lerobot: the files are written and read with pyarrow (and pandas for
``meta/tasks.parquet``, from the ``lerobot`` extra). The interop tests load the exports with the
real ``lerobot.datasets.lerobot_dataset.LeRobotDataset``.

Example:
    >>> from locodata.converters.lerobot import from_lerobot, to_lerobot
    >>> to_lerobot("pool/", "pool-lerobot/")                         # doctest: +SKIP
    >>> ds = from_lerobot("pool-lerobot/", "pool-again/")            # doctest: +SKIP
    >>> ds = from_lerobot("their-lerobot-ds/", "theirs/", mapping="map.yaml")  # doctest: +SKIP
"""

from __future__ import annotations

from locodata.converters.lerobot.exporter import to_lerobot
from locodata.converters.lerobot.importer import LeRobotMapping, from_lerobot, load_mapping
from locodata.converters.lerobot.source import LeRobotSource, open_lerobot
from locodata.converters.lerobot.spec import CODEBASE_VERSION, task_text

__all__ = [
    "CODEBASE_VERSION",
    "LeRobotMapping",
    "LeRobotSource",
    "from_lerobot",
    "load_mapping",
    "open_lerobot",
    "task_text",
    "to_lerobot",
]
