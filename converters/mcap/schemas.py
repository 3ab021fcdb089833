"""Message schemas of the MCAP export: ROS 2 ``.msg`` definitions and Foxglove JSON Schemas.

The ROS 2 definitions are the standard ``sensor_msgs``/``geometry_msgs``/``std_msgs``/
``tf2_msgs`` ones in the concatenated form rosbag2 stores in MCAP schema records (the root
definition, then ``====`` separated ``MSG: pkg/Name`` blocks for every dependency), so any ROS 2
tool decodes the messages. The JSON Schemas are what Foxglove reads for ``json`` channels;
``foxglove.FrameTransform`` and ``foxglove.PoseInFrame`` follow Foxglove's published schemas,
so the 3D panel shows the base pose.
"""

from __future__ import annotations

import json
from typing import Any

#: The MCAP profile and encodings of each export profile.
PROFILES = ("json", "ros2")

# ----------------------------------------------------------------------------- ROS 2 (.msg)
_ROS_BASE: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/MultiArrayDimension": "string label\nuint32 size\nuint32 stride",
    "std_msgs/MultiArrayLayout": "MultiArrayDimension[] dim\nuint32 data_offset",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform"
    ),
}
_ROS_DEPS: dict[str, list[str]] = {
    "std_msgs/Header": ["builtin_interfaces/Time"],
    "std_msgs/MultiArrayLayout": ["std_msgs/MultiArrayDimension"],
    "geometry_msgs/Pose": ["geometry_msgs/Point", "geometry_msgs/Quaternion"],
    "geometry_msgs/Transform": ["geometry_msgs/Vector3", "geometry_msgs/Quaternion"],
    "geometry_msgs/TransformStamped": ["std_msgs/Header", "geometry_msgs/Transform"],
}

JOINT_STATE = "sensor_msgs/msg/JointState"
IMU = "sensor_msgs/msg/Imu"
TWIST = "geometry_msgs/msg/Twist"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
INT64_ARRAY = "std_msgs/msg/Int64MultiArray"

_ROS_ROOTS: dict[str, tuple[str, list[str]]] = {
    JOINT_STATE: (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort",
        ["std_msgs/Header"],
    ),
    IMU: (
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance",
        ["std_msgs/Header", "geometry_msgs/Quaternion", "geometry_msgs/Vector3"],
    ),
    TWIST: ("Vector3 linear\nVector3 angular", ["geometry_msgs/Vector3"]),
    VECTOR3_STAMPED: ("std_msgs/Header header\nVector3 vector", ["std_msgs/Header",
                                                                 "geometry_msgs/Vector3"]),
    POSE_STAMPED: ("std_msgs/Header header\nPose pose", ["std_msgs/Header", "geometry_msgs/Pose"]),
    TF_MESSAGE: ("geometry_msgs/TransformStamped[] transforms",
                 ["geometry_msgs/TransformStamped"]),
    FLOAT64_ARRAY: ("MultiArrayLayout layout\nfloat64[] data", ["std_msgs/MultiArrayLayout"]),
    INT64_ARRAY: ("MultiArrayLayout layout\nint64[] data", ["std_msgs/MultiArrayLayout"]),
}


def _closure(deps: list[str]) -> list[str]:
    out: list[str] = []

    def visit(name: str) -> None:
        if name in out:
            return
        out.append(name)
        for d in _ROS_DEPS.get(name, []):
            visit(d)

    for d in deps:
        visit(d)
    return out


def ros2_msgdef(type_name: str) -> str:
    """The concatenated ``ros2msg`` definition of ``type_name`` (as rosbag2 writes it).

    Example:
        >>> ros2_msgdef("geometry_msgs/msg/Twist").splitlines()[0]
        'Vector3 linear'
    """
    root, deps = _ROS_ROOTS[type_name]
    parts = [root]
    for dep in _closure(deps):
        parts.append("=" * 80 + f"\nMSG: {dep}\n" + _ROS_BASE[dep])
    return "\n".join(parts) + "\n"


# ------------------------------------------------------------------------- JSON Schemas
def _time(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "required": ["sec", "nsec"],
    }


def _xyz(title: str, description: str, keys: str = "xyz") -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {k: {"type": "number"} for k in keys},
        "required": list(keys),
    }


def _numbers(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "description": description}


def _object(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties),
    }


JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "locodata.JointState": _object(
        "locodata.JointState",
        "Measured joint states in the robot's joint order",
        {
            "timestamp": _time("Time of the frame since the episode start"),
            "name": {"type": "array", "items": {"type": "string"}},
            "position": _numbers("joint positions (rad)"),
            "velocity": _numbers("joint velocities (rad/s)"),
            "effort": _numbers("joint torques (N·m); empty when not recorded"),
        },
    ),
    "locodata.Imu": _object(
        "locodata.Imu",
        "Trunk angular velocity and the unit gravity vector, both in the trunk frame",
        {
            "timestamp": _time("Time of the frame since the episode start"),
            "angular_velocity": _xyz("locodata.Vector3", "rad/s"),
            "projected_gravity": _xyz("locodata.Vector3", "unit gravity vector"),
        },
    ),
    "locodata.VelocityCommand": _object(
        "locodata.VelocityCommand",
        "Commanded base velocity (vx, vy in m/s, wz in rad/s)",
        {
            "timestamp": _time("Time of the frame since the episode start"),
            "vx": {"type": "number"},
            "vy": {"type": "number"},
            "wz": {"type": "number"},
        },
    ),
    "locodata.JointAction": _object(
        "locodata.JointAction",
        "Policy action (q_target - q_default) / action_scale and the joint targets it means",
        {
            "timestamp": _time("Time of the frame since the episode start"),
            "name": {"type": "array", "items": {"type": "string"}},
            "action": _numbers("normalised action"),
            "position_target": _numbers("q_default + action_scale * action (rad)"),
        },
    ),
    "locodata.Feature": _object(
        "locodata.Feature",
        "One locodata frame feature",
        {
            "timestamp": _time("Time of the frame since the episode start"),
            "name": {"type": "array", "items": {"type": "string"}},
            "values": {"type": "array", "items": {"type": ["number", "boolean"]}},
        },
    ),
    "foxglove.FrameTransform": _object(
        "foxglove.FrameTransform",
        "A transform between two reference frames in 3D space",
        {
            "timestamp": _time("Timestamp of transform"),
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _xyz("foxglove.Vector3", "Translation component of the transform"),
            "rotation": _xyz("foxglove.Quaternion", "Rotation component of the transform",
                             "xyzw"),
        },
    ),
    "foxglove.PoseInFrame": _object(
        "foxglove.PoseInFrame",
        "A timestamped pose for an object or reference frame in 3D space",
        {
            "timestamp": _time("Timestamp of pose"),
            "frame_id": {"type": "string"},
            "pose": _object(
                "foxglove.Pose",
                "Pose in 3D space",
                {
                    "position": _xyz("foxglove.Vector3", "Position in 3D space"),
                    "orientation": _xyz("foxglove.Quaternion", "Orientation", "xyzw"),
                },
            ),
        },
    ),
}


def json_schema_bytes(name: str) -> bytes:
    """The JSON Schema of ``name`` as stored in the MCAP schema record."""
    return json.dumps(JSON_SCHEMAS[name], separators=(",", ":")).encode()
