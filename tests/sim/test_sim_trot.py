"""The built-in trot walks generated robots on flat ground."""

from __future__ import annotations

import numpy as np
import pytest

from locodata import robots
from locodata.experts import AUTO_EXPERTS, ExpertError, available_experts, make_expert
from locodata.experts.registry import _REGISTRY as EXPERTS
from locodata.experts.trot.expert import TrotExpert
from locodata.sim import LocoEnv


def walk(robot_id, vx, seconds, seed=0):
    env = LocoEnv(robot_id, "flat", command=(vx, 0, 0), episode_seconds=seconds)
    expert = make_expert("trot", env.robot, env.terrain)
    obs, info = env.reset(seed=seed)
    expert.reset(env.robot, env.terrain, seed=seed)
    actions = []
    while True:
        action = expert.act(obs, info["privileged"])
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return env, np.array(actions)


def test_trot_walks_go1_without_falling():
    env, actions = walk("go1", 1.0, 4.0)
    assert env.termination == "time_limit" and env.success
    assert 0.8 < env.mean_velocity[0] < 1.15
    assert abs(env.mean_velocity[2]) < 0.1
    assert np.all(np.isfinite(actions))


@pytest.mark.parametrize("robot_id", ["b2", "rand-1-0"])
def test_trot_walks_other_sizes(robot_id):
    env, _ = walk(robot_id, 0.5, 3.0, seed=1)
    assert env.termination == "time_limit"
    assert 0.35 < env.mean_velocity[0] < 0.65


def test_trot_is_deterministic_given_seed():
    _, a = walk("go1", 0.5, 1.0, seed=7)
    _, b = walk("go1", 0.5, 1.0, seed=7)
    _, c = walk("go1", 0.5, 1.0, seed=8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_period_follows_leg_length():
    assert TrotExpert(robots.get("go1")).period == pytest.approx(0.30)
    b2 = robots.get("b2")
    assert TrotExpert(b2).period == pytest.approx(0.30 * np.sqrt(0.70 / 0.44))


def test_auto_picks_trot_off_stairs_and_refuses_missing_stair_expert(monkeypatch):
    go1 = robots.get("go1")
    assert make_expert("auto", go1, "flat").name == "trot"
    assert make_expert("auto", go1, "rough-slope:25").name == "trot"
    monkeypatch.setitem(__import__("locodata.experts.registry", fromlist=["x"]).PLUGIN_MODULES,
                        "stairs", "locodata.experts.no_such_module")
    monkeypatch.delitem(EXPERTS, "stairs", raising=False)
    assert AUTO_EXPERTS["stairs"] == "stairs"
    with pytest.raises(ExpertError, match="needs the built-in 'stairs' expert"):
        make_expert("auto", go1, "stairs:0.17")
    with pytest.raises(ExpertError, match="unknown expert 'nope'"):
        make_expert("nope", go1, "flat")
    assert "trot" in available_experts()


def test_frame_fast_path_equals_dict_inputs():
    env = LocoEnv("stoch3", "flat", command=(0.8, 0, 0), episode_seconds=1.0)
    fast = make_expert("trot", env.robot, env.terrain)
    slow = make_expert("trot", env.robot, env.terrain)
    obs, info = env.reset(seed=2)
    fast.reset(env.robot, env.terrain, seed=2)
    slow.reset(env.robot, env.terrain, seed=2)
    for _ in range(30):
        priv = info["privileged"]
        a = fast.act(obs, priv)
        b = slow.act(dict(obs), {k: v.copy() for k, v in priv.items() if k != "frame"})
        assert np.array_equal(a, b)
        obs, _, _, _, info = env.step(a)
