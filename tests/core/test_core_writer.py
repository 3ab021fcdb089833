"""DatasetWriter refuses bad data at the door, with messages naming feature, step and problem."""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import TAG, episode_arrays, errors

import locodata
from locodata.errors import RobotError, TerrainError, WriterError


@pytest.fixture()
def writer(tmp_path):
    w = locodata.DatasetWriter(tmp_path / "ds", robots=["go1", "b2"])
    yield w
    w.close()


def begin(w, **kw):
    w.begin_episode(**{"robot_id": "go1", "terrain": "flat", "seed": 0, **kw})


def frames(length=5, **override):
    out = episode_arrays(0, length)
    out.update(override)
    return out


def test_wrong_dtype_names_feature_and_step(writer):
    begin(writer)
    writer.add_steps(**frames(3))
    bad = frames(2, joint_vel=np.array([["a"] * 12] * 2))
    with pytest.raises(WriterError, match=r"'joint_vel' at step 3: dtype <U1 is not numeric"):
        writer.add_steps(**bad)


def test_wrong_shape(writer):
    begin(writer)
    with pytest.raises(WriterError,
                       match=r"feature 'joint_pos' at step 0: shape \(11,\), expected \(12,\)"):
        writer.add_steps(**frames(4, joint_pos=np.zeros((4, 11), np.float32)))
    with pytest.raises(WriterError, match=r"feature 'command' at step 0: shape \(3, 1\)"):
        writer.add_steps(**frames(4, command=np.zeros((4, 3, 1), np.float32)))


def test_ragged_lengths(writer):
    begin(writer)
    with pytest.raises(WriterError, match=r"feature 'action' has 3 steps, others have 4"):
        writer.add_steps(**frames(4, action=np.zeros((3, 12), np.float32)))


@pytest.mark.parametrize("value, problem", [(np.nan, "is not finite"), (np.inf, "is not finite"),
                                            (-np.inf, "is not finite"),
                                            (1e39, "overflows float32")])
def test_non_finite_names_step_and_element(writer, value, problem):
    begin(writer)
    writer.add_steps(**frames(6))
    arr = np.zeros((4, 12), np.float64)
    arr[2, 5] = value
    with pytest.raises(WriterError,
                       match=rf"feature 'joint_vel' at step 8 element 5: value .* {problem}"):
        writer.add_steps(**frames(4, joint_vel=arr))


def test_single_step_nan(writer):
    begin(writer)
    step = {k: v[0] for k, v in frames(1).items()}
    writer.add_step(**step)
    step["projected_gravity"] = np.array([0.0, np.nan, -1.0])
    with pytest.raises(WriterError, match=r"'projected_gravity' at step 1 element 1"):
        writer.add_step(**step)


def test_missing_and_unknown_features(writer):
    begin(writer)
    f = frames(3)
    del f["command"]
    with pytest.raises(WriterError,
                       match=r"add_steps at step 0: missing feature\(s\) \['command'\]"):
        writer.add_steps(**f)
    with pytest.raises(WriterError, match=r"unknown feature\(s\) \['jont_pos'\]"):
        writer.add_steps(**frames(3), jont_pos=np.zeros((3, 12)))


def test_not_an_array(writer):
    begin(writer)
    with pytest.raises(WriterError, match="feature 'joint_pos' at step 0: not an array"):
        writer.add_steps(**frames(2, joint_pos=[[0.0] * 12, [0.0] * 3]))


def test_integer_feature_refuses_fractions(tmp_path):
    count = locodata.format.models.FeatureSpec(dtype="int64", shape=[], kind="info")
    with locodata.DatasetWriter(tmp_path / "ds", robots=["go1"], features={"count": count}) as w:
        begin(w)
        base = frames(3)
        with pytest.raises(WriterError, match=r"'count' at step 1: value 1.5 is not representable"):
            w.add_steps(**base, count=np.array([1.0, 1.5, 2.0]))
        w.add_steps(**base, count=np.array([1.0, 2.0, 3.0]))  # integral floats are fine
        w.end_episode(success=True)
    assert locodata.open(tmp_path / "ds").episode(0)["count"].tolist() == [1, 2, 3]


def test_order_of_calls(tmp_path):
    w = locodata.DatasetWriter(tmp_path / "ds", robots=["go1"])
    with pytest.raises(WriterError, match="add_steps: no episode in progress"):
        w.add_steps(**frames(2))
    with pytest.raises(WriterError, match="end_episode: no episode in progress"):
        w.end_episode(success=True)
    begin(w)
    with pytest.raises(WriterError, match="the previous episode was not ended"):
        begin(w)
    with pytest.raises(WriterError, match="the episode has no steps"):
        w.end_episode(success=True)
    begin(w)
    w.add_steps(**frames(2))
    w.end_episode(success=True)
    w.close()
    with pytest.raises(WriterError, match="the writer is closed"):
        begin(w)


def test_undeclared_robot_bad_terrain_and_command(writer):
    with pytest.raises(WriterError, match="robot 'a1' is not declared"):
        begin(writer, robot_id="a1")
    with pytest.raises(TerrainError, match="bad terrain 'stairs:x'"):
        begin(writer, terrain="stairs:x")
    with pytest.raises(WriterError, match="command must be 3 finite numbers"):
        begin(writer, command=(0.5, 0.0, float("nan")))
    writer.add_robot("a1")
    begin(writer, robot_id="a1")
    writer.abort_episode()


def test_bad_data_does_not_poison_the_episode(writer, tmp_path):
    begin(writer)
    writer.add_steps(**frames(3))
    with pytest.raises(WriterError):
        writer.add_steps(**frames(2, action=np.full((2, 12), np.nan)))
    writer.add_steps(**frames(2))
    writer.end_episode(success=True)
    writer.close()
    assert locodata.open(tmp_path / "ds").lengths.tolist() == [5]


