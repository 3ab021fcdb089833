"""The exported MCAP files: structure, Foxglove JSON schemas, real ROS 2 decoding, CDR bytes."""

from __future__ import annotations

import json

import jsonschema
import mcap.reader as mcap_reader
import mcap_ros2.decoder as ros2_decoder
import numpy as np
import pytest
from mcap_ros2._dynamic import serialize_dynamic

from locodata.converters.mcap import schemas as mcap_schemas
from locodata.converters.mcap import to_mcap
from locodata.converters.mcap.cdr import CdrTemplate
from locodata.converters.mcap.channels import GRAVITY
from locodata.converters.mcap.plan import channel_plan
from locodata.dataset.synthetic import make_synthetic_dataset

JSON_TOPICS = {
    "/joint_states": "locodata.JointState",
    "/imu": "locodata.Imu",
    "/command": "locodata.VelocityCommand",
    "/action": "locodata.JointAction",
    "/action_applied": "locodata.JointAction",
    "/tf": "foxglove.FrameTransform",
    "/base_pose": "foxglove.PoseInFrame",
    "/locodata/base_lin_vel": "locodata.Feature",
    "/locodata/foot_contact": "locodata.Feature",
}
ROS_TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/imu": "sensor_msgs/msg/Imu",
    "/projected_gravity": "geometry_msgs/msg/Vector3Stamped",
    "/cmd_vel": "geometry_msgs/msg/Twist",
    "/action": "std_msgs/msg/Float64MultiArray",
    "/action_applied": "std_msgs/msg/Float64MultiArray",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/base_pose": "geometry_msgs/msg/PoseStamped",
    "/locodata/base_lin_vel": "std_msgs/msg/Float64MultiArray",
    "/locodata/foot_contact": "std_msgs/msg/Float64MultiArray",
}


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("mcap-export") / "src"
    return make_synthetic_dataset(root, robots=["go1", "stoch3"], terrains=["stairs:0.13"],
                                  episodes_per_group=1, length=(40, 50), privileged=True)


def _summary(path):
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return header, summary, meta


@pytest.mark.parametrize("profile,topics", [("json", JSON_TOPICS), ("ros2", ROS_TOPICS)])
def test_file_structure(ds, tmp_path, profile, topics):
    files = to_mcap(ds, tmp_path / profile, profile=profile)
    assert len(files) == ds.num_episodes
    for path, row in zip(files, ds.episode_rows(), strict=True):
        header, summary, meta = _summary(path)
        assert header.profile == ("ros2" if profile == "ros2" else "")
        assert summary is not None and summary.chunk_indexes
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        channels = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert channels == topics
        counts = summary.statistics.channel_message_counts
        assert set(counts.values()) == {row["length"]}
        assert summary.statistics.message_start_time == 0
        assert summary.statistics.message_end_time == round((row["length"] - 1) * 1e9 / ds.fps)
        assert set(meta) == {"locodata.dataset", "locodata.robot", "locodata.episode"}
        robot = json.loads(meta["locodata.robot"]["json"])
        assert robot == ds.robots[row["robot_id"]].model_dump(mode="json")
        episode = json.loads(meta["locodata.episode"]["json"])
        assert episode["episode_index"] == row["episode_index"]
        assert meta["locodata.episode"]["robot_id"] == row["robot_id"]
        dataset = json.loads(meta["locodata.dataset"]["json"])
        assert dataset["manifest"]["features"].keys() == ds.features.keys()
        assert dataset["export"]["profile"] == profile


def test_json_messages_follow_their_schemas(ds, tmp_path):
    path = to_mcap(ds, tmp_path / "json", profile="json")[0]
    ep = ds.episode(0)
    seen = set()
    validators = {}
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            msg = json.loads(message.data)
            if schema.id not in validators:
                body = json.loads(schema.data)
                cls = jsonschema.validators.validator_for(body)
                cls.check_schema(body)
                validators[schema.id] = cls(body)
            validators[schema.id].validate(msg)
            i = message.sequence
            assert msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"] == message.log_time
            if channel.topic == "/tf":
                assert msg["parent_frame_id"] == "world" and msg["child_frame_id"] == "base"
                t = msg["translation"]
                assert np.float32(t["z"]) == ep["base_pos"][i, 2]
                q = ep["base_quat"][i]
                assert [msg["rotation"][k] for k in "wxyz"] == q.astype(float).tolist()
            if channel.topic == "/action":
                spec = ds.robots["go1"]
                target = np.asarray(spec.default_joint_pos) + spec.action_scale * ep["action"][i]
                assert np.allclose(msg["position_target"], target)
                assert msg["name"] == spec.joint_names
            seen.add(channel.topic)
    assert seen == set(JSON_TOPICS)


