"""The trot's stairs mode: level footholds, stair-aware swing and body, and the climb itself."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import locodata
from locodata import robots
from locodata.collect.collection import collect
from locodata.experts import make_expert
from locodata.experts.trot.expert import TrotExpert
from locodata.experts.trot.footing_kernel import (
    is_level,
    level_band,
    nearest_level_x,
    window_ground,
)
from locodata.experts.trot.stairs_mode import STAIRS_COMMAND_RANGE, StairGait, trot_climbs
from locodata.sim import LocoEnv
from locodata.sim.terrains import make_terrain


def climb(robot_id, height, seed, command=0.3, **options):
    """One episode up ``stairs:<height>`` (or the terrain ``height`` names); (env, speed)."""
    terrain = height if isinstance(height, str) else f"stairs:{height}"
    env = LocoEnv(robot_id, terrain, command=(command, 0, 0), episode_seconds=20)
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


def test_stairs_mode_is_on_for_stairs_and_steep_ramps_and_reported():
    go1 = robots.get("go1")
    assert TrotExpert(go1, "stairs:0.1").stairs_mode
    assert not TrotExpert(go1, "flat").stairs_mode
    assert not TrotExpert(go1, "slope:5").stairs_mode
    assert not TrotExpert(go1, "rough-slope:9").stairs_mode
    assert not TrotExpert(go1, "stairs:0.1", stairs=False).stairs_mode
    for ramp in ("slope:10", "slope:20", "rough-slope:25"):
        on_ramp = TrotExpert(go1, ramp)
        assert on_ramp.stairs_mode and on_ramp.mode == "stairs"
        # the trot's DART default stays on ramps (0.05 is the stair terrains' shared default)
        assert on_ramp.default_noise == 0.2 and on_ramp.command_range == STAIRS_COMMAND_RANGE
    assert TrotExpert(go1, "stairs:0.1").default_noise == 0.05
    assert TrotExpert(go1, "flat").mode == "" and TrotExpert(go1, "flat").command_range is None
    described = TrotExpert(go1, "stairs:0.1", stair_gait={"clearance": 0.05}).describe()
    assert described["stairs"] and described["stair_gait"]["clearance"] == 0.05
    assert "yaw_kp" not in described and "period_scale" not in described  # replaced there
    assert "stairs" not in TrotExpert(go1, "flat").describe()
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
    for seed in (1, 2):
        env, speed = climb(robot_id, 0.13, seed=seed)
        assert env.success and env.termination == "success"
        assert speed > 0.2  # measured 0.29 on Aliengo over seeds 0-5 (mujoco 4.2.0)


def test_without_stairs_mode_the_trot_does_not_climb_the_same_stairs():
    # over seeds 0-5 (mujoco 4.2.0) the flat trot fell on 4 and stalled before the riser on 2;
    # the stairs mode climbed all 6 at 0.29 m/s: assert the contrast, not one seed's outcome
    for seed in range(4):
        with_mode, _ = climb("aliengo", 0.13, seed=seed)
        without, _ = climb("aliengo", 0.13, seed=seed, stairs=False)
        assert with_mode.success
        assert not without.success and without.termination in ("fall", "time_limit", "off_course")


def test_on_a_15_degree_ramp_the_stairs_mode_climbs_where_the_flat_trot_falls():
    # seeds 0-5 (mujoco 4.2.0): stairs mode 6/6 at 0.32-0.43 m/s; the flat trot 1/6 (4 falls)
    seeds = range(6)
    runs = [climb("stoch3", "slope:15", seed=s, command=0.5) for s in seeds]
    assert all(env.termination == "success" and speed > 0.25 for env, speed in runs)
    flat = [climb("stoch3", "slope:15", seed=s, command=0.5, stairs=False)[0] for s in seeds]
    assert sum(env.success for env in flat) <= 2
    assert sum(env.termination == "fall" for env in flat) >= 3


def actions_of(expert, env, seed, steps):
    obs, info = env.reset(seed=seed)
    expert.reset(env.robot, env.terrain, seed=seed)
    out = []
    for _ in range(steps):
        out.append(expert.act(obs, info["privileged"]))
        obs, _, terminated, truncated, info = env.step(out[-1])
        if terminated or truncated:
            break
    return np.array(out)


def test_stairs_mode_is_deterministic_and_reset_clears_its_state():
    env = LocoEnv("b2", "stairs:0.13", command=(0.3, 0, 0), episode_seconds=8)
    expert = make_expert("trot", env.robot, env.terrain)
    first = actions_of(expert, env, 3, 300)
    other = actions_of(expert, env, 7, 300)  # the same expert object, another episode
    again = actions_of(expert, env, 3, 300)
    assert np.array_equal(first, again) and not np.array_equal(first[:50], other[:50])
    assert expert.stairs_mode and len(first) == 300


def test_flat_trot_actions_match_the_kernel_before_the_stairs_mode():
    """Reference actions recorded with the trot kernel before the stairs mode existed."""
    ref = np.load(Path(__file__).parent / "data" / "trot_flat_reference.npz")
    cases = {"go1_flat": ("go1", "flat", (0.8, 0.0, 0.2)),
             "b2_slope25": ("b2", "slope:25", (0.6, 0.0, 0.0))}
    for key, (robot, terrain, command) in cases.items():
        env = LocoEnv(robot, terrain, command=command, episode_seconds=2.0)
        expert = make_expert("trot", env.robot, env.terrain, stairs=False)
        assert not expert.stairs_mode
        np.testing.assert_allclose(actions_of(expert, env, 2, 40), ref[key], atol=1e-6)


def test_auto_picks_the_trot_inside_its_envelope_and_the_crawl_outside():
    assert make_expert("auto", robots.get("b2"), "stairs:0.17").name == "trot"
    assert make_expert("auto", robots.get("aliengo"), "stairs:0.17").name == "trot"
    # a step above a third of the leg, a stair steeper than 30°, or a small robot: the crawl
    assert make_expert("auto", robots.get("aliengo"), "stairs:0.21").name == "stairs"
    assert make_expert("auto", robots.get("b2"), "stairs:0.21").name == "stairs"
    assert make_expert("auto", robots.get("go1"), "stairs:0.17").name == "stairs"
    assert make_expert("auto", robots.get("a1"), "stairs:0.13").name == "stairs"
    assert make_expert("auto", robots.get("lite3"), "stairs:0.09").name == "stairs"
    # Go1's shorter legs get the lower bound, 0.30 of the leg: 13 cm in, 14.5 cm out
    assert make_expert("auto", robots.get("go1"), "stairs:0.13").name == "trot"
    assert make_expert("auto", robots.get("go1"), "stairs:0.145").name == "stairs"
    assert make_expert("auto", robots.get("aliengo"), "stairs:0.145").name == "trot"
    assert trot_climbs(robots.get("stoch3"), make_terrain("stairs:0.17"))
    assert not trot_climbs(robots.get("stoch3"), make_terrain("slope:20"))
    assert not trot_climbs(robots.get("b2"), make_terrain("stairs:0.08:tread=0.15"))


def test_collect_records_the_stair_command_the_trot_follows(tmp_path):
    collect(tmp_path / "ds", "b2", "stairs:0.13", episodes=1, seconds=1.0, command_vx=1.0)
    ds = locodata.open(tmp_path / "ds")
    assert ds.episodes["expert"].to_pylist() == ["trot"]
    command = ds.episode(0)["command"]
    lo, hi = STAIRS_COMMAND_RANGE
    assert np.allclose(command[:, 0], hi) and hi < 1.0 and lo > 0.0
    assert ds.episodes["command"].to_pylist() == [[hi, 0.0, 0.0]]
    flat = make_expert("auto", robots.get("b2"), "flat")
    assert flat.followed_command(1.0) == 1.0 and flat.command_range is None


def test_collect_on_a_steep_ramp_runs_the_stairs_mode_with_the_trots_noise(tmp_path):
    collect(tmp_path / "ramp", "b2", "slope:15,slope:5", episodes=1, seconds=0.5,
            command_vx=1.0)
    ds = locodata.open(tmp_path / "ramp")
    rows = ds.episodes.to_pylist()
    assert [r["terrain"] for r in rows] == ["slope:15", "slope:5"]
    assert [r["command"][0] for r in rows] == [STAIRS_COMMAND_RANGE[1], 1.0]
    assert [json.loads(r["perturbation"])["action_noise_std"] for r in rows] == [0.2, 0.2]
    stored = ds.manifest.extra["collect"]
    assert stored["expert_modes"] == {"b2": {"slope:15": "stairs", "slope:5": ""}}


def test_without_level_ground_the_foothold_is_left_free():
    from locodata.experts.trot import kernel as K

    env = LocoEnv("b2", "slope:25", command=(0.3, 0, 0), episode_seconds=12)
    expert = make_expert("trot", env.robot, env.terrain, stairs=True)
    obs, info = env.reset(seed=0)
    expert.reset(env.robot, env.terrain, seed=0)
    bands = set()
    for _ in range(500):
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info["privileged"]))
        for leg in np.flatnonzero(expert.in_swing):
            on_ramp = min(expert.legs[leg, K.L_LIFTOFF], expert.legs[leg, K.L_FOOTHOLD]) > 1.2
            if on_ramp and expert.legs[leg, K.L_BAND_LO] < K.NO_BAND:
                bands.add((expert.legs[leg, K.L_BAND_LO], expert.legs[leg, K.L_BAND_HI]))
        if terminated or truncated:
            break
    assert bands == {(-K.NO_BAND, K.NO_BAND)}


def test_a_commanded_turn_on_stairs_drags_the_heading_along():
    from locodata.experts.trot import kernel as K

    env = LocoEnv("b2", "stairs:0.05", command=(0.2, 0.0, 0.6), episode_seconds=6)
    expert = make_expert("trot", env.robot, env.terrain)
    obs, info = env.reset(seed=0)
    expert.reset(env.robot, env.terrain, seed=0)
    errors = []
    for _ in range(250):
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info["privileged"]))
        w, x, y, z = info["privileged"]["base_quat"]
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        errors.append(abs((expert.scalars[K.S_HEADING] - yaw + np.pi) % (2 * np.pi) - np.pi))
        if terminated or truncated:
            break
    assert max(errors) <= 0.3 + 0.1
