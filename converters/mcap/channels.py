"""The channel base of a locodata MCAP episode (:class:`Channel` and the shared encodings); the
two profiles build on it (:mod:`.json_profile`, :mod:`.ros_profile`) and :mod:`.plan` picks the
channels of an episode. Which topic carries which feature, in each profile:

=====================  ===============================  =====================================
topic                  json profile                     ros2 profile
=====================  ===============================  =====================================
/joint_states          locodata.JointState              sensor_msgs/msg/JointState
/imu                   locodata.Imu (+gravity)          sensor_msgs/msg/Imu
/projected_gravity     (in /imu)                        geometry_msgs/msg/Vector3Stamped
/command, /cmd_vel     locodata.VelocityCommand         geometry_msgs/msg/Twist (/cmd_vel)
/action                locodata.JointAction             std_msgs/msg/Float64MultiArray
/action_applied        locodata.JointAction             std_msgs/msg/Float64MultiArray
/tf                    foxglove.FrameTransform          tf2_msgs/msg/TFMessage
/base_pose             foxglove.PoseInFrame             geometry_msgs/msg/PoseStamped
/locodata/<feature>    locodata.Feature                 std_msgs/msg/{Float64,Int64}MultiArray
=====================  ===============================  =====================================
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from locodata.format.models import FeatureSpec

WORLD_FRAME = "world"
BASE_FRAME = "base"
GRAVITY = 9.80665

#: Features with a dedicated channel; every other feature goes to ``/locodata/<name>``.
DEDICATED = {
    "joint_pos", "joint_vel", "joint_torque", "base_ang_vel", "projected_gravity", "command",
    "action", "action_applied", "base_pos", "base_quat",
}


@dataclass
class Channel:
    """One topic of an episode file and how its messages map to features.

    Attributes:
        topic: MCAP topic.
        schema_name: schema record name (ROS 2 type or JSON Schema title).
        features: features restored from this channel on import (empty: display only).
        encode: ``(arrays, sec, nsec) -> [payload]`` for all frames of the episode.
        decode: ``[payload] -> {feature: [L, width] array}``.
        template: the :class:`~.mcap_cdr.CdrTemplate` of a ``ros2`` channel.
    """

    topic: str
    schema_name: str
    features: tuple[str, ...]
    encode: Callable[[Mapping[str, np.ndarray], np.ndarray, np.ndarray], list[bytes]]
    decode: Callable[[Sequence[bytes]], dict[str, np.ndarray]]
    template: Any = None


def f64(arrays: Mapping[str, np.ndarray], name: str, width: int) -> np.ndarray:
    return np.asarray(arrays[name], np.float64).reshape(-1, width)


def split(
    values: np.ndarray, names: Sequence[str], widths: Sequence[int]
) -> dict[str, np.ndarray]:
    out, start = {}, 0
    for name, w in zip(names, widths, strict=True):
        out[name] = values[:, start : start + w]
        start += w
    return out


def take(
    messages: Sequence[Any], getter: Callable[[Any], Any], dtype: Any = np.float64
) -> np.ndarray:
    values = [getter(m) for m in messages]
    width = len(values[0]) if values else 0
    for i, v in enumerate(values):
        if len(v) != width:
            raise ValueError(f"frame {i} holds {len(v)} values, frame 0 holds {width}")
    return np.asarray(values, dtype=dtype).reshape(len(values), width)


def pose_rows(
    features: Mapping[str, FeatureSpec], arrays: Mapping[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and (x, y, z, w) quaternions per frame (zeros / identity when absent)."""
    n = len(next(iter(arrays.values())))
    pos = f64(arrays, "base_pos", 3) if "base_pos" in features else np.zeros((n, 3))
    if "base_quat" in features:
        wxyz = f64(arrays, "base_quat", 4)
        xyzw = wxyz[:, [1, 2, 3, 0]]
    else:
        xyzw = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return pos, xyzw


def pose_features(features: Mapping[str, FeatureSpec]) -> tuple[str, ...]:
    return tuple(f for f in ("base_pos", "base_quat") if f in features)


def pose_decode(features: tuple[str, ...], pos: np.ndarray, xyzw: np.ndarray):
    out = {}
    if "base_pos" in features:
        out["base_pos"] = pos
    if "base_quat" in features:
        out["base_quat"] = xyzw[:, [3, 0, 1, 2]]
    return out
