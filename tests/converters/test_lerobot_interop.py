"""Interop with the real lerobot 0.4.4: it loads our exports, and we import what it writes.

Needs ``lerobot==0.4.4`` (installed with ``--no-deps``) and ``torchvision`` (lerobot's dataset
module imports it). This test must run in CI; it is not skipped when lerobot is missing.
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
from pathlib import Path

# never touch a hub (tests/conftest.py sets the same; kept so this file also runs alone)
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("HF_HOME", tempfile.mkdtemp(prefix="locodata-test-hf-"))

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import locodata  # noqa: E402
from locodata.converters.lerobot import from_lerobot, task_text, to_lerobot  # noqa: E402
from locodata.dataset.synthetic import make_synthetic_dataset  # noqa: E402

WINDOW = 6


def lerobot_dataset_class():
    """Import ``LeRobotDataset``; on CPU torch with the CUDA torchvision wheel, register the two
    operator schemas torchvision's import-time fake registrations need (test-only workaround for
    "operator torchvision::nms does not exist")."""
    import torch

    spec = importlib.util.find_spec("torchvision")
    if spec is not None and spec.origin is not None:
        ext = next(Path(spec.origin).parent.glob("_C*.so"), None)
        try:
            if ext is None:
                raise OSError("no torchvision extension")
            torch.ops.load_library(str(ext))
        except (OSError, RuntimeError):
            for op in ("nms", "qnms"):
                try:
                    torch.library.define(
                        f"torchvision::{op}",
                        "(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
                    )
                except RuntimeError:  # already defined by an earlier call
                    pass
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("interop")
    ds = make_synthetic_dataset(
        root / "src",
        robots=["go1", "b2", "aliengo"],
        terrains=["flat", "stairs:0.17"],
        episodes_per_group=2,
        length=(15, 40),
        privileged=True,
        seed=5,
    )
    out = to_lerobot(ds, root / "lr", repo_id="locodata/interop", data_file_size_mb=0.03)
    assert len(list((out / "data").glob("*/*.parquet"))) > 1, "exercise several data files"
    return ds, out


def test_lerobot_loads_export_with_matching_boundaries(exported):
    ds, out = exported
    LeRobotDataset = lerobot_dataset_class()
    lr = LeRobotDataset("locodata/interop", root=out)
    assert len(lr) == ds.num_frames and lr.num_episodes == ds.num_episodes
    assert lr.fps == 50 and lr.meta.total_tasks == 2
    starts = np.concatenate([[0], np.cumsum(ds.lengths)])
    eps = lr.meta.episodes
    np.testing.assert_array_equal(np.asarray(eps["dataset_from_index"]), starts[:-1])
    np.testing.assert_array_equal(np.asarray(eps["dataset_to_index"]), starts[1:])
    assert list(eps["robot_id"]) == ds.robot_ids.tolist()
    rows = ds.episode_rows()
    loader = locodata.Loader(
        ds, layout="groq57", mode="episodes", batch_size=ds.num_episodes, shuffle=False
    )
    batch = loader.episodes_batch(np.arange(ds.num_episodes))
    obs, act = batch.obs[batch.mask], batch.action[batch.mask]
    state = np.stack([t.numpy() for t in lr.hf_dataset["observation.state"]])
    np.testing.assert_array_equal(state, obs)
    for i in (0, int(starts[1]) - 1, int(starts[1]), int(starts[-1]) - 1):
        item = lr[i]
        ep = int(np.searchsorted(starts, i, side="right") - 1)
        assert int(item["episode_index"]) == ep and int(item["index"]) == i
        assert int(item["frame_index"]) == i - starts[ep]
        assert item["task"] == task_text(rows[ep]["terrain"], rows[ep]["skill"])
        np.testing.assert_array_equal(item["action"].numpy(), act[i])
        np.testing.assert_array_equal(
            item["observation.joint_pos"].numpy(),
            ds.episode(int(ds.episode_indices[ep]))["joint_pos"][i - starts[ep]],
        )
        assert bool(item["next.done"]) == (i == starts[ep + 1] - 1)
    assert set(lr.meta.stats["observation.state"]) >= {"mean", "std", "min", "max", "q01", "q99"}
    sub = LeRobotDataset("locodata/interop", root=out, episodes=[1, 3])
    assert len(sub) == int(ds.lengths[1] + ds.lengths[3])
    np.testing.assert_array_equal(sub[0]["observation.state"].numpy(), obs[starts[1]])


def test_delta_timestamps_windows_match_locodata_loader(exported):
    ds, out = exported
    LeRobotDataset = lerobot_dataset_class()
    future = [k / ds.fps for k in range(WINDOW)]
    history = [-2 / ds.fps, -1 / ds.fps, 0.0]
    lr = LeRobotDataset(
        "locodata/interop",
        root=out,
        delta_timestamps={
            "action": future,
            "observation.state": future,
            "observation.base_ang_vel": history,
        },
    )
    starts = np.concatenate([[0], np.cumsum(ds.lengths)])
    loader = locodata.Loader(
        ds, layout="groq57", mode="windows", window=WINDOW, batch_size=16, shuffle=False
    )
    pos_of = {int(e): i for i, e in enumerate(ds.episode_indices)}
    checked = 0
    for batch in loader:
        for b in range(len(batch.mask)):
            ep = pos_of[int(batch.episode_index[b])]
            t0 = int(batch.frame_index[b, 0])
            item = lr[int(starts[ep]) + t0]
            valid = batch.mask[b]
            np.testing.assert_array_equal(~item["action_is_pad"].numpy(), valid)
            np.testing.assert_array_equal(~item["observation.state_is_pad"].numpy(), valid)
            np.testing.assert_array_equal(item["action"].numpy()[valid], batch.action[b][valid])
            np.testing.assert_array_equal(
                item["observation.state"].numpy()[valid], batch.obs[b][valid]
            )
            ang = ds.episode(int(ds.episode_indices[ep]), ["base_ang_vel"])["base_ang_vel"]
            pad = item["observation.base_ang_vel_is_pad"].numpy()
            np.testing.assert_array_equal(pad, [t0 - 2 < 0, t0 - 1 < 0, False])
            for k, lag in enumerate((2, 1, 0)):
                if not pad[k]:
                    np.testing.assert_array_equal(
                        item["observation.base_ang_vel"][k].numpy(), ang[t0 - lag]
                    )
            checked += 1
    assert checked == int(np.sum(-(-ds.lengths // WINDOW)))


def test_import_a_dataset_written_by_lerobot(tmp_path):
    LeRobotDataset = lerobot_dataset_class()
    features = {
        "observation.state": {"dtype": "float32", "shape": (24,), "names": None},
        "observation.imu": {"dtype": "float32", "shape": (6,), "names": None},
        "action": {"dtype": "float32", "shape": (12,), "names": None},
    }
    theirs = LeRobotDataset.create(
        "someone/dog",
        fps=50,
        root=tmp_path / "theirs",
        robot_type="go1",
        features=features,
        use_videos=False,
    )
    rng = np.random.default_rng(1)
    frames = []
    for ep, (length, task) in enumerate([(12, "walk"), (9, "climb the stairs"), (15, "walk")]):
        for _ in range(length):
            frame = {k: rng.normal(size=f["shape"]).astype(np.float32) for k, f in features.items()}
            frames.append((ep, frame))
            theirs.add_frame({**frame, "task": task})
        theirs.save_episode()
    theirs.finalize()
    mapping = tmp_path / "map.yaml"
    mapping.write_text(
        "robot: go1\n"
        "features:\n"
        "  joint_pos: observation.state[0:12]\n"
        "  joint_vel: observation.state[12:24]\n"
        "  projected_gravity: observation.imu[3:6]\n"
        "  base_ang_vel: 'observation.imu[0,1,2]'\n"
        "  command: [0.4, 0.0, 0.1]\n"
        "  action: action\n"
        "terrain: flat\n"
        "terrain_by_task:\n  climb the stairs: 'stairs:0.15'\n"
    )
    ds = from_lerobot(tmp_path / "theirs", tmp_path / "ours", mapping=mapping)
    assert ds.num_episodes == 3 and ds.lengths.tolist() == [12, 9, 15]
    rows = ds.episode_rows()
    assert [r["terrain"] for r in rows] == ["flat", "stairs:0.15", "flat"]
    assert [r["extra"]["task"] for r in rows] == ["walk", "climb the stairs", "walk"]
    assert all(r["robot_id"] == "go1" for r in rows)
    state = np.stack([f["observation.state"] for _, f in frames])
    imu = np.stack([f["observation.imu"] for _, f in frames])
    action = np.stack([f["action"] for _, f in frames])
    cols, _ = ds.columns(
        ["joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command", "action"]
    )
    np.testing.assert_array_equal(cols["joint_pos"], state[:, :12])
    np.testing.assert_array_equal(cols["joint_vel"], state[:, 12:])
    np.testing.assert_array_equal(cols["projected_gravity"], imu[:, 3:])
    np.testing.assert_array_equal(cols["base_ang_vel"], imu[:, :3])
    np.testing.assert_array_equal(cols["action"], action)
    np.testing.assert_allclose(cols["command"], np.tile([0.4, 0.0, 0.1], (len(action), 1)))
    assert locodata.validate(ds.uri) == []
