"""Episodes with rewinds: what a searching expert leaves behind is one replayable episode."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("numba")

from locodata.experts import make_expert  # noqa: E402
from locodata.experts.base import Expert  # noqa: E402
from locodata.experts.episode_control import EpisodeRecorder, run_expert_episode  # noqa: E402
from locodata.sim import LocoEnv  # noqa: E402


class _Recorder(EpisodeRecorder):
    def __init__(self, env: LocoEnv) -> None:
        self.env, self.applied, self.frames = env, [], []

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        self.applied.append(info["action_applied"].copy())
        self.frames.append(info["privileged"]["frame"].copy())
        return obs, info["privileged"], terminated or truncated

    def mark(self):
        return len(self.applied)

    def rewind(self, mark):
        del self.applied[mark:], self.frames[mark:]


class _TryTwice(Expert):
    """The trot, which at step 10 sets a checkpoint and at step 30 goes back to it once,
    continuing with its actions shifted; at the episode's end it goes back once more."""

    name = "try-twice"

    def __init__(self, env: LocoEnv) -> None:
        self.trot = make_expert("trot", env.robot, env.terrain)
        self.control = None

    def reset(self, robot, terrain, seed=None):
        self.trot.reset(robot, terrain, seed=seed)
        self.t, self.shift, self.token, self.saved, self.went_back = 0, 0.0, None, None, 0

    def bind_episode(self, control):
        self.control = control
        return control is not None

    def act(self, observation, privileged):
        if self.t == 10 and self.token is None:
            self.token = self.control.checkpoint()
            self.saved = (self.t, self.trot.scalars.copy(), self.trot.legs.copy())
        if self.t == 30 and self.went_back == 0:
            self._back()
            return np.zeros(12)
        self.t += 1
        return self.trot.act(observation, privileged) + self.shift

    def _back(self):
        self.control.rewind(self.token)
        self.t, scalars, legs = self.saved
        self.trot.scalars[:], self.trot.legs[:] = scalars, legs
        self.went_back += 1
        self.shift = 0.05 * self.went_back

    def episode_ending(self, termination):
        if self.went_back == 1:
            self._back()


def test_rewinds_leave_one_episode_that_replays_bit_exactly():
    env = LocoEnv("go1", "flat", command=(0.5, 0.0, 0.0), episode_seconds=1.0,
                  action_noise=0.2)
    expert = _TryTwice(env)
    obs, info = env.reset(seed=4)
    expert.reset(env.robot, env.terrain, seed=4)
    recorder = _Recorder(env)
    control = run_expert_episode(env, expert, obs, info["privileged"], recorder)
    assert control is not None and expert.control is None  # unbound after the episode
    assert control.rewinds == 2 and control.checkpoints_made == 1
    assert control.steps_given_up == 20 + (env.max_steps - 10)
    assert len(recorder.applied) == env.steps == env.max_steps
    assert env.termination == "time_limit"

    replay = LocoEnv("go1", "flat", command=(0.5, 0.0, 0.0), episode_seconds=1.0)
    replay.reset(seed=4)
    for applied, frame in zip(recorder.applied, recorder.frames, strict=True):
        _, _, _, _, info = replay.step(np.asarray(applied, np.float64))
        np.testing.assert_array_equal(info["privileged"]["frame"], frame)


def test_an_ordinary_expert_runs_the_plain_loop():
    env = LocoEnv("go1", "flat", command=(0.5, 0.0, 0.0), episode_seconds=0.4)
    expert = make_expert("trot", env.robot, env.terrain)
    obs, info = env.reset(seed=0)
    expert.reset(env.robot, env.terrain, seed=0)
    recorder = _Recorder(env)
    assert run_expert_episode(env, expert, obs, info["privileged"], recorder) is None
    assert len(recorder.applied) == env.steps == 20
