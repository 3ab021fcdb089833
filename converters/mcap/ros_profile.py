"""ROS 2 profile channels: standard messages in CDR (see :mod:`.mcap_channels` for the table).

Numbers are patched into message templates made by mcap-ros2-support's encoder
(:class:`.mcap_cdr.CdrTemplate`), so every payload is byte-identical to that encoder's output.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from locodata.converters.mcap import schemas as S
from locodata.converters.mcap.cdr import CdrTemplate
from locodata.converters.mcap.channels import (
    BASE_FRAME,
    DEDICATED,
    GRAVITY,
    WORLD_FRAME,
    Channel,
    f64,
    pose_decode,
    pose_features,
    pose_rows,
    split,
)
from locodata.format.models import FeatureSpec, RobotSpec


def _vec(row, keys: str = "xyz") -> dict[str, float]:
    return dict(zip(keys, row, strict=True))


def ros_channels(features: Mapping[str, FeatureSpec], spec: RobotSpec) -> list[Channel]:
    """The ROS 2-profile channels of an episode with these features and this robot."""
    names = list(spec.joint_names)
    nj = len(names)
    has_torque = "joint_torque" in features
    chans: list[Channel] = []

    def header(stamp, frame=BASE_FRAME):
        return {"stamp": {"sec": stamp[0], "nanosec": stamp[1]}, "frame_id": frame}

    def templated(topic, type_name, carried, widths, build, read, slots_of, unpack,
                  *, stamped=True, slot_dtype="float64"):
        tpl = CdrTemplate(type_name, S.ros2_msgdef(type_name), sum(widths), build, read,
                          stamped=stamped, slot_dtype=slot_dtype)

        def enc(arrays, sec, nsec):
            return tpl.encode_all(slots_of(arrays), sec, nsec)

        def dec(payloads):
            return unpack(tpl.decode_all(payloads))

        return Channel(topic, type_name, carried, enc, dec, tpl)

    # /joint_states
    jw = (nj, nj, nj) if has_torque else (nj, nj)
    joint_feats = ("joint_pos", "joint_vel") + (("joint_torque",) if has_torque else ())

    def js_build(v, stamp):
        return {"header": header(stamp), "name": names, "position": v[:nj],
                "velocity": v[nj : 2 * nj], "effort": v[2 * nj :] if has_torque else []}

    chans.append(templated(
        "/joint_states", S.JOINT_STATE, joint_feats, jw, js_build,
        lambda m: [*m.position, *m.velocity, *(m.effort if has_torque else [])],
        lambda a: np.concatenate([f64(a, f, nj) for f in joint_feats], axis=1),
        lambda v: split(v, joint_feats, jw),
    ))

    # /imu (orientation from base_quat when recorded; accelerometer = -g * projected gravity)
    has_quat = "base_quat" in features

    def imu_build(v, stamp):
        ocov = [0.0] * 9 if has_quat else [-1.0] + [0.0] * 8
        return {"header": header(stamp), "orientation": _vec(v[0:4], "xyzw"),
                "orientation_covariance": ocov, "angular_velocity": _vec(v[4:7]),
                "angular_velocity_covariance": [0.0] * 9,
                "linear_acceleration": _vec(v[7:10]),
                "linear_acceleration_covariance": [0.0] * 9}

    def imu_slots(a):
        n = len(a["base_ang_vel"])
        quat = (f64(a, "base_quat", 4)[:, [1, 2, 3, 0]] if has_quat
                else np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
        acc = -GRAVITY * f64(a, "projected_gravity", 3)
        return np.concatenate([quat, f64(a, "base_ang_vel", 3), acc], axis=1)

    def imu_read(m):
        o, w, acc = m.orientation, m.angular_velocity, m.linear_acceleration
        return [o.x, o.y, o.z, o.w, w.x, w.y, w.z, acc.x, acc.y, acc.z]

    chans.append(templated("/imu", S.IMU, ("base_ang_vel",), (10,), imu_build, imu_read,
                           imu_slots, lambda v: {"base_ang_vel": v[:, 4:7]}))

    # /projected_gravity (exact; the Imu accelerometer field is a derived estimate)
    chans.append(templated(
        "/projected_gravity", S.VECTOR3_STAMPED, ("projected_gravity",), (3,),
        lambda v, st: {"header": header(st), "vector": _vec(v)},
        lambda m: [m.vector.x, m.vector.y, m.vector.z],
        lambda a: f64(a, "projected_gravity", 3),
        lambda v: {"projected_gravity": v},
    ))

    # /cmd_vel
    chans.append(templated(
        "/cmd_vel", S.TWIST, ("command",), (3,),
        lambda v, st: {"linear": {"x": v[0], "y": v[1], "z": 0.0},
                       "angular": {"x": 0.0, "y": 0.0, "z": v[2]}},
        lambda m: [m.linear.x, m.linear.y, m.angular.z],
        lambda a: f64(a, "command", 3),
        lambda v: {"command": v},
        stamped=False,
    ))

    for feat in ("action", "action_applied"):
        if feat in features:
            chans.append(_ros_array_channel(templated, f"/{feat}", feat, features[feat],
                                            label="joint"))

    if "base_pos" in features or "base_quat" in features:
        carried = pose_features(features)

        def pose_slots(a):
            pos, rot = pose_rows(features, a)
            return np.concatenate([np.asarray(pos), np.asarray(rot)], axis=1)

        def tf_build(v, st):
            return {"transforms": [{"header": header(st, WORLD_FRAME),
                                    "child_frame_id": BASE_FRAME,
                                    "transform": {"translation": _vec(v[0:3]),
                                                  "rotation": _vec(v[3:7], "xyzw")}}]}

        def tf_read(m):
            t = m.transforms[0].transform
            return [t.translation.x, t.translation.y, t.translation.z,
                    t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w]

        def pose_build(v, st):
            return {"header": header(st, WORLD_FRAME),
                    "pose": {"position": _vec(v[0:3]), "orientation": _vec(v[3:7], "xyzw")}}

        def pose_read(m):
            p, o = m.pose.position, m.pose.orientation
            return [p.x, p.y, p.z, o.x, o.y, o.z, o.w]

        chans.append(templated("/tf", S.TF_MESSAGE, (), (7,), tf_build, tf_read, pose_slots,
                               lambda v: {}))
        chans.append(templated("/base_pose", S.POSE_STAMPED, carried, (7,), pose_build,
                               pose_read, pose_slots,
                               lambda v: pose_decode(carried, v[:, :3], v[:, 3:])))

    for feat, fspec in features.items():
        if feat not in DEDICATED:
            chans.append(_ros_array_channel(templated, f"/locodata/{feat}", feat, fspec,
                                            label=feat))
    return chans


def _ros_array_channel(templated, topic: str, feat: str, fspec: FeatureSpec, *, label: str):
    width = fspec.width
    is_float = np.dtype(fspec.dtype).kind == "f"
    type_name = S.FLOAT64_ARRAY if is_float else S.INT64_ARRAY

    def build(v, st):
        return {"layout": {"dim": [{"label": label, "size": width, "stride": width}],
                           "data_offset": 0}, "data": v}

    def slots(a):
        arr = np.asarray(a[feat]).reshape(-1, width)
        return arr.astype(np.float64 if is_float else np.int64)

    return templated(topic, type_name, (feat,), (width,), build, lambda m: list(m.data), slots,
                     lambda v: {feat: v}, stamped=False,
                     slot_dtype="float64" if is_float else "int64")
