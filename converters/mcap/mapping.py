"""The topic-mapping file that tells :func:`from_mcap` how to read a robot's rosbag2 MCAP.

Example mapping (YAML or JSON; a dict works too)::

    robot: go1                      # registered id, a RobotSpec file, or an inline spec
    time: log                       # log (MCAP log time, default) or header: header.stamp
                                    # where a message has a header, log time elsewhere
    joint_names: [FL_hip_joint, FL_thigh_joint, FL_calf_joint, FR_hip_joint, ...]
    features:
      joint_pos: {topic: /joint_states, field: position}
      joint_vel: {topic: /joint_states, field: velocity}
      imu:       {topic: /imu}      # angular_velocity -> base_ang_vel, orientation -> gravity
      command:   {topic: /cmd_vel}  # Twist or TwistStamped: linear.x, linear.y, angular.z
      action:    {topic: /joint_cmd, field: position, transform: joint_target}
    episode: {terrain: flat, expert: onboard-policy, success: true}

``joint_names`` are the bag's names in the robot's canonical joint order (FL, FR, RL, RR ×
abduction, hip, knee); messages with a ``name`` list are reordered by name.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from locodata import robots as registry
from locodata.converters.mcap.common import McapConversionError, one_line
from locodata.errors import LocoDataError
from locodata.format.features import OPTIONAL_FEATURES, REQUIRED_FEATURES
from locodata.format.files import read_config_file
from locodata.format.models import RobotSpec
from locodata.format.terrain import TerrainSpec

TRANSFORMS = ("quat_to_gravity", "accel_to_gravity", "joint_target")
RESAMPLING = ("linear", "hold")
#: Features whose value is a joint vector (reordered by joint name).
JOINT_FEATURES = {"joint_pos", "joint_vel", "joint_torque", "action", "action_applied"}
#: Piecewise-constant signals: sample-and-hold instead of linear interpolation.
HOLD_FEATURES = {"command", "action", "action_applied", "foot_contact"}
DEFAULT_FIELDS = {
    "joint_pos": "position",
    "joint_vel": "velocity",
    "joint_torque": "effort",
    "base_ang_vel": "angular_velocity",
    "projected_gravity": "orientation",
}
_TOP_KEYS = {"robot", "time", "joint_names", "features", "episode", "dataset", "max_gap"}
_ENTRY_KEYS = {"topic", "field", "transform", "joints", "indices", "scale", "resample",
               "constant"}
_EPISODE_KEYS = {"terrain", "skill", "expert", "success", "termination"}
_DATASET_KEYS = {"name", "description", "license"}


@dataclass
class FieldMap:
    """Where one locodata feature comes from."""

    feature: str
    topic: str | None
    fields: list[str] | None
    transform: str | None = None
    joints: list[str] | None = None
    indices: list[int] | None = None
    scale: float = 1.0
    resample: str = "linear"
    constant: list[float] | None = None

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if v is not None and k != "feature"}


@dataclass
class TopicMapping:
    """A parsed, checked mapping file."""

    source: str
    robot: RobotSpec
    time: str
    joint_names: list[str]
    features: dict[str, FieldMap]
    episode: dict[str, Any] = field(default_factory=dict)
    dataset: dict[str, Any] = field(default_factory=dict)
    max_gap: float = 0.25

    @property
    def topics(self) -> dict[str, list[FieldMap]]:
        out: dict[str, list[FieldMap]] = {}
        for fm in self.features.values():
            if fm.topic is not None:
                out.setdefault(fm.topic, []).append(fm)
        return out

    def as_dict(self) -> dict[str, Any]:
        """A JSON-able form (recorded in the imported dataset's provenance)."""
        return {
            "robot": self.robot.id,
            "time": self.time,
            "joint_names": self.joint_names,
            "features": {k: v.as_dict() for k, v in self.features.items()},
            "episode": self.episode,
            "dataset": self.dataset,
            "max_gap": self.max_gap,
        }


def _fail(where: str, msg: str) -> McapConversionError:
    return McapConversionError(f"{where}: {msg}")


def _read(mapping: str | os.PathLike | dict[str, Any]) -> tuple[str, dict[str, Any]]:
    if isinstance(mapping, dict):
        return "mapping", mapping
    path = Path(mapping)
    data = read_config_file(path, what="mapping file", error=McapConversionError)
    if not isinstance(data, dict):
        raise _fail(str(path), "the mapping must be a mapping (key: value) at the top level")
    return str(path), data


def _robot(where: str, value: Any) -> RobotSpec:

    if value is None:
        raise _fail(where, "'robot' is required (a robot id, a RobotSpec file or an inline spec)")
    try:
        if isinstance(value, dict):
            return RobotSpec.model_validate(value)
        text = str(value)
        if text.endswith((".json", ".yaml", ".yml")):
            base = Path(where).parent if where != "mapping" else Path.cwd()
            return RobotSpec.from_file(base / text if not Path(text).is_absolute() else text)
        return registry.get(text)
    except LocoDataError as exc:
        raise _fail(where, f"robot: {one_line(exc).split(': ', 1)[-1]}") from None
    except Exception as exc:  # noqa: BLE001 - pydantic validation
        raise _fail(where, f"robot: not a valid RobotSpec ({one_line(exc)})") from None


def _entry(where: str, feature: str, raw: Any) -> FieldMap:
    if not isinstance(raw, dict):
        raise _fail(where, f"features.{feature} must be a mapping like {{topic: ..., field: ...}}")
    unknown = set(raw) - _ENTRY_KEYS
    if unknown:
        raise _fail(where, f"features.{feature}: unknown key(s) {sorted(unknown)} "
                           f"(allowed: {sorted(_ENTRY_KEYS)})")
    resample = raw.get("resample", "hold" if feature in HOLD_FEATURES else "linear")
    if resample not in RESAMPLING:
        raise _fail(where, f"features.{feature}.resample must be one of {RESAMPLING}")
    transform = raw.get("transform")
    if transform is not None and transform not in TRANSFORMS:
        raise _fail(where, f"features.{feature}.transform '{transform}' is unknown "
                           f"(known: {', '.join(TRANSFORMS)})")
    width = {**REQUIRED_FEATURES, **OPTIONAL_FEATURES}[feature].width
    if "constant" in raw:
        const = raw["constant"]
        if not isinstance(const, list) or len(const) != width:
            raise _fail(where, f"features.{feature}.constant must be a list of {width} numbers")
        return FieldMap(feature, None, None, constant=[float(c) for c in const])
    topic = raw.get("topic")
    if not isinstance(topic, str) or not topic:
        raise _fail(where, f"features.{feature} needs a 'topic' (or a 'constant')")
    fields = raw.get("field", DEFAULT_FIELDS.get(feature))
    if feature == "projected_gravity" and "field" not in raw and transform is None:
        transform = "quat_to_gravity"
    if fields is None and feature != "command":
        raise _fail(where, f"features.{feature} needs a 'field' (a dotted path or a list)")
    if isinstance(fields, str):
        fields = [fields]
    if fields is not None and (not isinstance(fields, list) or
                               not all(isinstance(f, str) and f for f in fields)):
        raise _fail(where, f"features.{feature}.field must be a dotted path or a list of them")
    joints = raw.get("joints")
    indices = raw.get("indices")
    if indices is not None and (not isinstance(indices, list) or len(indices) != width):
        raise _fail(where, f"features.{feature}.indices must list {width} element indices")
    try:
        scale = float(raw.get("scale", 1.0))
    except (TypeError, ValueError):
        raise _fail(where, f"features.{feature}.scale must be a number") from None
    return FieldMap(feature, topic, fields, transform, joints, indices, scale, resample)


def load_mapping(mapping: str | os.PathLike | dict[str, Any]) -> TopicMapping:
    """Parse and check a mapping file or dict; every problem is one line naming the key."""
    where, data = _read(mapping)
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise _fail(where, f"unknown key(s) {sorted(unknown)} (allowed: {sorted(_TOP_KEYS)})")
    robot = _robot(where, data.get("robot"))
    time_src = data.get("time", "log")
    if time_src not in ("log", "header"):
        raise _fail(where, "'time' must be 'log' (MCAP log time) or 'header' (header.stamp)")
    joint_names = data.get("joint_names", list(robot.joint_names))
    if (not isinstance(joint_names, list) or len(joint_names) != robot.num_joints
            or len(set(joint_names)) != len(joint_names)):
        raise _fail(where, f"'joint_names' must list {robot.num_joints} distinct names "
                           "in the robot's joint order")
    raw_features = data.get("features")
    if not isinstance(raw_features, dict):
        raise _fail(where, "'features' must map locodata features to topics")
    raw_features = dict(raw_features)
    imu = raw_features.pop("imu", None)
    if imu is not None:
        if not isinstance(imu, dict) or "topic" not in imu:
            raise _fail(where, "features.imu must be {topic: ..., gravity: orientation|"
                               "linear_acceleration}")
        gravity = imu.get("gravity", "orientation")
        if gravity not in ("orientation", "linear_acceleration"):
            raise _fail(where, "features.imu.gravity must be orientation or linear_acceleration")
        raw_features.setdefault("base_ang_vel", {"topic": imu["topic"],
                                                 "field": "angular_velocity"})
        raw_features.setdefault("projected_gravity", {
            "topic": imu["topic"], "field": gravity,
            "transform": "quat_to_gravity" if gravity == "orientation" else "accel_to_gravity",
        })
    known = {**REQUIRED_FEATURES, **OPTIONAL_FEATURES}
    bad = [k for k in raw_features if k not in known]
    if bad:
        raise _fail(where, f"features: unknown feature(s) {bad} (known: imu, "
                           f"{', '.join(known)})")
    missing = [k for k in REQUIRED_FEATURES if k not in raw_features]
    if missing:
        raise _fail(where, f"features: no mapping for {', '.join(missing)} "
                           f"(required: {', '.join(REQUIRED_FEATURES)}; imu covers "
                           "base_ang_vel and projected_gravity)")
    features = {k: _entry(where, k, v) for k, v in raw_features.items()}
    episode = data.get("episode") or {}
    dataset = data.get("dataset") or {}
    for key, value, allowed in (("episode", episode, _EPISODE_KEYS),
                                ("dataset", dataset, _DATASET_KEYS)):
        if not isinstance(value, dict) or set(value) - allowed:
            raise _fail(where, f"'{key}' may only hold {sorted(allowed)}")
    try:
        TerrainSpec.parse(episode.get("terrain", "flat"))
    except LocoDataError as exc:
        raise _fail(where, f"episode.terrain: {exc}") from None
    try:
        max_gap = float(data.get("max_gap", 0.25))
    except (TypeError, ValueError):
        raise _fail(where, "'max_gap' must be a number of seconds") from None
    return TopicMapping(where, robot, time_src, list(joint_names), features, dict(episode),
                        dict(dataset), max_gap)
