"""locodata -> LeRobot v3.0 -> locodata: files, keys, tasks, stats and a lossless round trip."""

from __future__ import annotations

import json
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

import locodata
from locodata.cli import main
from locodata.converters.lerobot import from_lerobot, task_text, to_lerobot
from locodata.dataset.synthetic import make_synthetic_dataset, synthetic_episode
from locodata.format.features import REQUIRED_FEATURES
from locodata.format.layouts import get_layout
from locodata.format.models import FeatureSpec
from locodata.format.terrain import TerrainSpec


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("src") / "pool"
    return make_synthetic_dataset(
        root,
        robots=["go1", "b2", "stoch3"],
        terrains=["flat", "stairs:0.17", "slope:25"],
        episodes_per_group=2,
        length=(30, 70),
        privileged=True,
        success_rate=0.6,
        seed=3,
    )


def assert_same_dataset(a: locodata.Dataset, b: locodata.Dataset) -> None:
    """Arrays, episode records and manifest metadata all equal."""
    assert a.num_episodes == b.num_episodes and a.num_frames == b.num_frames
    for ea, eb in zip(a.episode_indices, b.episode_indices, strict=True):
        xa, xb = a.episode(int(ea)), b.episode(int(eb))
        assert xa.keys() == xb.keys()
        for k in xa:
            if k != "episode_index":
                assert xa[k].dtype == xb[k].dtype, k
                np.testing.assert_array_equal(xa[k], xb[k], err_msg=k)
    ra, rb = a.episode_rows(), b.episode_rows()
    skip = {"episode_index", "shard", "row_offset"}
    assert [{k: v for k, v in r.items() if k not in skip} for r in ra] == [
        {k: v for k, v in r.items() if k not in skip} for r in rb
    ]
    ma, mb = a.manifest.model_dump(), b.manifest.model_dump()
    for key in (
        "name",
        "description",
        "license",
        "created",
        "fps",
        "features",
        "robots",
        "provenance",
        "roles",
        "setting",
        "extra",
        "format_version",
    ):
        assert ma[key] == mb[key], key


def test_round_trip_is_lossless(source, tmp_path):
    out = to_lerobot(source.uri, tmp_path / "lr", repo_id="test/pool")
    back = from_lerobot(out, tmp_path / "back")
    assert_same_dataset(source, back)
    assert back.manifest.counts == source.manifest.counts
    for name, entry in source.stats["global"].items():
        np.testing.assert_allclose(back.stats["global"][name]["mean"], entry["mean"], rtol=1e-9)
    assert locodata.validate(back.uri) == []


