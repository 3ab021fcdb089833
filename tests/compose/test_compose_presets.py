"""Each of the paper's five settings gives exactly its robot × skill cells and roles."""

from __future__ import annotations

from collections import Counter

import pytest

import locodata
from locodata.cli.core import info_dict
from locodata.compose.settings import PRESETS, paper_label
from locodata.dataset.stats import compute_stats
from locodata.robots import list_robots

# Section "Experiment Settings" of the paper: (flat robots, stair robots).
PAPER_SETTINGS = {
    "1": ({"b2"}, {"aliengo", "stoch3"}),
    "2": ({"go1", "stoch3"}, {"b2"}),
    "3": ({"go1"}, {"aliengo", "stoch3"}),
    "4": ({"stoch3"}, {"go1"}),
    "5": ({"aliengo", "b2", "stoch3"}, {"aliengo", "b2", "stoch3"}),
}

# The "Mode" column of the paper's Table 2 (tab:stair_results), robot by robot.
PAPER_TABLE2_MODES = {
    "1": {"go1": "ZS", "stoch5": "ZS", "b1": "ZS", "b2": "FO", "aliengo": "SO", "stoch3": "SO"},
    "2": {"go1": "FO", "stoch5": "ZS", "b1": "ZS", "b2": "SO", "aliengo": "ZS", "stoch3": "FO"},
    "3": {"go1": "FO", "stoch5": "ZS", "b1": "ZS", "b2": "ZS", "aliengo": "SO", "stoch3": "SO"},
    "4": {"go1": "SO", "stoch5": "ZS", "b1": "ZS", "b2": "ZS", "aliengo": "ZS", "stoch3": "FO"},
    "5": {"go1": "ZS", "stoch5": "ZS", "b1": "ZS", "b2": "SO", "aliengo": "SO", "stoch3": "SO"},
}


def test_presets_are_the_papers_five():
    assert sorted(PRESETS) == ["1", "2", "3", "4", "5"]
    for key, (flat, stair) in PAPER_SETTINGS.items():
        assert set(PRESETS[key].flat) == flat
        assert set(PRESETS[key].stair) == stair
        assert PRESETS[key].stair_heights == [0.13, 0.17]


@pytest.mark.parametrize("setting", ["1", "2", "3", "4", "5"])
def test_preset_cells_roles_and_validity(pool, tmp_path, setting):
    out = tmp_path / f"setting{setting}"
    ds = locodata.compose(int(setting), pool.uri, out, seed=0)
    flat, stair = PAPER_SETTINGS[setting]
    cells = Counter(zip(ds.robot_ids.tolist(), ds.episodes["skill"].to_pylist(), strict=True))
    assert set(cells) == {(r, "flat") for r in flat} | {(r, "stair") for r in stair}
    assert len(set(cells.values())) == 1, f"cells not balanced: {cells}"
    assert set(cells.values()) == {3}  # the smallest cell of the pool (3 flat episodes)
    assert all(ds.episodes["success"].to_pylist())
    stair_terrains = {t for t, s in zip(ds.episodes["terrain"].to_pylist(),
                                        ds.episodes["skill"].to_pylist(), strict=True)
                      if s == "stair"}
    assert stair_terrains == {"stairs:0.13", "stairs:0.17"}

    m = ds.manifest
    assert m.setting == setting and m.is_view
    assert set(m.roles) == {r.id for r in list_robots()}
    for rid, mode in PAPER_TABLE2_MODES[setting].items():
        assert paper_label(m.roles[rid]) == mode, rid
    if setting == "5":
        assert {m.roles[r] for r in ("aliengo", "b2", "stoch3")} == {"FS"}
    assert list(ds.episode_indices) == list(range(ds.num_episodes))
    assert [p for p in locodata.validate(out, deep=True)] == []

    info = info_dict(str(out))
    assert info["roles"] == m.roles and info["view"] is True and info["setting"] == setting


def test_stats_are_recomputed_on_the_subset(pool, tmp_path):
    ds = locodata.compose(4, pool.uri, tmp_path / "s4", seed=0)
    assert ds.stats["frames"] == ds.num_frames < pool.num_frames
    assert set(ds.stats["per_robot"]) == {"go1", "stoch3"}
    fresh = compute_stats(ds)
    assert fresh["global"]["action"]["mean"] == ds.stats["global"]["action"]["mean"]
    assert ds.manifest.stats.frames == ds.num_frames
