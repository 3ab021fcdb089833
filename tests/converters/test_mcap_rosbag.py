"""Import of rosbag2-style MCAP recordings written by mcap-ros2-support's ROS 2 writer."""

from __future__ import annotations

import json

import mcap_ros2.writer as ros2_writer
import numpy as np
import pytest
import yaml

import locodata
from locodata.converters.mcap import McapConversionError, from_mcap, to_mcap
from locodata.converters.mcap.schemas import ros2_msgdef
from locodata.dataset.synthetic import make_synthetic_dataset

T0 = 1_700_000_000 * 10**9  # a realistic wall-clock epoch, ns
MS = 1_000_000
BAG_LEGS = ["FR", "FL", "RR", "RL"]  # a Unitree-style bag: other leg order, other names
CANON = [f"{leg}_{j}_joint" for leg in ("FL", "FR", "RL", "RR") for j in ("hip", "thigh", "calf")]
BAG_NAMES = [f"{leg}_{j}_joint" for leg in BAG_LEGS for j in ("hip", "thigh", "calf")]
STRING_DEF = "string data\n"
SPEC = locodata.robots.get("go1")
Q0 = np.asarray(SPEC.default_joint_pos)


def q_of(t: np.ndarray) -> np.ndarray:
    """Canonical-order joint angles at times t (s): each joint its own phase."""
    return Q0[None, :] + 0.1 * np.sin(2 * np.pi * 0.8 * t[:, None] + np.arange(12)[None, :])


def qd_of(t: np.ndarray) -> np.ndarray:
    w = 2 * np.pi * 0.8
    return 0.1 * w * np.cos(w * t[:, None] + np.arange(12)[None, :])


def rpy_of(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return 0.1 * np.sin(t), 0.05 * np.cos(1.3 * t), 0.3 * t


def quat_from_rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = (np.cos(r / 2), np.sin(r / 2), np.cos(p / 2), np.sin(p / 2),
                              np.cos(y / 2), np.sin(y / 2))
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)  # w, x, y, z


def gravity_of(t: np.ndarray) -> np.ndarray:
    """Unit gravity in the body frame from rotation matrices (independent of the importer)."""
    out = []
    for r, p, y in zip(*rpy_of(t), strict=True):
        rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
        ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
        rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        out.append((rz @ ry @ rx).T @ np.array([0.0, 0.0, -1.0]))
    return np.array(out)


def ang_of(t: np.ndarray) -> np.ndarray:
    return np.stack([0.2 * np.cos(t), -0.1 * np.sin(2 * t), 0.3 + 0 * t], 1)


CMD_VX = [0.5, 0.5, 0.8, 0.8, 1.0, 1.0, 0.2, 0.2, 0.2, 0.0, 0.0, 0.0]  # every 200 ms
ACT_RNG = np.random.default_rng(11)
ACTIONS = ACT_RNG.uniform(-1, 1, (60, 12))  # canonical order, every 50 ms