def test_info_features_tasks_and_episodes(source, tmp_path):
    out = to_lerobot(source, tmp_path / "lr")
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert (info["total_episodes"], info["total_frames"]) == (
        source.num_episodes,
        source.num_frames,
    )
    assert info["fps"] == 50 and info["chunks_size"] == 1000 and info["video_path"] is None
    feats = info["features"]
    assert list(feats)[:5] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    groq = get_layout("groq57")
    assert feats["observation.state"]["shape"] == [57]
    assert feats["observation.state"]["names"] == groq.names(source.features)
    assert feats["action"]["names"] == source.features["action"].names
    assert {
        "observation.joint_pos",
        "observation.command",
        "privileged.base_pos",
        "info.action_applied",
        "next.done",
    } <= set(feats)
    assert not any(
        k.startswith("observation.") and k[12:] in ("base_pos", "action_applied") for k in feats
    )

    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(source.num_frames))
    assert data.schema.field("observation.state").type.list_size == 57
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    rows = source.episode_rows()
    starts = np.concatenate([[0], np.cumsum(source.lengths)])
    for i, (ep, row) in enumerate(zip(eps, rows, strict=True)):
        assert ep["episode_index"] == i and ep["robot_id"] == row["robot_id"]
        assert (ep["dataset_from_index"], ep["dataset_to_index"]) == (starts[i], starts[i + 1])
        assert ep["tasks"] == [task_text(row["terrain"], row["skill"])]
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pandas()
    assert set(tasks.index) == {
        "walk on flat ground",
        "climb stairs 0.17 m",
        "walk on a 25 degree slope",
    }
    stats = json.loads((out / "meta/stats.json").read_text())
    st = stats["observation.state"]
    assert {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"} <= set(st)
    assert st["count"] == [source.num_frames] and len(st["mean"]) == 57
    cols, _ = source.columns(["joint_vel"])
    np.testing.assert_allclose(
        stats["observation.joint_vel"]["mean"], cols["joint_vel"].mean(0), rtol=1e-5, atol=1e-6
    )
    manifest = json.loads((out / "meta/locodata.json").read_text())["manifest"]
    assert manifest == source.manifest.model_dump(mode="json")


def test_several_data_files_and_selection(source, tmp_path):
    sel = source.select(robot=["b2", "stoch3"], success=True)
    out = to_lerobot(sel, tmp_path / "lr", data_file_size_mb=0.02)
    files = sorted((out / "data").glob("chunk-*/file-*.parquet"))
    assert len(files) > 1
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet")
    np.testing.assert_array_equal(eps["locodata_episode_index"].to_numpy(), sel.episode_indices)
    assert len(
        set(
            zip(
                eps["data/chunk_index"].to_pylist(), eps["data/file_index"].to_pylist(), strict=True
            )
        )
    ) == len(files)
    back = from_lerobot(out, tmp_path / "back")
    np.testing.assert_array_equal(back.episode_indices, np.arange(sel.num_episodes))
    assert_same_dataset(sel, back)


def test_custom_scalar_width1_float64_and_int_features(tmp_path):
    spec = locodata.robots.get("go1")
    custom = {
        "energy": FeatureSpec(dtype="float64", shape=[], kind="info", unit="J"),
        "phase": FeatureSpec(dtype="float32", shape=[1], kind="observation"),
        "contact_count": FeatureSpec(dtype="int32", shape=[4], kind="privileged"),
        "stance": FeatureSpec(dtype="bool", shape=[4], kind="info"),
    }
    rng = np.random.default_rng(0)
    with locodata.DatasetWriter(
        tmp_path / "src", robots=[spec], features=custom, name="custom", extra={"note": "kept"}
    ) as w:
        for i, terrain in enumerate(["flat", "stairs:0.13:tread=0.28", "rough-slope:40"]):
            arrays = synthetic_episode(spec, TerrainSpec.parse(terrain), 25 + i, rng)
            n = len(arrays["action"])
            arrays.update(
                energy=rng.normal(size=n),
                phase=rng.random((n, 1), np.float32),
                contact_count=rng.integers(0, 9, (n, 4), np.int32),
                stance=rng.random((n, 4)) > 0.5,
            )
            w.begin_episode(
                robot_id="go1",
                terrain=terrain,
                skill="probe" if i == 2 else None,
                command=arrays["command"][0],
                seed=i,
                perturbation={"push": i},
                extra={"k": [i]},
            )
            w.add_steps(**arrays)
            w.end_episode(success=i != 1, termination="fall" if i == 1 else "time_limit")
    src = locodata.open(tmp_path / "src")
    out = to_lerobot(src, tmp_path / "lr")
    info = json.loads((out / "meta/info.json").read_text())["features"]
    assert info["info.energy"] == {"dtype": "float64", "shape": [1], "names": None}
    assert info["observation.phase"]["shape"] == [1]
    tasks = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet")["tasks"].to_pylist()
    assert tasks == [
        ["walk on flat ground"],
        ["climb stairs 0.13 m (tread=0.28)"],
        ["probe: walk on a rough 40 degree slope"],
    ]
    assert_same_dataset(src, from_lerobot(out, tmp_path / "back"))


def test_task_text():
    assert task_text("stairs:0.17", "stair") == "climb stairs 0.17 m"
    assert task_text("slope:25", "slope") == "walk on a 25 degree slope"
    assert task_text("flat", "flat") == "walk on flat ground"


def test_cli_both_ways(source, tmp_path, capsys):
    lr, back = tmp_path / "lr", tmp_path / "back"
    assert main(["convert", source.uri, "--to", "lerobot", str(lr), "--repo-id", "me/x"]) == 0
    assert (
        f"({source.num_episodes} episodes, {source.num_frames} frames)" in capsys.readouterr().out
    )
    assert "me/x" in (lr / "README.md").read_text()
    assert main(["convert", str(lr), "--from", "lerobot", "--out", str(back), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == source.num_episodes and summary["frames"] == source.num_frames
    assert sorted(summary["robots"]) == ["b2", "go1", "stoch3"]
    assert main(["convert", source.uri, "--to", "lerobot", str(lr)]) == 1
    assert "not empty" in capsys.readouterr().err
    assert main(["convert", source.uri, "--to", "lerobot", str(lr), "--overwrite"]) == 0
    assert main(["convert", source.uri, "--to", "parquet", str(tmp_path / "x")]) == 1
    assert "choose one of lerobot, mcap, mcap-ros2" in capsys.readouterr().err
    assert main(["convert", source.uri]) == 1


def test_cli_dispatches_to_mcap_both_profiles(tmp_path, capsys):
    ds = make_synthetic_dataset(
        tmp_path / "src", robots=["go1"], terrains=["flat"], episodes_per_group=2, length=12
    )
    for to in ("mcap", "mcap-ros2"):
        out, back = tmp_path / to, tmp_path / f"{to}-back"
        assert main(["convert", ds.uri, "--to", to, str(out), "--json"]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert len(summary["files"]) == 2 and all(f.endswith(".mcap") for f in summary["files"])
        assert main(["convert", str(out), "--from", "mcap", "--out", str(back)]) == 0
        assert "(2 episodes, 24 frames, robots go1)" in capsys.readouterr().out


def test_cli_reports_a_missing_converter_module(source, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "locodata.converters.mcap", None)
    assert main(["convert", source.uri, "--to", "mcap", str(tmp_path / "m")]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        "error: this needs the optional module 'locodata.converters.mcap':"
        " pip install 'locodata[mcap]'"
    )
    assert not (tmp_path / "m").exists()


def test_required_features_all_exported(source, tmp_path):
    out = to_lerobot(source, tmp_path / "lr")
    keys = json.loads((out / "meta/locodata.json").read_text())["keys"]
    assert set(REQUIRED_FEATURES) <= set(keys) and keys["action"] == "action"
