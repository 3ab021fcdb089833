"""LocoEnv: observation format, 50 Hz timing, seeded reset, replay, termination."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from locodata.errors import LocoDataError
from locodata.experts import make_expert
from locodata.format.features import OPTIONAL_FEATURES, PRIVILEGED_FEATURE_NAMES, REQUIRED_FEATURES
from locodata.sim import ENV_ID, LocoEnv
from locodata.sim.kernels import FRAME_SLICES

OBS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")


def test_observation_format_and_timing():
    env = LocoEnv("go1", "stairs:0.13", command=(0.7, 0.0, 0.1), episode_seconds=0.2)
    obs, info = env.reset(seed=1)
    assert set(obs) == set(OBS)
    for key in OBS:
        assert obs[key].dtype == np.float32
        assert obs[key].shape == tuple(REQUIRED_FEATURES[key].shape)
        assert env.observation_space[key].contains(obs[key])
    priv = info["privileged"]
    for key in PRIVILEGED_FEATURE_NAMES:
        assert priv[key].shape == tuple(OPTIONAL_FEATURES[key].shape)
    assert np.allclose(obs["command"], [0.7, 0.0, 0.1])
    assert priv["frame"] is env.last_frame
    for key, value in {**obs, **priv}.items():
        if key != "frame":
            assert np.array_equal(value, env.last_frame[FRAME_SLICES[key]]), key
    assert np.allclose(obs["projected_gravity"], [0, 0, -1], atol=0.06)
    assert env.dt == 0.02 and env.model.opt.timestep == 0.005 and env.decimation == 4
    t0 = env.data.time
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.zeros(12))
        steps += 1
        assert env.data.time == pytest.approx(t0 + 0.02 * steps)
        if terminated or truncated:
            break
    assert steps == 10 and truncated and env.termination == "time_limit"
    q = obs["joint_pos"]
    assert np.allclose(q, env.robot.default_joint_pos, atol=0.1)  # zero action holds default
    assert info["privileged"]["foot_contact"].tolist() == [1, 1, 1, 1]


def test_gymnasium_registration():
    env = gymnasium.make(ENV_ID, robot="aliengo", terrain="flat", episode_seconds=0.1)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample() * 0.0)
    assert obs["joint_pos"].shape == (12,)


def test_seeded_reset_varies_start_and_repeats():
    env = LocoEnv("go1", "stairs:0.17", episode_seconds=1.0)
    a = env.reset(seed=3)[1]["perturbation"]["start"]
    b = env.reset(seed=4)[1]["perturbation"]["start"]
    c = env.reset(seed=3)[1]["perturbation"]["start"]
    assert a == c and a != b and 0 <= a["x"] < 0.3


def _rollout(env, actions=None, expert=None, seed=0):
    obs, info = env.reset(seed=seed)
    if expert is not None:
        expert.reset(env.robot, env.terrain, seed=seed)
    frames, applied = [], []
    for t in range(env.max_steps):
        action = actions[t] if actions is not None else expert.act(obs, info["privileged"])
        frames.append(np.concatenate([obs[k] for k in OBS]))
        obs, _, terminated, truncated, info = env.step(action)
        applied.append(info["action_applied"])
        if terminated or truncated:
            break
    return np.array(frames), np.array(applied)


def test_replay_applied_actions_reproduces_observations():
    kw = dict(command=(1.0, 0, 0), episode_seconds=3.0, pushes=True)
    env = LocoEnv("go1", "flat", action_noise=0.2, **kw)
    expert = make_expert("trot", env.robot, env.terrain)
    frames, applied = _rollout(env, expert=expert, seed=11)
    assert env.perturbation["pushes"], "3 s with pushes every 2-4 s has at least one push"
    replay_env = LocoEnv("go1", "flat", action_noise=0.0, **kw)
    replay_frames, replay_applied = _rollout(replay_env, actions=applied, seed=11)
    assert np.array_equal(replay_applied, applied)
    assert np.array_equal(replay_frames, frames)


def test_fall_is_terminated():
    env = LocoEnv("go1", "flat", episode_seconds=5.0)
    env.reset(seed=0)
    folded = np.array(env.robot.joint_pos_lower) * np.tile([0, 0, 1], 4) + np.tile([0, 1.5, 0], 4)
    action = (folded - env.q_default) / env.action_scale
    for _ in range(env.max_steps):
        _, reward, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert terminated and env.termination == "fall" and not env.success and reward < 0


def test_bad_input():
    env = LocoEnv("go1", "flat", episode_seconds=1.0)
    with pytest.raises(LocoDataError, match="before reset"):
        env.step(np.zeros(12))
    env.reset(seed=0)
    with pytest.raises(LocoDataError, match="non-finite"):
        env.step(np.full(12, np.nan))


@pytest.mark.parametrize("terrain", ["stairs:0.13", "slope:15"])
def test_leaving_the_staircase_sideways_ends_the_episode(terrain):
    env = LocoEnv("go1", terrain, episode_seconds=2.0)
    env.reset(seed=0, options={"start_y": 1.6})
    _, _, terminated, truncated, info = env.step(np.zeros(12))
    assert terminated and not truncated and info["termination"] == "off_course"
    assert not info["success"]
    env.reset(seed=0, options={"start_y": 1.2})  # still on the staircase
    assert not env.step(np.zeros(12))[2]
    flat = LocoEnv("go1", "flat", episode_seconds=2.0)  # flat ground has no course to leave
    flat.reset(seed=0, options={"start_y": 5.0})
    assert not flat.step(np.zeros(12))[2]