def _header(t_ns: int, frame: str = "base") -> dict:
    return {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": frame}


def _bag_order(canonical: np.ndarray) -> list[float]:
    return [float(canonical[CANON.index(n)]) for n in BAG_NAMES]


def write_bag(path, *, duration=2.0, js_hook=None, imu_topic="/imu", drop_after=None,
              gap=None, action_width=12):
    """A 2 s recording: 400 Hz joint states, 200 Hz IMU, 5 Hz cmd_vel, 20 Hz joint targets."""
    rng = np.random.default_rng(5)
    with open(path, "wb") as f, ros2_writer.Writer(f) as w:
        def register(type_name):
            return w.register_msgdef(type_name, ros2_msgdef(type_name))

        js = register("sensor_msgs/msg/JointState")
        imu = register("sensor_msgs/msg/Imu")
        twist = register("geometry_msgs/msg/Twist")
        arr = register("std_msgs/msg/Float64MultiArray")
        text = w.register_msgdef("std_msgs/msg/String", STRING_DEF)
        events = []
        n_js = int(duration / 0.0025)
        for k in range(n_js):
            t = T0 + k * 2_500_000 + int(rng.uniform(0, 0.3) * MS)
            if gap and gap[0] <= (t - T0) / 1e9 < gap[1]:
                continue
            events.append((t, "js"))
        events += [(T0 + MS + k * 5 * MS, "imu") for k in range(int(duration / 0.005))]
        events += [(T0 + k * 200 * MS, "cmd") for k in range(int(duration / 0.2))]
        events += [(T0 + 10 * MS + k * 50 * MS, "act") for k in range(int(duration / 0.05))]
        events += [(T0 + k * 500 * MS + 7, "log") for k in range(4)]
        events.sort()
        for i, (t, kind) in enumerate(events):
            ts = np.array([(t - T0) / 1e9])
            if kind == "js":
                q, qd = q_of(ts)[0], qd_of(ts)[0]
                msg = {"header": _header(t - MS), "name": BAG_NAMES, "position": _bag_order(q),
                       "velocity": _bag_order(qd), "effort": _bag_order(np.arange(12) * 0.5)}
                if js_hook:
                    msg = js_hook(i, msg)
                if drop_after is not None and (t - T0) > drop_after * 1e9:
                    t = t - 300 * MS  # a clock jump backwards
                w.write_message("/joint_states", js, msg, log_time=t, publish_time=t)
            elif kind == "imu":
                wq, xq, yq, zq = (float(v[0]) for v in quat_from_rpy(*rpy_of(ts)))
                a = ang_of(ts)[0]
                w.write_message(imu_topic, imu, {
                    "header": _header(t - MS, "imu_link"),
                    "orientation": {"x": xq, "y": yq, "z": zq, "w": wq},
                    "angular_velocity": {"x": a[0], "y": a[1], "z": a[2]},
                    "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 9.81},
                }, log_time=t, publish_time=t)
            elif kind == "cmd":
                k = (t - T0) // (200 * MS)
                w.write_message("/cmd_vel", twist, {"linear": {"x": CMD_VX[k], "y": 0.1},
                                                   "angular": {"z": -0.2}},
                                log_time=t, publish_time=t)
            elif kind == "act":
                k = (t - T0 - 10 * MS) // (50 * MS)
                target = Q0 + SPEC.action_scale * ACTIONS[k]
                w.write_message("/joint_group_position_controller/commands", arr, {
                    "layout": {"dim": [], "data_offset": 0},
                    "data": _bag_order(target)[:action_width],
                }, log_time=t, publish_time=t)
            else:
                w.write_message("/rosout_text", text, {"data": "hello"}, log_time=t,
                                publish_time=t)


MAPPING = {
    "robot": "go1",
    "joint_names": CANON,
    "features": {
        "joint_pos": {"topic": "/joint_states", "field": "position"},
        "joint_vel": {"topic": "/joint_states", "field": "velocity"},
        "joint_torque": {"topic": "/joint_states", "field": "effort"},
        "imu": {"topic": "/imu"},
        "command": {"topic": "/cmd_vel"},
        "action": {"topic": "/joint_group_position_controller/commands", "field": "data",
                   "transform": "joint_target",
                   "indices": [BAG_NAMES.index(n) for n in CANON]},
    },
    "episode": {"terrain": "flat", "expert": "onboard-policy"},
    "dataset": {"name": "go1-real"},
}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "go1_run.mcap"
    write_bag(path)
    return path


@pytest.fixture()
def mapping_file(tmp_path):
    path = tmp_path / "go1.yaml"
    path.write_text(yaml.safe_dump(MAPPING))
    return path


def test_rosbag_import_resamples_to_the_control_rate(bag, mapping_file, tmp_path):
    ds = from_mcap(bag, tmp_path / "real", mapping=mapping_file, fps=50.0)
    assert ds.num_episodes == 1 and ds.fps == 50.0
    assert ds.manifest.name == "go1-real" and list(ds.robots) == ["go1"]
    assert "joint_torque" in ds.features
    ep = ds.episode(0)
    row = ds.episode_rows()[0]
    lo = row["extra"]["start_time_ns"]
    assert lo == T0 + 10 * MS  # the last topic to start: the 20 Hz joint targets
    n = len(ep["joint_pos"])
    assert 97 <= n <= 100
    t = (lo - T0) / 1e9 + np.arange(n) / 50.0
    np.testing.assert_allclose(ep["joint_pos"], q_of(t), atol=2e-5)
    np.testing.assert_allclose(ep["joint_vel"], qd_of(t), atol=2e-4)
    np.testing.assert_allclose(ep["joint_torque"], np.tile(np.arange(12) * 0.5, (n, 1)))
    np.testing.assert_allclose(ep["projected_gravity"], gravity_of(t), atol=2e-5)
    np.testing.assert_allclose(ep["base_ang_vel"], ang_of(t), atol=2e-5)
    k_cmd = (np.arange(n) * 20 + 10) // 200
    np.testing.assert_array_equal(ep["command"][:, 0], np.float32(np.asarray(CMD_VX)[k_cmd]))
    np.testing.assert_array_equal(ep["command"][:, 1:], np.tile(np.float32([0.1, -0.2]), (n, 1)))
    k_act = (np.arange(n) * 20) // 50
    np.testing.assert_allclose(ep["action"], ACTIONS[k_act], atol=1e-5)
    assert row["robot_id"] == "go1" and row["expert"] == "onboard-policy"
    assert row["extra"]["source"] == "go1_run.mcap"
    assert row["command"] == pytest.approx([0.5, 0.1, -0.2], abs=1e-6)
    assert ds.manifest.provenance.parameters["mapping"]["features"]["action"]["transform"] \
        == "joint_target"
    assert locodata.validate(ds.uri, deep=True) == []


def test_header_time_and_folder_of_bags(bag, tmp_path):
    """time: header uses header.stamp where there is one (1 ms before the log time here)."""
    folder = tmp_path / "bags"
    folder.mkdir()
    (folder / "a.mcap").write_bytes(bag.read_bytes())
    (folder / "b.mcap").write_bytes(bag.read_bytes())
    mapping = {**MAPPING, "time": "header"}
    ds = from_mcap(folder, tmp_path / "real", mapping=mapping, fps=25.0)
    assert ds.num_episodes == 2 and ds.fps == 25.0
    rows = ds.episode_rows()
    assert [r["extra"]["source"] for r in rows] == ["a.mcap", "b.mcap"]
    assert rows[0]["length"] == rows[1]["length"]
    lo = rows[0]["extra"]["start_time_ns"]
    ep = ds.episode(0)
    t = (lo - T0) / 1e9 + np.arange(rows[0]["length"]) / 25.0
    np.testing.assert_allclose(ep["joint_pos"], q_of(t + 0.001), atol=2e-5)
    assert np.abs(ep["joint_pos"] - q_of(t)).max() > 1e-4


def test_json_channels_of_our_own_export_through_a_mapping(tmp_path):
    """A mapping also reads JSON channels; on an exact 50 Hz grid resampling is the identity."""
    src = make_synthetic_dataset(tmp_path / "src", robots=["go1"], terrains=["flat"],
                                 episodes_per_group=1, length=30)
    files = to_mcap(src, tmp_path / "mcap", profile="json")
    mapping = {
        "robot": "go1",
        "features": {
            "joint_pos": {"topic": "/joint_states", "field": "position"},
            "joint_vel": {"topic": "/joint_states", "field": "velocity"},
            "base_ang_vel": {"topic": "/imu", "field": "angular_velocity"},
            "projected_gravity": {"topic": "/imu", "field": "projected_gravity",
                                  "resample": "hold"},
            "command": {"topic": "/command", "field": ["vx", "vy", "wz"]},
            "action": {"topic": "/action", "field": "action"},
        },
    }
    ds = from_mcap(files[0], tmp_path / "back", mapping=mapping)
    a, b = src.episode(0), ds.episode(0)
    for name in ("joint_pos", "joint_vel", "base_ang_vel", "projected_gravity", "command",
                 "action"):
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


# ------------------------------------------------------------------------------ bad input
def _fails(tmp_path, src, mapping, *needles):
    out = tmp_path / "never"
    with pytest.raises(McapConversionError) as info:
        from_mcap(src, out, mapping=mapping)
    msg = str(info.value)
    assert "\n" not in msg
    for needle in needles:
        assert needle in msg, msg
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]
    return msg


