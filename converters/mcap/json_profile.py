"""JSON profile channels: JSON-schema messages Foxglove opens (table in :mod:`.mcap_channels`).

Messages are rendered from printf templates. float32 features are written with 9 significant
digits (``%.9g``): 9 digits identify every float32, and the float64 a JSON parser makes of them
lies far inside that float32's rounding interval, so casting back gives the same bits. float64
features use Python's shortest round-trip ``repr``; integers and booleans are written as such.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence

import numpy as np

from locodata.converters.mcap.channels import (
    BASE_FRAME,
    DEDICATED,
    WORLD_FRAME,
    Channel,
    f64,
    pose_decode,
    pose_features,
    pose_rows,
    take,
)
from locodata.format.models import FeatureSpec, RobotSpec

_TIMESTAMP = '"timestamp":{"sec":%d,"nsec":%d}'
_NEG_ZERO = re.compile(r"(?<![\d.eE])-0(?=[,\]}])")  # "%g" writes -0.0 as "-0", an int in JSON


def _num(spec: FeatureSpec | None) -> str:
    return "%r" if spec is not None and spec.dtype == "float64" else "%.9g"


def _list(width: int, fmt: str) -> str:
    return "[" + ",".join([fmt] * width) + "]"


def _obj(keys: str, fmt: str) -> str:
    return "{" + ",".join(f'"{k}":{fmt}' for k in keys) + "}"


def _literal(value: object) -> str:
    return json.dumps(value, separators=(",", ":"), ensure_ascii=False).replace("%", "%%")


def _render(template: str, sec: np.ndarray, nsec: np.ndarray, blocks: Sequence[np.ndarray]
            ) -> list[bytes]:
    """Fill ``template`` once per frame with (sec, nsec, *block values)."""
    table = np.column_stack([np.asarray(sec, np.float64), np.asarray(nsec, np.float64),
                             *[np.asarray(b, np.float64) for b in blocks]])
    texts = [template % tuple(row) for row in table.tolist()]
    if any(np.any(np.signbit(b) & (b == 0)) for b in blocks):
        texts = [_NEG_ZERO.sub("-0.0", t) for t in texts]
    return [t.encode() for t in texts]


def _loads(payloads: Sequence[bytes]) -> list[dict]:
    msgs = json.loads(b"[" + b",".join(payloads) + b"]")  # one parse for the whole channel
    if len(msgs) != len(payloads):
        raise ValueError("a message holds more than one JSON value")
    return msgs


def json_channels(features: Mapping[str, FeatureSpec], spec: RobotSpec) -> list[Channel]:
    """The JSON-profile channels of an episode with these features and this robot."""
    names = list(spec.joint_names)
    nj = len(names)
    has_torque = "joint_torque" in features
    fmt = {k: _num(v) for k, v in features.items()}
    chans: list[Channel] = []

    joint_feats = ("joint_pos", "joint_vel") + (("joint_torque",) if has_torque else ())
    joint_tpl = ("{" + _TIMESTAMP + ',"name":' + _literal(names)
                 + ',"position":' + _list(nj, fmt["joint_pos"])
                 + ',"velocity":' + _list(nj, fmt["joint_vel"])
                 + ',"effort":' + (_list(nj, fmt["joint_torque"]) if has_torque else "[]") + "}")
    keys = {"joint_pos": "position", "joint_vel": "velocity", "joint_torque": "effort"}
    chans.append(Channel(
        "/joint_states", "locodata.JointState", joint_feats,
        lambda a, s, n: _render(joint_tpl, s, n, [f64(a, f, nj) for f in joint_feats]),
        lambda p: _decode_lists(_loads(p), {f: keys[f] for f in joint_feats}),
    ))

    imu_tpl = ("{" + _TIMESTAMP + ',"angular_velocity":' + _obj("xyz", fmt["base_ang_vel"])
               + ',"projected_gravity":' + _obj("xyz", fmt["projected_gravity"]) + "}")
    chans.append(Channel(
        "/imu", "locodata.Imu", ("base_ang_vel", "projected_gravity"),
        lambda a, s, n: _render(imu_tpl, s, n, [f64(a, "base_ang_vel", 3),
                                                f64(a, "projected_gravity", 3)]),
        lambda p: _decode_objects(_loads(p), {"base_ang_vel": ("angular_velocity", "xyz"),
                                              "projected_gravity": ("projected_gravity", "xyz")}),
    ))

    c = fmt["command"]
    cmd_tpl = "{" + _TIMESTAMP + f',"vx":{c},"vy":{c},"wz":{c}' + "}"
    chans.append(Channel(
        "/command", "locodata.VelocityCommand", ("command",),
        lambda a, s, n: _render(cmd_tpl, s, n, [f64(a, "command", 3)]),
        lambda p: {"command": take(_loads(p), lambda m: [m["vx"], m["vy"], m["wz"]])},
    ))

    q_default = np.asarray(spec.default_joint_pos, np.float64)
    for feat in ("action", "action_applied"):
        if feat in features:
            chans.append(_action_channel(feat, names, q_default, spec.action_scale, fmt[feat]))
    if "base_pos" in features or "base_quat" in features:
        chans.extend(_pose_channels(features, fmt))
    for feat, fspec in features.items():
        if feat not in DEDICATED:
            chans.append(_feature_channel(feat, fspec))
    return chans


def _decode_lists(msgs: list[dict], keys: Mapping[str, str]) -> dict[str, np.ndarray]:
    return {feat: take(msgs, lambda m, k=key: m[k]) for feat, key in keys.items()}


def _decode_objects(msgs: list[dict], keys: Mapping[str, tuple[str, str]]
                    ) -> dict[str, np.ndarray]:
    return {feat: take(msgs, lambda m, k=key, c=comps: [m[k][x] for x in c])
            for feat, (key, comps) in keys.items()}


def _action_channel(feat: str, names: list[str], q_default: np.ndarray, scale: float,
                    fmt: str) -> Channel:
    nj = len(names)
    tpl = ("{" + _TIMESTAMP + ',"name":' + _literal(names) + ',"action":' + _list(nj, fmt)
           + ',"position_target":' + _list(nj, "%.9g") + "}")

    def enc(arrays, sec, nsec):
        act = f64(arrays, feat, nj)
        return _render(tpl, sec, nsec, [act, q_default[None, :] + scale * act])

    return Channel(f"/{feat}", "locodata.JointAction", (feat,), enc,
                   lambda p: _decode_lists(_loads(p), {feat: "action"}))


def _pose_channels(features: Mapping[str, FeatureSpec], fmt: Mapping[str, str]) -> list[Channel]:
    carried = pose_features(features)
    p = fmt.get("base_pos", "%.9g")
    q = fmt.get("base_quat", "%.9g")
    tf_tpl = ("{" + _TIMESTAMP + f',"parent_frame_id":"{WORLD_FRAME}","child_frame_id":'
              f'"{BASE_FRAME}","translation":' + _obj("xyz", p) + ',"rotation":'
              + _obj("xyzw", q) + "}")
    pose_tpl = ("{" + _TIMESTAMP + f',"frame_id":"{WORLD_FRAME}","pose":{{"position":'
                + _obj("xyz", p) + ',"orientation":' + _obj("xyzw", q) + "}}")

    def enc(template):
        return lambda a, s, n: _render(template, s, n, list(pose_rows(features, a)))

    def dec(payloads):
        poses = [m["pose"] for m in _loads(payloads)]
        pos = take(poses, lambda m: [m["position"][k] for k in "xyz"])
        rot = take(poses, lambda m: [m["orientation"][k] for k in "xyzw"])
        return pose_decode(carried, pos, rot)

    return [
        Channel("/tf", "foxglove.FrameTransform", (), enc(tf_tpl), lambda p: {}),
        Channel("/base_pose", "foxglove.PoseInFrame", carried, enc(pose_tpl), dec),
    ]


def _feature_channel(feat: str, fspec: FeatureSpec) -> Channel:
    """Any other feature as ``{"name": [...], "values": [...]}`` (ints and bools exact)."""
    width = fspec.width
    dtype = np.dtype(fspec.dtype)
    prefix = "{" + _TIMESTAMP + ',"name":' + _literal(list(fspec.names or [])) + ',"values":'

    def enc(arrays, sec, nsec):
        values = np.asarray(arrays[feat]).reshape(-1, width)
        if dtype.kind == "f":
            return _render(prefix + _list(width, _num(fspec)) + "}", sec, nsec, [values])
        stamps = [prefix % (s, n) for s, n in zip(sec.tolist(), nsec.tolist(), strict=True)]
        rows = values.tolist()
        return [(head + json.dumps(row, separators=(",", ":")) + "}").encode()
                for head, row in zip(stamps, rows, strict=True)]

    want = np.float64 if dtype.kind == "f" else dtype
    return Channel(f"/locodata/{feat}", "locodata.Feature", (feat,), enc,
                   lambda p: {feat: take(_loads(p), lambda m: m["values"], want)})