def test_modes_and_append_checks(tmp_path):
    root = tmp_path / "ds"
    with locodata.DatasetWriter(root, robots=["go1"], fps=25) as w:
        begin(w)
        w.add_steps(**frames(3))
        w.end_episode(success=True)
    with pytest.raises(WriterError, match="a dataset exists already"):
        locodata.DatasetWriter(root, robots=["go1"])
    with pytest.raises(WriterError, match="fps 50 differs from the dataset's 25"):
        locodata.DatasetWriter(root, mode="append", fps=50)
    with pytest.raises(WriterError, match="features .* differ"):
        locodata.DatasetWriter(root, mode="append", features=["base_lin_vel"])
    changed = locodata.robots.get("go1").model_copy(update={"mass": 14.0})
    with pytest.raises(RobotError, match="robot 'go1' differs from the stored spec"):
        locodata.DatasetWriter(root, mode="append", robots=[changed])
    with locodata.DatasetWriter(root, mode="append") as w:  # fps, features, robots adopted
        assert w.fps == 25
        begin(w)
        w.add_steps(**frames(4))
        w.end_episode(success=False, termination="fall")
    ds = locodata.open(root)
    assert ds.lengths.tolist() == [3, 4] and ds.fps == 25
    assert ds.episode(1)["terminated"].tolist() == [False] * 3 + [True]
    assert ds.episode(0)["truncated"].tolist() == [False, False, True]
    with locodata.DatasetWriter(root, mode="overwrite", robots=["b2"]):
        pass
    assert locodata.open(root).num_episodes == 0


def test_refuses_to_overwrite_a_foreign_folder(tmp_path):
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "thesis.tex").write_text("precious")
    with pytest.raises(WriterError, match="not a locodata dataset; refusing to overwrite"):
        locodata.DatasetWriter(tmp_path / "home", robots=["go1"], mode="overwrite")
    assert (tmp_path / "home" / "thesis.tex").exists()


def test_reserved_feature_names(tmp_path):
    with pytest.raises(WriterError, match="'timestamp' cannot be a feature name"):
        locodata.DatasetWriter(tmp_path / "ds", robots=["go1"],
                               features={"timestamp": TAG})
    with pytest.raises(WriterError, match="unknown optional feature 'foot_pose'"):
        locodata.DatasetWriter(tmp_path / "ds2", robots=["go1"], features=["foot_pose"])


def test_exception_inside_with_keeps_finished_episodes(tmp_path):
    root = tmp_path / "ds"
    with pytest.raises(RuntimeError), locodata.DatasetWriter(root, robots=["go1"],
                                                             commit_every=100) as w:
        begin(w)
        w.add_steps(**frames(3))
        w.end_episode(success=True)
        begin(w)
        w.add_steps(**frames(2))
        raise RuntimeError("simulator crashed")
    ds = locodata.open(root)
    assert ds.lengths.tolist() == [3]
    assert not errors(locodata.validate(root))


def test_files_are_world_readable(tmp_path):
    root = tmp_path / "ds"
    with locodata.DatasetWriter(root, robots=["go1"]) as w:
        begin(w)
        w.add_steps(**frames(3))
        w.end_episode(success=True)
    for path in [root / "locodata.json", root / "episodes.parquet", *root.glob("data/*")]:
        assert path.stat().st_mode & 0o044 == 0o044, path


def test_many_commits_stay_compact(tmp_path, monkeypatch):
    from locodata.dataset import writer as writer_module

    monkeypatch.setattr(writer_module, "COMPACT_AFTER_SMALL_SHARDS", 4)
    root = tmp_path / "ds"
    with locodata.DatasetWriter(root, robots=["go1"], commit_every=1) as w:
        for i in range(11):
            begin(w, seed=i)
            w.add_steps(**episode_arrays(i, 3 + i))
            w.end_episode(success=True)
            assert len(locodata.open(root).manifest.shards) <= 4
    ds = locodata.open(root)
    assert len(ds.manifest.shards) == 1 and ds.num_episodes == 11
    for i in range(11):
        np.testing.assert_array_equal(ds.episode(i)["joint_pos"],
                                      episode_arrays(i, 3 + i)["joint_pos"])
    assert locodata.validate(root) == []


def test_float_columns_are_written_without_dictionary_pages(tmp_path):
    import pyarrow.parquet as pq

    root = tmp_path / "ds"
    with locodata.DatasetWriter(root, robots=["go1"]) as w:
        for i in range(2):
            begin(w, seed=i)
            w.add_steps(**episode_arrays(i, 40))
            w.end_episode(success=True)
    shard = pq.ParquetFile(next((root / "data").glob("shard-*.parquet")))
    row_group = shard.metadata.row_group(0)
    encodings = {row_group.column(c).path_in_schema: row_group.column(c).encodings
                 for c in range(row_group.num_columns)}
    floats = [p for p in encodings if p.startswith(("joint_pos", "action"))]
    assert floats and all("RLE_DICTIONARY" not in encodings[p]
                          and "PLAIN_DICTIONARY" not in encodings[p] for p in floats)
    assert any("DICTIONARY" in e for e in encodings["episode_index"])
    episodes = pq.ParquetFile(root / "episodes.parquet").metadata.row_group(0)
    robot_column = next(episodes.column(c) for c in range(episodes.num_columns)
                        if episodes.column(c).path_in_schema == "robot_id")
    assert any("DICTIONARY" in e for e in robot_column.encodings)