def test_missing_topic(bag, tmp_path):
    mapping = json.loads(json.dumps(MAPPING))
    mapping["features"]["imu"]["topic"] = "/imu/data"
    _fails(tmp_path, bag, mapping, "'/imu/data'", "base_ang_vel", "not in the file",
           "/joint_states")


def test_missing_required_feature_in_mapping(bag, tmp_path):
    mapping = json.loads(json.dumps(MAPPING))
    del mapping["features"]["action"], mapping["features"]["command"]
    _fails(tmp_path, bag, mapping, "no mapping for command, action")


def test_non_monotonic_time(tmp_path):
    path = tmp_path / "jump.mcap"
    write_bag(path, duration=1.0, drop_after=0.5)
    _fails(tmp_path, path, MAPPING, "'/joint_states'", "time goes backwards")


def test_unknown_joint_names(bag, tmp_path):
    mapping = {**MAPPING, "joint_names": [n.replace("FL_", "LF_") for n in CANON]}
    _fails(tmp_path, bag, mapping, "LF_hip_joint", "not in the message's names")


def test_wrong_shapes(tmp_path):
    short = tmp_path / "short.mcap"
    write_bag(short, duration=0.5, action_width=11)
    _fails(tmp_path, short, MAPPING, "action", "11")

    def drop_one(i, msg):
        return {**msg, "position": msg["position"][:11]} if i > 20 else msg

    ragged = tmp_path / "ragged.mcap"
    write_bag(ragged, duration=0.5, js_hook=drop_one)
    _fails(tmp_path, ragged, MAPPING, "'/joint_states'", "11 values for 12 joint names")


