"""MCAP and ROS 2: locodata datasets to MCAP files (JSON or ROS 2 profile) and back,
rosbag2 recordings in through a topic-mapping file.

Example:
    >>> from locodata.converters.mcap import to_mcap
    >>> to_mcap("pool/", "pool-mcap/")                  # doctest: +SKIP
"""

from __future__ import annotations

from locodata.converters.mcap.common import McapConversionError
from locodata.converters.mcap.convert import from_mcap, to_mcap
from locodata.converters.mcap.schemas import PROFILES

__all__ = ["PROFILES", "McapConversionError", "from_mcap", "to_mcap"]
