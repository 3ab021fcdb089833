"""Hugging Face datasets: load_dataset reads locodata shards directly; to_hf_dataset."""

from __future__ import annotations

import os
import tempfile

# never touch a hub (tests/conftest.py sets the same; kept so this file also runs alone)
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("HF_HOME", tempfile.mkdtemp(prefix="locodata-test-hf-"))

import datasets  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import locodata  # noqa: E402
from locodata.converters.hf import hf_features, shard_files, to_hf_dataset  # noqa: E402
from locodata.dataset.synthetic import make_synthetic_dataset  # noqa: E402
from locodata.errors import SelectionError  # noqa: E402
from locodata.format.features import FRAME_COLUMNS  # noqa: E402


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    return make_synthetic_dataset(
        tmp_path_factory.mktemp("hf") / "pool",
        robots=["go1", "b2"],
        terrains=["flat", "stairs:0.13"],
        episodes_per_group=3,
        length=(20, 50),
        privileged=True,
        shard_size_mb=0.02,
        seed=2,
    )


def as_numpy(hf: datasets.Dataset, name: str) -> np.ndarray:
    return np.asarray(hf.with_format("numpy")[name])


def test_load_dataset_reads_shards_with_correct_features(pool):
    files = shard_files(pool)
    assert len(files) == len(pool.manifest.shards) > 1
    raw = datasets.load_dataset("parquet", data_files=files, split="train")
    assert raw.features == hf_features(pool.manifest)
    assert raw.features["joint_pos"] == datasets.List(datasets.Value("float32"), length=12)
    assert raw.features["timestamp"] == datasets.Value("float64")
    assert len(raw) == pool.num_frames
    cols, _ = pool.columns(["joint_pos", "base_quat", "episode_index"])
    order = np.lexsort((as_numpy(raw, "frame_index"), as_numpy(raw, "episode_index")))
    np.testing.assert_array_equal(as_numpy(raw, "joint_pos")[order], cols["joint_pos"])
    np.testing.assert_array_equal(as_numpy(raw, "base_quat")[order], cols["base_quat"])


def test_to_hf_dataset_frames_robot_and_layout(pool):
    hf = to_hf_dataset(pool.uri, layout="groq57")
    assert len(hf) == pool.num_frames
    assert list(hf.features)[: len(FRAME_COLUMNS)] == list(FRAME_COLUMNS)
    assert hf.features["robot_id"] == datasets.Value("string")
    assert hf.features["observation"] == datasets.List(datasets.Value("float32"), length=57)
    names = list(pool.features)
    cols, starts = pool.columns(names)
    for n in names:
        np.testing.assert_array_equal(as_numpy(hf, n), cols[n], err_msg=n)
    np.testing.assert_array_equal(
        np.asarray(hf["robot_id"]), np.repeat(pool.robot_ids, pool.lengths)
    )
    loader = locodata.Loader(pool, layout="groq57", batch_size=pool.num_episodes, shuffle=False)
    batch = loader.episodes_batch(np.arange(pool.num_episodes))
    np.testing.assert_array_equal(as_numpy(hf, "observation"), batch.obs[batch.mask])


def test_to_hf_dataset_of_a_selection(pool):
    sel = pool.select(robot="b2", terrain="stairs:0.13")
    sel = sel.select(episodes=sel.episode_indices[[0, 2]])
    hf = to_hf_dataset(sel, robot_column=False)
    assert "robot_id" not in hf.features and len(hf) == sel.num_frames
    cols, _ = sel.columns(["action", "episode_index", "frame_index"])
    for n in cols:
        np.testing.assert_array_equal(as_numpy(hf, n), cols[n], err_msg=n)
    with pytest.raises(SelectionError, match="no episodes"):
        to_hf_dataset(pool.select(robot="aliengo"))