def test_ros2_file_decodes_with_mcap_ros2(ds, tmp_path):
    path = to_mcap(ds, tmp_path / "ros2", profile="ros2")[0]
    ep = ds.episode(0)
    spec = ds.robots[ds.episode_rows()[0]["robot_id"]]
    got: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[ros2_decoder.DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            got.setdefault(channel.topic, []).append((message, msg))
    js = got["/joint_states"]
    assert [m.name for _, m in js][0] == spec.joint_names
    assert np.array_equal(np.array([m.position for _, m in js], np.float32), ep["joint_pos"])
    assert np.array_equal(np.array([m.velocity for _, m in js], np.float32), ep["joint_vel"])
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in js]
    assert stamps == [rec.log_time for rec, _ in js]
    imu = [m for _, m in got["/imu"]]
    ang = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                    for m in imu])
    assert np.array_equal(ang.astype(np.float32), ep["base_ang_vel"])
    acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y,
                     m.linear_acceleration.z] for m in imu])
    assert np.allclose(acc, -GRAVITY * ep["projected_gravity"], atol=1e-5)
    quat = np.array([[m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z]
                     for m in imu])
    assert np.array_equal(quat.astype(np.float32), ep["base_quat"])
    assert imu[0].header.frame_id == "base"
    cmd = np.array([[m.linear.x, m.linear.y, m.angular.z] for _, m in got["/cmd_vel"]])
    assert np.array_equal(cmd.astype(np.float32), ep["command"])
    act = np.array([m.data for _, m in got["/action"]])
    assert np.array_equal(act.astype(np.float32), ep["action"])
    assert got["/action"][0][1].layout.dim[0].size == 12
    tf = [m.transforms[0] for _, m in got["/tf"]]
    assert tf[0].header.frame_id == "world" and tf[0].child_frame_id == "base"
    pos = np.array([[t.transform.translation.x, t.transform.translation.y,
                     t.transform.translation.z] for t in tf])
    assert np.array_equal(pos.astype(np.float32), ep["base_pos"])
    contact = np.array([m.data for _, m in got["/locodata/foot_contact"]])
    assert np.array_equal(contact.astype(np.float32), ep["foot_contact"])


@pytest.mark.parametrize("profile", ["json", "ros2"])
def test_every_channel_round_trips_alone(ds, profile):
    """Each channel's decode inverts its encode (fast CDR path included)."""
    ep = ds.episode(0)
    spec = ds.robots[ds.episode_rows()[0]["robot_id"]]
    n = len(ep["joint_pos"])
    sec, nsec = np.arange(n), np.full(n, 5, np.int64)
    for ch in channel_plan(profile, ds.features, spec):
        decoded = ch.decode(ch.encode(ep, sec, nsec))
        assert set(decoded) == set(ch.features)
        for name, values in decoded.items():
            assert np.array_equal(values.astype(np.float32), ep[name].reshape(n, -1)), name


def test_cdr_template_bytes_equal_the_mcap_ros2_encoder(ds):
    """The numpy fast path writes exactly what mcap-ros2-support's encoder writes."""
    ep = ds.episode(1)
    spec = ds.robots[ds.episode_rows()[1]["robot_id"]]
    n = len(ep["joint_pos"])
    rng = np.random.default_rng(0)
    sec = rng.integers(0, 2**31 - 1, n)
    nsec = rng.integers(0, 10**9, n)
    checked = 0
    for ch in channel_plan("ros2", ds.features, spec):
        fast = ch.encode(ep, sec, nsec)
        encode = serialize_dynamic(ch.schema_name, mcap_schemas.ros2_msgdef(ch.schema_name))
        template = ch.template
        assert isinstance(template, CdrTemplate)
        assert template.fast, ch.topic
        slots = template.decode_all(fast)
        for i in range(n):
            msg = template.build(slots[i].tolist(), (int(sec[i]), int(nsec[i])))
            assert encode[ch.schema_name](msg) == fast[i], (ch.topic, i)
        checked += 1
    assert checked == len(ROS_TOPICS)


def test_cdr_generic_fallback_matches_fast_path():
    msgdef = mcap_schemas.ros2_msgdef(mcap_schemas.JOINT_STATE)
    names = [f"j{i}" for i in range(3)]

    def build(v, st):
        return {"header": {"stamp": {"sec": st[0], "nanosec": st[1]}, "frame_id": "base"},
                "name": names, "position": v[:3], "velocity": v[3:], "effort": []}

    def read(m):
        return [*m.position, *m.velocity]

    fast = CdrTemplate(mcap_schemas.JOINT_STATE, msgdef, 6, build, read)
    slow = CdrTemplate(mcap_schemas.JOINT_STATE, msgdef, 6, build, read)
    slow.template = None  # force the generic encoder/decoder
    values = np.random.default_rng(1).standard_normal((7, 6))
    sec, nsec = np.arange(7), np.arange(7) * 1000
    a, b = fast.encode_all(values, sec, nsec), slow.encode_all(values, sec, nsec)
    assert a == b
    assert np.array_equal(slow.decode_all(a), values)
    # last 12 bytes: the last velocity (float64) and the empty effort array's length (uint32)
    patched = [a[0][:-12] + np.float64(42.0).tobytes() + a[0][-4:]] + a[1:]
    assert fast.decode_all(patched)[0, 5] == 42.0
    renamed = [m.replace(b"j1\x00", b"jX\x00") for m in a]  # off-template: generic decoder
    assert np.array_equal(fast.decode_all(renamed), values)