def test_dropout_gap(tmp_path):
    path = tmp_path / "gap.mcap"
    write_bag(path, duration=2.0, gap=(0.8, 1.3))
    _fails(tmp_path, path, MAPPING, "'/joint_states'", "gap", "max_gap")


def test_truncated_bag(bag, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    _fails(tmp_path, cut, MAPPING, "cut.mcap", "unreadable MCAP")


def test_bad_mapping_files(bag, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: go1\nfeatures: {joint_pos: {topic: /joint_states}}\ntopics: 3\n")
    _fails(tmp_path, bag, bad, "bad.yaml", "unknown key(s) ['topics']")
    bad.write_text(yaml.safe_dump({**MAPPING, "robot": "robodog"}))
    _fails(tmp_path, bag, bad, "bad.yaml", "robodog")
    bad.write_text("features: [1, 2\n")
    _fails(tmp_path, bag, bad, "bad.yaml", "not valid YAML")
    mapping = json.loads(json.dumps(MAPPING))
    mapping["features"]["action"]["transform"] = "radians"
    _fails(tmp_path, bag, mapping, "features.action.transform 'radians' is unknown")


def test_foreign_bag_without_mapping_is_refused(bag, tmp_path):
    _fails(tmp_path, bag, None, "not a locodata MCAP export", "mapping")


def test_gravity_from_the_accelerometer(bag, tmp_path):
    mapping = json.loads(json.dumps(MAPPING))
    mapping["features"]["imu"]["gravity"] = "linear_acceleration"
    ds = from_mcap(bag, tmp_path / "acc", mapping=mapping)
    grav = ds.episode(0)["projected_gravity"]
    np.testing.assert_allclose(grav, np.tile([0.0, 0.0, -1.0], (len(grav), 1)), atol=1e-7)


def test_unsupported_message_encoding(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "ros1.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros1", library="test")
        sid = w.register_schema("sensor_msgs/JointState", "ros1msg", b"float64[] position")
        cid = w.register_channel("/joint_states", "ros1", sid)
        w.add_message(cid, log_time=1, data=b"\x00" * 8, publish_time=1)
        w.finish()
    _fails(tmp_path, path, MAPPING, "'/joint_states' uses message encoding 'ros1'",
           "supported: cdr, json")
