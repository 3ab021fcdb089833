"""The channel plan of one MCAP episode file: which channels carry which features.

One function, :func:`channel_plan`, decides the channels from the dataset's features and the
episode's robot; the exporter encodes with it and the importer decodes with the very same
plan (rebuilt from the file's metadata), so the two can never disagree.
"""

from __future__ import annotations

from collections.abc import Mapping

from locodata.converters.mcap import schemas as S
from locodata.converters.mcap.channels import Channel
from locodata.converters.mcap.json_profile import json_channels
from locodata.converters.mcap.ros_profile import ros_channels
from locodata.format.models import FeatureSpec, RobotSpec


def channel_plan(
    profile: str, features: Mapping[str, FeatureSpec], spec: RobotSpec
) -> list[Channel]:
    """The channels of one episode file for ``profile`` (``json`` or ``ros2``)."""
    if profile == "json":
        return json_channels(features, spec)
    return ros_channels(features, spec)


def schema_record(profile: str, channel: Channel) -> tuple[str, bytes]:
    """``(schema encoding, schema data)`` of a channel's schema record."""
    if profile == "json":
        return "jsonschema", S.json_schema_bytes(channel.schema_name)
    return "ros2msg", S.ros2_msgdef(channel.schema_name).encode()
