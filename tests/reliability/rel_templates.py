"""Small, valid inputs for every reader; the fuzzers mutate copies of them.

Also holds the MCAP record-level mutator: byte damage alone mostly trips MCAP's CRCs, so to reach
the importer's own checks a case can rewrite a valid file with one metadata record or message
changed (a new, CRC-correct file).
"""

from __future__ import annotations

import io
import json
import random
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from rel_mutate import BYTES_KINDS, JSON_KINDS, dump_json, mutate_bytes, mutate_json

from locodata.dataset.synthetic import make_synthetic_dataset

MCAP_KINDS = tuple(f"meta_json:{k}" for k in JSON_KINDS) + tuple(
    f"msg_bytes:{k}" for k in ("truncate", "bitflip", "random", "empty", "append")) + (
    "meta_drop", "meta_text", "msg_drop_channel", "msg_duplicate", "msg_time_backwards",
    "msg_json", "channel_topic")


@dataclass
class Template:
    """A template folder and the files (relative paths) a case may mutate."""

    root: Path
    files: list[str]
    digest: str = ""
    entry: str = ""  # what the reader is given, relative to the case folder ("" = the folder)
    extra: dict[str, str] = field(default_factory=dict)


def _files(root: Path, skip: tuple[str, ...] = ("README.md",)) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")
                  if p.is_file() and not p.name.startswith(".") and p.name not in skip)


def build_dataset_template(root: Path) -> Template:
    """Two robots × two terrains × two episodes in three shards, with stats."""
    from rel_targets import dataset_digest

    make_synthetic_dataset(root, robots=("go1", "b2"), terrains=("flat", "stairs:0.13"),
                           episodes_per_group=2, length=(10, 30), seed=1, commit_every=3,
                           shard_size_mb=0.02)
    return Template(root, _files(root), dataset_digest(str(root)))


def build_lerobot_template(dataset: Path, root: Path) -> dict[str, Template]:
    """A LeRobot v3.0 export (with locodata's sidecar) and a plain one read through a mapping."""
    from locodata.converters.lerobot import to_lerobot

    ours = root / "ours"
    to_lerobot(dataset, ours)
    plain = root / "plain"
    to_lerobot(dataset, plain)
    (plain / "meta" / "locodata.json").unlink()
    mapping = root / "mapping.yaml"
    info = json.loads((plain / "meta" / "info.json").read_text())
    state = "observation.state"
    names = list(info["features"])
    feats = {"joint_pos": f"{state}[0:12]", "joint_vel": f"{state}[12:24]",
             "projected_gravity": f"{state}[48:51]", "base_ang_vel": f"{state}[51:54]",
             "command": f"{state}[54:57]", "action": "action"}
    assert state in names and "action" in names
    mapping.write_text(yaml.safe_dump({"robot": "go1", "features": feats, "terrain": "flat"}))
    return {"ours": Template(ours, _files(ours)),
            "plain": Template(plain, _files(plain), extra={"mapping": str(mapping)})}


def build_mcap_templates(dataset: Path, root: Path) -> dict[str, Template]:
    """One exported episode file per profile (json, ros2)."""
    import locodata
    from locodata.converters.mcap import to_mcap

    ds = locodata.open(dataset).select(episodes=[0])
    out = {}
    for profile in ("json", "ros2"):
        folder = root / profile
        files = to_mcap(ds, folder, profile=profile)
        out[profile] = Template(folder, [files[0].name], entry=files[0].name)
    return out


