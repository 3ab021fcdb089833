"""Writer -> reader round trips over random episode lengths, robots, features and commit
patterns (hypothesis), plus the reader's selection and column APIs."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from core_helpers import episode_arrays
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import locodata
from locodata.format.features import OPTIONAL_FEATURES, feature_table
from locodata.format.terrain import TerrainSpec

ROBOT_CHOICES = ("go1", "b2", "a1", "x30", "rand-7-0", "rand-7-3")
TERRAINS = ("flat", "stairs:0.17", "stairs:0.13:tread=0.28", "slope:25", "rough-slope:40")
TERMINATIONS = ("time_limit", "fall", "success")

episode_st = st.fixed_dictionaries({
    "robot": st.sampled_from(ROBOT_CHOICES),
    "length": st.integers(1, 60),
    "terrain": st.sampled_from(TERRAINS),
    "success": st.booleans(),
    "termination": st.sampled_from(TERMINATIONS),
    "pieces": st.integers(1, 4),
    "single_steps": st.booleans(),
    "command": st.tuples(*[st.floats(-2, 2, allow_nan=False, width=32)] * 3),
})
dataset_st = st.fixed_dictionaries({
    "episodes": st.lists(episode_st, min_size=1, max_size=6),
    "optional": st.lists(st.sampled_from(sorted(OPTIONAL_FEATURES)), max_size=3, unique=True),
    "commit_every": st.integers(1, 3),
    "shard_size_mb": st.sampled_from([0.002, 100.0]),
    "fps": st.sampled_from([50.0, 30.0]),
    "split_session": st.booleans(),
})


def write(root: Path, spec: dict) -> list[dict]:
    """Write the dataset ``spec`` describes; returns what each episode should read back as."""
    robots = sorted({e["robot"] for e in spec["episodes"]})
    features = feature_table(spec["optional"])
    expected = []
    n = len(spec["episodes"])
    cut = n // 2 if spec["split_session"] else n
    sessions = [spec["episodes"][:cut], spec["episodes"][cut:]]
    for k, episodes in enumerate(sessions):
        if not episodes:
            continue
        mode = "append" if k and (root / "locodata.json").exists() else "create"
        with locodata.DatasetWriter(root, fps=spec["fps"], robots=robots,
                                    features=spec["optional"], mode=mode,
                                    commit_every=spec["commit_every"],
                                    shard_size_mb=spec["shard_size_mb"]) as w:
            for e in episodes:
                seed = len(expected)
                arrays = episode_arrays(seed, e["length"], features)
                w.begin_episode(robot_id=locodata.robots.get(e["robot"]).id,
                                terrain=e["terrain"], command=e["command"], seed=seed,
                                expert="hyp", perturbation={"sigma": 0.2, "seed": seed},
                                extra={"note": f"ep{seed}"})
                bounds = np.linspace(0, e["length"], e["pieces"] + 1).astype(int)
                for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
                    if e["single_steps"]:
                        for t in range(lo, hi):
                            w.add_step(**{name: a[t] for name, a in arrays.items()})
                    elif hi > lo:
                        w.add_steps(**{name: a[lo:hi] for name, a in arrays.items()})
                w.end_episode(success=e["success"], termination=e["termination"])
                expected.append({**e, "arrays": arrays, "seed": seed})
    return expected


def check(root: Path, spec: dict, expected: list[dict]) -> None:
    assert locodata.validate(root) == []
    ds = locodata.open(root)
    assert ds.num_episodes == len(expected) and ds.fps == spec["fps"]
    assert ds.episode_indices.tolist() == list(range(len(expected)))
    assert ds.num_frames == sum(e["length"] for e in expected) == ds.manifest.counts.frames
    assert set(ds.features) == set(feature_table(spec["optional"]))
    rows = ds.episode_rows()
    for i, (row, e) in enumerate(zip(rows, expected, strict=True)):
        terminal = e["termination"] in ("fall", "success")
        assert row["robot_id"] == e["robot"] and row["length"] == e["length"]
        assert row["terrain"] == str(TerrainSpec.parse(e["terrain"]))
        assert row["terrain_params"]["kind"] == TerrainSpec.parse(e["terrain"]).kind
        assert row["skill"] == TerrainSpec.parse(e["terrain"]).skill
        assert row["success"] == e["success"] and row["termination"] == e["termination"]
        assert row["seed"] == e["seed"] and row["expert"] == "hyp"
        assert row["perturbation"] == {"sigma": 0.2, "seed": e["seed"]}
        assert row["extra"] == {"note": f"ep{e['seed']}"}
        np.testing.assert_array_equal(row["command"], np.float32(e["command"]))
        got = ds.episode(i)
        for name, values in e["arrays"].items():
            np.testing.assert_array_equal(got[name], values, err_msg=name)
            assert got[name].dtype == np.dtype(ds.features[name].dtype)
        L = e["length"]
        assert got["episode_index"].tolist() == [i] * L
        assert got["frame_index"].tolist() == list(range(L))
        np.testing.assert_allclose(got["timestamp"], np.arange(L) / spec["fps"])
        assert got["terminated"].tolist() == [False] * (L - 1) + [terminal]
        assert got["truncated"].tolist() == [False] * (L - 1) + [not terminal]
    cols, starts = ds.columns(["joint_pos", "frame_index"])
    np.testing.assert_array_equal(cols["joint_pos"],
                                  np.concatenate([e["arrays"]["joint_pos"] for e in expected]))
    assert starts.tolist() == np.concatenate([[0], np.cumsum([e["length"] for e in expected])
                                              ]).tolist()
    for robot in {e["robot"] for e in expected}:
        sub = ds.select(robot=robot)
        mine = [e for e in expected if e["robot"] == robot]
        cols, _ = sub.columns(["action"])
        np.testing.assert_array_equal(cols["action"],
                                      np.concatenate([e["arrays"]["action"] for e in mine]))
    seen = sorted(rec["episode_index"] for rec, _ in ds.iter_episodes(["action"]))
    assert seen == list(range(len(expected)))
    assert ds.stats["frames"] == ds.num_frames
    card = (root / "README.md").read_text()
    assert f"episodes: {len(expected)}" in card


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=dataset_st)
def test_round_trip(spec):
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        expected = write(root, spec)
        check(root, spec, expected)


def test_user_robot_and_custom_feature_round_trip(tmp_path):
    spec = locodata.robots.quadruped_spec("mybot", "My Bot", mass=9.0, base_length=0.35,
                                          base_width=0.18, standing_height=0.35,
                                          thigh_length=0.18, calf_length=0.19)
    pressure = locodata.format.models.FeatureSpec(dtype="float64", shape=[4], unit="Pa",
                                           kind="privileged")
    root = tmp_path / "ds"
    with locodata.DatasetWriter(root, robots=[spec], features={"foot_pressure": pressure}) as w:
        arrays = episode_arrays(0, 9, w.features)
        w.begin_episode(robot_id="mybot", terrain="flat", seed=0)
        w.add_steps(**arrays)
        w.end_episode(success=True)
    ds = locodata.open(root)
    assert ds.robots["mybot"] == spec
    got = ds.episode(0)
    assert got["foot_pressure"].dtype == np.float64
    np.testing.assert_array_equal(got["foot_pressure"], arrays["foot_pressure"])
    assert ds.features["foot_pressure"].unit == "Pa"
    assert locodata.validate(root) == []


def test_select_and_split(pool):
    ds = locodata.open(pool)
    go1 = ds.select(robot="go1")
    assert set(go1.robot_ids) == {"go1"} and go1.num_episodes == 4
    stairs = ds.select(skill="stair", robot=["go1", "b2"])
    assert set(stairs.episodes["terrain"].to_pylist()) == {"stairs:0.13"}
    assert stairs.num_episodes == 4
    assert ds.select(terrain="stairs:0.130").num_episodes == 8  # canonicalised
    assert ds.select(terrain_kind="flat").num_episodes == 8
    assert ds.select(success=False).num_episodes == 0
    assert ds.select(episodes=[0, 5, 99]).episode_indices.tolist() == [0, 5]
    a, b = ds.split(0.25, seed=1)
    assert a.num_episodes == 4 and b.num_episodes == 12
    assert not set(a.episode_indices) & set(b.episode_indices)
    with pytest.raises(locodata.SelectionError, match="episode 5 is not in this selection"):
        go1.episode(5)
    with pytest.raises(locodata.SelectionError, match="no feature 'jointpos'"):
        ds.columns(["jointpos"])


def test_episode_table_json_columns(pool):
    rows = locodata.open(pool).episode_rows()
    assert all(isinstance(r["terrain_params"], dict) for r in rows)
    assert json.loads(locodata.open(pool).episodes["terrain_params"][0].as_py())["kind"]
