"""A height scan survives LeRobot and MCAP (both profiles): values, grid and width."""

from __future__ import annotations

import json

import mcap  # noqa: F401 - the mcap extra (in dev) must be installed
import numpy as np
import pytest

import locodata
from locodata.converters.lerobot import from_lerobot, to_lerobot
from locodata.converters.mcap import from_mcap, to_mcap
from locodata.dataset.synthetic import make_synthetic_dataset
from locodata.format.models import ScanGrid

GRID = ScanGrid(x_min=-0.3, x_max=0.9, y_min=-0.2, y_max=0.2, spacing=0.1)  # 13 x 5


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("scan") / "pool",
                                  robots=["aliengo", "b2"], terrains=["flat", "stairs:0.13"],
                                  episodes_per_group=1, length=(20, 40), privileged=True,
                                  height_scan=GRID, seed=5)


def assert_same_scan(a: locodata.Dataset, b: locodata.Dataset) -> None:
    assert b.features["height_scan"] == a.features["height_scan"]
    assert b.features["height_scan"].grid == GRID
    for ea, eb in zip(a.episode_indices, b.episode_indices, strict=True):
        np.testing.assert_array_equal(b.episode(int(eb))["height_scan"],
                                      a.episode(int(ea))["height_scan"])
    assert locodata.validate(b.uri) == []


def test_lerobot_carries_the_scan_as_an_observation_feature(source, tmp_path):
    out = to_lerobot(source.uri, tmp_path / "lr", repo_id="test/scan")
    info = json.loads((out / "meta" / "info.json").read_text())
    feature = info["features"]["observation.height_scan"]
    assert feature["shape"] == [65] and feature["names"][0] == "x-0.30_y-0.20"
    assert_same_scan(source, from_lerobot(out, tmp_path / "back"))


@pytest.mark.parametrize("profile", ["json", "ros2"])
def test_mcap_carries_the_scan(source, tmp_path, profile):
    to_mcap(source, tmp_path / "m", profile=profile)
    assert_same_scan(source, from_mcap(tmp_path / "m", tmp_path / "back"))
