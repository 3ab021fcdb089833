"""stats.json: exact moments, global and per robot, derived entries, global-only normalisation."""

from __future__ import annotations

import numpy as np
import pytest

import locodata
from locodata.dataset import stats as stats_module
from locodata.errors import SelectionError
from locodata.format.layouts import Layout, Term


def frames_of(ds, feature, robot=None):
    sel = ds.select(robot=robot) if robot else ds
    return sel.columns([feature])[0][feature].astype(np.float64)


def test_moments_exact_global_and_per_robot(pool):
    ds = locodata.open(pool)
    st = ds.stats
    assert st["frames"] == ds.num_frames and st["episodes"] == ds.num_episodes
    assert set(st["per_robot"]) == set(ds.robot_ids)
    for feature in ds.features:
        x = frames_of(ds, feature)
        g = st["global"][feature]
        assert g["count"] == len(x)
        np.testing.assert_allclose(g["mean"], x.mean(0), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(g["std"], x.std(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(g["min"], x.min(0))
        np.testing.assert_allclose(g["max"], x.max(0))
        np.testing.assert_allclose(g["q01"], np.quantile(x, 0.01, axis=0), rtol=1e-4, atol=1e-5)
        for robot in st["per_robot"]:
            r = frames_of(ds, feature, robot)
            np.testing.assert_allclose(st["per_robot"][robot][feature]["mean"], r.mean(0),
                                       rtol=1e-6, atol=1e-7)


def test_derived_entries(pool):
    ds = locodata.open(pool)
    rel = np.concatenate([ds.episode(int(i))["joint_pos"] - np.asarray(
        ds.robots[r].default_joint_pos, np.float32) for i, r in zip(
            ds.episode_indices, ds.robot_ids, strict=True)])
    np.testing.assert_allclose(ds.stats["derived"]["joint_pos_rel"]["mean"], rel.mean(0),
                               rtol=1e-5, atol=1e-6)
    enc = np.concatenate([np.tile(ds.robots[r].encoding(), (int(L), 1))
                          for r, L in zip(ds.robot_ids, ds.lengths, strict=True)])
    np.testing.assert_allclose(ds.stats["derived"]["robot_encoding"]["mean"], enc.mean(0))


def test_quantile_sample_is_bounded(monkeypatch):
    monkeypatch.setattr(stats_module, "QUANTILE_SAMPLE", 100)
    acc = stats_module._Acc(2, expected=1050)
    rng = np.random.default_rng(0)
    for _ in range(7):
        acc.add(rng.normal(size=(150, 2)))
    assert sum(len(s) for s in acc.sample) <= 100
    result = acc.result()
    assert result["count"] == 1050 and -3 < result["q01"][0] < -1.5


def test_layout_normalization_is_global_only(pool):
    st = locodata.open(pool).stats
    norm = stats_module.layout_normalization("groq57_robot", st)
    assert list(norm) == ["joint_pos", "joint_vel", "action@-1", "action@-2",
                          "projected_gravity", "base_ang_vel", "command", "robot_encoding"]
    np.testing.assert_allclose(norm["action@-2"][0], st["global"]["action"]["mean"], rtol=1e-6)
    rel = stats_module.layout_normalization("groq57_rel", st)["joint_pos_rel"]
    np.testing.assert_allclose(rel[0], st["derived"]["joint_pos_rel"]["mean"], rtol=1e-6)
    st_zero = {"global": {"command": {"mean": [0, 0, 0], "std": [0.0, 1.0, 0.0]}}}
    layout = Layout("c", (Term("command"),))
    _, std = stats_module.layout_normalization(layout, st_zero)["command"]
    np.testing.assert_allclose(std, [1e-6, 1.0, 1e-6])  # floored, never a division by zero
    with pytest.raises(SelectionError, match="no entry for layout term 'base_lin_vel'"):
        stats_module.layout_normalization(Layout("v", (Term("base_lin_vel"),)), st)


def test_single_robot_per_robot_entry_equals_global(tmp_path):
    from core_helpers import episode_arrays

    root = tmp_path / "one"
    with locodata.DatasetWriter(root, robots=["go1"]) as w:
        for i in range(3):
            w.begin_episode(robot_id="go1", terrain="flat", seed=i)
            w.add_steps(**episode_arrays(i, 30 + i))
            w.end_episode(success=True)
    ds = locodata.open(root)
    st = ds.stats
    assert list(st["per_robot"]) == ["go1"]
    assert st["per_robot"]["go1"] == st["global"]
    x = frames_of(ds, "joint_vel")
    np.testing.assert_allclose(st["per_robot"]["go1"]["joint_vel"]["std"], x.std(0),
                               rtol=1e-5, atol=1e-6)
