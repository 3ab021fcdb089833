"""Bad input to the MCAP converters: one LocoDataError line, nothing half-written at the target."""

from __future__ import annotations

import json
import shutil

import mcap.reader as mcap_reader
import mcap.writer as mcap_writer
import pytest

from locodata.converters.mcap import McapConversionError, from_mcap, to_mcap
from locodata.dataset.synthetic import make_synthetic_dataset
from locodata.errors import LocoDataError


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    base = tmp_path_factory.mktemp("mcap-bad")
    ds = make_synthetic_dataset(base / "src", robots=["go1"], terrains=["flat"],
                                episodes_per_group=2, length=30)
    return {p: to_mcap(ds, base / p, profile=p) for p in ("json", "ros2")}


def rewrite(src, dst, *, drop_topic=None, drop_sequence=None, edit=None, metadata=None):
    """Copy an MCAP record by record, optionally dropping/altering messages or metadata."""
    with open(src, "rb") as f:
        reader = mcap_reader.make_reader(f)
        header = reader.get_header()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = list(reader.iter_messages(log_time_order=False))
    if metadata:
        meta = metadata(meta)
    with open(dst, "wb") as f:
        w = mcap_writer.Writer(f)
        w.start(profile=header.profile, library="test")
        schemas, channels = {}, {}
        for name, data in meta.items():
            w.add_metadata(name, data)
        for schema, channel, message in messages:
            if channel.topic == drop_topic:
                continue
            if channel.topic == (drop_sequence or (None, None))[0] and \
                    message.sequence == drop_sequence[1]:
                continue
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas[schema.id])
            data = message.data
            if edit is not None:
                data = edit(channel.topic, message.sequence, data)
            w.add_message(channels[channel.id], message.log_time, data, message.publish_time,
                          message.sequence)
        w.finish()


def fails(tmp_path, src, *needles, **kwargs):
    out = tmp_path / "target"
    with pytest.raises(LocoDataError) as info:
        from_mcap(src, out, **kwargs)
    msg = str(info.value)
    assert "\n" not in msg
    for needle in needles:
        assert needle in msg, msg
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".target")] == []
    return msg


@pytest.mark.parametrize("profile", ["json", "ros2"])
def test_truncated_export(exported, tmp_path, profile):
    folder = tmp_path / "in"
    folder.mkdir()
    for f in exported[profile]:
        shutil.copy(f, folder / f.name)
    victim = folder / exported[profile][1].name
    data = victim.read_bytes()
    for size in (len(data) - 10, len(data) // 2, 20, 3):
        victim.write_bytes(data[:size])
        fails(tmp_path, folder, victim.name, "unreadable MCAP")


def test_corrupt_chunk_fails_the_crc(exported, tmp_path):
    src = exported["ros2"][0]
    with open(src, "rb") as f:
        chunk = mcap_reader.make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(src.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle : middle + 16] = bytes(16)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    fails(tmp_path, bad, "bad.mcap", "unreadable MCAP")


@pytest.mark.parametrize("profile,topic", [("json", "/imu"), ("ros2", "/projected_gravity")])
def test_missing_channel(exported, tmp_path, profile, topic):
    bad = tmp_path / "nochan.mcap"
    rewrite(exported[profile][0], bad, drop_topic=topic)
    fails(tmp_path, bad, f"channel '{topic}'", "missing")


def test_missing_message(exported, tmp_path):
    bad = tmp_path / "gap.mcap"
    rewrite(exported["json"][0], bad, drop_sequence=("/action", 7))
    fails(tmp_path, bad, "'/action' has 29 messages", "30 frames")


@pytest.mark.parametrize("profile", ["json", "ros2"])
def test_wrong_shape(exported, tmp_path, profile):
    def edit(topic, seq, data):
        if topic != "/joint_states" or seq != 3:
            return data
        if profile == "json":
            msg = json.loads(data)
            msg["position"] = msg["position"][:11]
            return json.dumps(msg).encode()
        from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

        from locodata.converters.mcap.schemas import JOINT_STATE, ros2_msgdef

        msg = generate_dynamic(JOINT_STATE, ros2_msgdef(JOINT_STATE))[JOINT_STATE](data)
        return serialize_dynamic(JOINT_STATE, ros2_msgdef(JOINT_STATE))[JOINT_STATE]({
            "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "base"},
            "name": msg.name, "position": msg.position[:11], "velocity": msg.velocity,
            "effort": [],
        })

    bad = tmp_path / "shape.mcap"
    rewrite(exported[profile][0], bad, edit=edit)
    detail = ("frame 3 holds 11 values" if profile == "json"
              else "message 3 holds 23 numbers, expected 24")
    fails(tmp_path, bad, "shape.mcap", "'/joint_states' cannot be decoded", detail)


def test_broken_metadata(exported, tmp_path):
    def break_episode(meta):
        meta["locodata.episode"]["json"] = "{not json"
        return meta

    bad = tmp_path / "meta.mcap"
    rewrite(exported["json"][0], bad, metadata=break_episode)
    fails(tmp_path, bad, "metadata record 'locodata.episode' is not valid")


def test_files_from_two_exports_are_refused(exported, tmp_path, tmp_path_factory):
    folder = tmp_path / "mixed"
    folder.mkdir()
    shutil.copy(exported["json"][0], folder / "a.mcap")
    shutil.copy(exported["ros2"][1], folder / "b.mcap")
    fails(tmp_path, folder, "b.mcap", "different export")


def test_targets_and_arguments(exported, tmp_path):
    src = exported["json"][0].parent
    with pytest.raises(McapConversionError, match="unknown MCAP profile 'protobuf'"):
        to_mcap(tmp_path, tmp_path / "x", profile="protobuf")
    fails(tmp_path, tmp_path / "nothing-here", "no such file")
    empty = tmp_path / "empty"
    empty.mkdir()
    fails(tmp_path, empty, "no .mcap files")
    with pytest.raises(McapConversionError, match="fps must be positive"):
        from_mcap(src, tmp_path / "y", mapping={"robot": "go1"}, fps=0)

    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    with pytest.raises(LocoDataError, match="not empty"):
        from_mcap(src, taken)
    with pytest.raises(LocoDataError, match="not empty"):
        to_mcap(exported_source(exported), taken)
    assert (taken / "keep.txt").read_text() == "mine"

    # overwrite replaces only after success; a failed overwrite keeps the old content
    bad = tmp_path / "in"
    bad.mkdir()
    (bad / "x.mcap").write_bytes(b"not an mcap at all")
    with pytest.raises(LocoDataError, match="unreadable MCAP"):
        from_mcap(bad, taken, overwrite=True)
    assert (taken / "keep.txt").read_text() == "mine"
    ds = from_mcap(src, taken, overwrite=True)
    assert ds.num_episodes == 2 and not (taken / "keep.txt").exists()


def exported_source(exported) -> str:
    return str(exported["json"][0].parent.parent / "src")