def build_rosbag_template(root: Path) -> Template:
    """A 1 s rosbag2-style recording written by mcap-ros2-support, and its topic mapping."""
    from mcap_ros2.writer import Writer

    import locodata
    from locodata.converters.mcap.schemas import ros2_msgdef

    root.mkdir(parents=True, exist_ok=True)
    spec = locodata.robots.get("go1")
    q0 = np.asarray(spec.default_joint_pos)
    t0 = 1_700_000_000 * 10**9
    path = root / "run.mcap"
    with open(path, "wb") as f, Writer(f) as w:
        def register(name: str):
            return w.register_msgdef(name, ros2_msgdef(name))

        js = register("sensor_msgs/msg/JointState")
        imu = register("sensor_msgs/msg/Imu")
        tw = register("geometry_msgs/msg/Twist")
        arr = register("std_msgs/msg/Float64MultiArray")
        for k in range(100):  # 1 s at 100 Hz, commands at 5 Hz, targets at 50 Hz
            t = t0 + k * 10_000_000
            s = k * 0.01
            q = q0 + 0.1 * np.sin(6.0 * s + np.arange(12))
            head = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "base"}
            w.write_message("/joint_states", js, {
                "header": head, "name": list(spec.joint_names), "position": q.tolist(),
                "velocity": (0.6 * np.cos(6.0 * s + np.arange(12))).tolist(),
                "effort": [0.0] * 12}, log_time=t, publish_time=t)
            w.write_message("/imu", imu, {
                "header": head, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "angular_velocity": {"x": 0.1, "y": 0.0, "z": 0.2},
                "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 9.81}},
                log_time=t + 1000, publish_time=t + 1000)
            if k % 20 == 0:
                w.write_message("/cmd_vel", tw, {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                                                 "angular": {"x": 0.0, "y": 0.0, "z": 0.1}},
                                log_time=t, publish_time=t)
            if k % 2 == 0:
                w.write_message("/targets", arr, {"layout": {"dim": [], "data_offset": 0},
                                                  "data": q.tolist()},
                                log_time=t + 2000, publish_time=t + 2000)
    mapping = root / "mapping.yaml"
    mapping.write_text(yaml.safe_dump({
        "robot": "go1",
        "features": {
            "joint_pos": {"topic": "/joint_states", "field": "position"},
            "joint_vel": {"topic": "/joint_states", "field": "velocity"},
            "imu": {"topic": "/imu"},
            "command": {"topic": "/cmd_vel"},
            "action": {"topic": "/targets", "field": "data", "transform": "joint_target"},
        },
        "episode": {"terrain": "flat"},
    }))
    return Template(root, ["run.mcap", "mapping.yaml"], entry="run.mcap",
                    extra={"mapping": "mapping.yaml"})


def build_spec_templates(root: Path) -> dict[str, Template]:
    """RobotSpec (JSON and YAML), setting spec, LeRobot and MCAP mapping files."""
    import locodata

    root.mkdir(parents=True, exist_ok=True)
    spec = locodata.robots.get("go1").model_dump(mode="json")
    spec["id"] = "my-go1"
    files = {
        "robot.json": json.dumps(spec, indent=2),
        "robot.yaml": yaml.safe_dump(spec),
        "setting.yaml": yaml.safe_dump({"name": "mine", "flat": ["go1", "b2"], "stair": ["go1"],
                                        "description": "fuzz", "stair_heights": [0.13],
                                        "episodes_per_group": 4}),
        "setting.json": json.dumps({"name": "mine2", "flat": ["a1"], "stair": ["b2"]}),
        "lerobot_mapping.yaml": yaml.safe_dump({
            "robot": "go1", "terrain": "stairs:0.13", "skill": "stair",
            "features": {"joint_pos": "observation.state[0:12]", "joint_vel": "obs.v",
                         "projected_gravity": "imu[3:6]", "base_ang_vel": "imu[0:3]",
                         "command": [0.5, 0.0, 0.0], "action": "action"}}),
        "mcap_mapping.yaml": yaml.safe_dump({
            "robot": "go1", "time": "header",
            "features": {"joint_pos": {"topic": "/js", "field": "position"},
                         "joint_vel": {"topic": "/js", "field": "velocity"},
                         "imu": {"topic": "/imu"}, "command": {"topic": "/cmd_vel"},
                         "action": {"topic": "/t", "field": "data"}},
            "episode": {"terrain": "flat"}, "max_gap": 0.5}),
    }
    out = {}
    for name, text in files.items():
        (root / name).write_text(text)
        out[name] = Template(root, [name], entry=name)
    return out


# -------------------------------------------------------------------------- MCAP records
def mutate_mcap(data: bytes, kind: str, rng: random.Random) -> bytes:
    """Rewrite a valid MCAP file with one record-level change (see :data:`MCAP_KINDS`)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    messages = [(ch.id, msg) for _, ch, msg in reader.iter_messages(log_time_order=False)]
    channels = dict(summary.channels)
    schemas = dict(summary.schemas)
    head, _, sub = kind.partition(":")
    if head == "meta_json" and metadata:
        i = rng.randrange(len(metadata))
        name, rec = metadata[i]
        key = "json" if "json" in rec else rng.choice(list(rec) or ["json"])
        try:
            doc = json.loads(rec.get(key, "{}"))
        except ValueError:
            doc = {}
        rec = dict(rec)
        rec[key] = dump_json(mutate_json(doc, sub, rng), rng).decode()
        metadata[i] = (name, rec)
    elif head == "meta_drop" and metadata:
        metadata.pop(rng.randrange(len(metadata)))
    elif head == "meta_text" and metadata:
        i = rng.randrange(len(metadata))
        rec = {k: rng.choice(["", "{", "null", "[]", "x" * 100]) for k in metadata[i][1]}
        metadata[i] = (metadata[i][0], rec)
    elif head == "msg_bytes" and messages:
        i = rng.randrange(len(messages))
        ch, msg = messages[i]
        messages[i] = (ch, _with(msg, data=mutate_bytes(msg.data, sub, rng)))
    elif head == "msg_json" and messages:
        i = rng.randrange(len(messages))
        ch, msg = messages[i]
        try:
            doc = json.loads(msg.data)
        except ValueError:
            doc = {}
        new = dump_json(mutate_json(doc, rng.choice(JSON_KINDS), rng), rng)
        messages[i] = (ch, _with(msg, data=new))
    elif head == "msg_drop_channel" and channels:
        gone = rng.choice(list(channels))
        messages = [(c, m) for c, m in messages if c != gone]
    elif head == "msg_duplicate" and messages:
        i = rng.randrange(len(messages))
        messages.insert(rng.randrange(len(messages) + 1), messages[i])
    elif head == "msg_time_backwards" and messages:
        i = rng.randrange(len(messages))
        ch, msg = messages[i]
        t = rng.choice([0, max(0, msg.log_time - 10**9), 2**63 - 1])
        messages[i] = (ch, _with(msg, log_time=t, publish_time=t))
    elif head == "channel_topic" and channels:
        cid = rng.choice(list(channels))
        c = channels[cid]
        channels[cid] = type(c)(id=c.id, topic=rng.choice(["", "/x", c.topic + "_"]),
                                message_encoding=c.message_encoding, schema_id=c.schema_id,
                                metadata=dict(c.metadata))
    out = io.BytesIO()
    w = Writer(out, compression=CompressionType.ZSTD)
    w.start(profile=reader.get_header().profile, library="locodata-fuzz")
    schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in schemas.items()}
    channel_ids = {cid: w.register_channel(c.topic, c.message_encoding,
                                           schema_ids.get(c.schema_id, 0), dict(c.metadata))
                   for cid, c in channels.items()}
    for cid, msg in messages:
        w.add_message(channel_ids[cid], msg.log_time, msg.data, msg.publish_time, msg.sequence)
    for name, rec in metadata:
        w.add_metadata(name, rec)
    w.finish()
    return out.getvalue()


def _with(msg, **changes):
    fields = {"channel_id": msg.channel_id, "sequence": msg.sequence, "log_time": msg.log_time,
              "publish_time": msg.publish_time, "data": msg.data}
    fields.update(changes)
    return type(msg)(**fields)


def mcap_kinds() -> tuple[str, ...]:
    return BYTES_KINDS + MCAP_KINDS
