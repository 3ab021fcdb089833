"""The trot's stairs mode: level footholds, stair-aware swing and body, and the climb itself."""

from __future__ import annotations

import numpy as np
import pytest

import locodata
from locodata import robots
from locodata.sim import LocoEnv, make_expert
from locodata.sim.collect import collect
from locodata.sim.experts.footing_kernel import (
    is_level,
    level_band,
    nearest_level_x,
    window_ground,
)
from locodata.sim.experts.trot import TrotExpert
from locodata.sim.experts.trot_stairs import STAIRS_COMMAND_RANGE, StairGait, trot_climbs
from locodata.sim.terrains import make_terrain


def climb(robot_id, height, seed, **options):
    env = LocoEnv(robot_id, f"stairs:{height}", command=(0.3, 0, 0), episode_seconds=20)
    expert = make_expert("trot", env.robot, env.terrain, **options)
    obs, info = env.reset(seed=seed)
    expert.reset(env.robot, env.terrain, seed=seed)
    x0 = float(info["privileged"]["base_pos"][0])
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info["privileged"]))
        steps += 1
        if terminated or truncated:
            break
    speed = (float(info["privileged"]["base_pos"][0]) - x0) / (steps * env.dt)
    return env, speed


def test_level_footholds_keep_off_nosings_and_risers():
    code, p, hf = make_terrain("stairs:0.17").kernel_args()  # risers at x = 1.0, 1.3, ...
    back, front = 0.06, 0.08
    for x in np.linspace(0.8, 3.2, 49):
        xs = nearest_level_x(code, p, hf, x, 0.0, back, front)
        assert is_level(code, p, hf, xs, 0.0, back, front)
        assert abs(xs - x) <= 0.2
        # the level stretch ends `back` after a nosing and `front` before a riser
        offset = (xs - 1.0) % 0.3 if xs >= 1.0 else None
        if offset is not None and xs < 3.1:
            assert back - 0.011 <= offset <= 0.3 - front + 0.011
    lo, hi = level_band(code, p, hf, 1.15, 0.0, back, front)
    assert lo == pytest.approx(1.0 + back, abs=0.011)
    assert hi == pytest.approx(1.3 - front, abs=0.011)
    # averaging one tread's width over a staircase follows its slope line (0.17 m per tread)
    for x in np.linspace(1.2, 2.5, 14):
        rise = window_ground(code, p, hf, x + 0.3, 0.0, 0.15) - window_ground(code, p, hf, x,
                                                                               0.0, 0.15)
        assert rise == pytest.approx(0.17, abs=0.02)


def test_stairs_mode_is_on_for_stairs_only_and_reported():
    go1 = robots.get("go1")
    assert TrotExpert(go1, "stairs:0.1").stairs_mode
    assert not TrotExpert(go1, "flat").stairs_mode
    assert not TrotExpert(go1, "slope:20").stairs_mode
    assert not TrotExpert(go1, "stairs:0.1", stairs=False).stairs_mode
    described = TrotExpert(go1, "stairs:0.1", stair_gait={"clearance": 0.05}).describe()
    assert described["stairs"] and described["stair_gait"]["clearance"] == 0.05
    assert "stair_gait" not in TrotExpert(go1, "flat").describe()


def test_stair_gait_rejects_bad_options():
    with pytest.raises(ValueError, match="unknown stair gait option"):
        StairGait.from_options({"clearence": 0.05})
    with pytest.raises(ValueError, match="lift_first"):
        StairGait(lift_first=0.9)
    with pytest.raises(ValueError, match="tread_margins"):
        StairGait(tread_margins=(0.04, -0.01))


@pytest.mark.parametrize("robot_id", ["aliengo", "b2"])
def test_trot_climbs_13cm_stairs_at_walking_speed(robot_id):
    env, speed = climb(robot_id, 0.13, seed=1)
    assert env.success and env.termination == "success"
    assert speed > 0.2


def test_without_stairs_mode_the_trot_falls_on_the_same_stairs():
    env, _ = climb("aliengo", 0.13, seed=1, stairs=False)
    assert not env.success and env.termination == "fall"


def test_stairs_mode_trot_is_deterministic_given_seed():
    a, speed_a = climb("b2", 0.09, seed=3)
    b, speed_b = climb("b2", 0.09, seed=3)
    assert speed_a == speed_b and a.success == b.success


def test_auto_picks_the_trot_inside_its_envelope_and_the_crawl_outside():
    assert make_expert("auto", robots.get("b2"), "stairs:0.17").name == "trot"
    assert make_expert("auto", robots.get("aliengo"), "stairs:0.17").name == "trot"
    # a step above a third of the leg, a stair steeper than 30°, or a small robot: the crawl
    assert make_expert("auto", robots.get("aliengo"), "stairs:0.21").name == "stairs"
    assert make_expert("auto", robots.get("b2"), "stairs:0.21").name == "stairs"
    assert make_expert("auto", robots.get("go1"), "stairs:0.13").name == "stairs"
    assert trot_climbs(robots.get("stoch3"), make_terrain("stairs:0.17"))
    assert not trot_climbs(robots.get("stoch3"), make_terrain("slope:20"))


def test_collect_records_the_stair_command_the_trot_follows(tmp_path):
    collect(tmp_path / "ds", "b2", "stairs:0.13", episodes=1, seconds=1.0, command_vx=1.0)
    ds = locodata.open(tmp_path / "ds")
    assert ds.episodes["expert"].to_pylist() == ["trot"]
    command = ds.episode(0)["command"]
    lo, hi = STAIRS_COMMAND_RANGE
    assert np.allclose(command[:, 0], hi) and hi < 1.0 and lo > 0.0
    flat = make_expert("auto", robots.get("b2"), "flat")
    assert flat.followed_command(1.0) == 1.0 and flat.command_range is None
