"""Terrains: the analytic ground height matches the simulated geometry."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from locodata import robots
from locodata.errors import TerrainError
from locodata.sim.robot_model import build_model
from locodata.sim.terrains import START_X, check_feasible, make_terrain


@pytest.mark.parametrize("terrain", ["flat", "stairs:0.17", "slope:30", "rough-slope:25"])
def test_ground_height_matches_ray_cast(terrain):
    model, info = build_model("go1", terrain)
    data = mujoco.MjData(model)
    data.qpos[info.root_qpos + 2] = 50.0  # robot far above: rays hit only the terrain
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(0)
    xs, ys = rng.uniform(-1.5, 7.5, 150), rng.uniform(-1.7, 1.7, 150)
    geom = np.zeros(1, np.int32)
    for x, y in zip(xs, ys, strict=True):
        dist = mujoco.mj_ray(model, data, np.array([x, y, 10.0]), np.array([0, 0, -1.0]),
                             None, 1, -1, geom)
        assert 10.0 - dist == pytest.approx(float(info.terrain.ground_height(x, y)), abs=1e-4)


def test_stair_geometry():
    t = make_terrain("stairs:0.13")
    x = START_X + 0.3 * np.arange(8) + 0.15
    assert np.allclose(t.ground_height(x, 0.0), 0.13 * np.arange(1, 9))
    assert t.goal_x == pytest.approx(START_X + 7 * 0.3)
    assert t.top_height == pytest.approx(8 * 0.13)
    feet_x = np.full(4, t.goal_x + 0.1)
    assert t.reached_goal(feet_x, np.full(4, t.top_height + 0.02), 0.02)
    assert not t.reached_goal(feet_x - [0, 0, 0.2, 0.2], np.full(4, t.top_height + 0.02), 0.02)


def test_impossible_stairs_are_refused():
    check_feasible("stairs:0.29", robots.get("a1"))
    with pytest.raises(TerrainError, match="impossible for robot 'go1'"):
        check_feasible("stairs:0.45", robots.get("go1"))
