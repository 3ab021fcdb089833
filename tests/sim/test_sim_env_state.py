"""LocoEnv state API: snapshot/restore rewinds bit-exactly; reset_to_state restarts an episode."""

from __future__ import annotations

import numpy as np
import pytest

from locodata.errors import LocoDataError
from locodata.sim import LocoEnv
from locodata.sim.pushes import PushConfig


def _env(seconds: float = 1.0) -> LocoEnv:
    # noise and frequent pushes, so the RNG and the push schedule are part of the state
    pushes = PushConfig(interval=(0.2, 0.4), delta_v=(0.3, 0.5), duration=0.1)
    return LocoEnv("go1", "stairs:0.17", command=(0.4, 0.0, 0.0), episode_seconds=seconds,
                   action_noise=0.2, pushes=pushes)


def _actions(n: int) -> np.ndarray:
    return np.random.default_rng(7).normal(0.0, 0.5, (n, 12))


def _roll(env: LocoEnv, actions: np.ndarray) -> dict[str, np.ndarray]:
    frames, applied, rewards, flags, contacts = [], [], [], [], []
    for a in actions:
        _, reward, terminated, truncated, info = env.step(a)
        frames.append(info["privileged"]["frame"].copy())
        applied.append(info["action_applied"].copy())
        rewards.append(reward)
        flags.append((terminated, truncated, info["time"]))
        contacts.append(env.data.ncon)
    return {"frames": np.array(frames), "applied": np.array(applied),
            "rewards": np.array(rewards), "flags": np.array(flags, dtype=float),
            "contacts": np.array(contacts), "qpos": env.data.qpos.copy(),
            "qvel": env.data.qvel.copy(), "time": np.array(env.data.time),
            "mean_velocity": env.mean_velocity.copy()}


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_restore_then_step_reproduces_the_trajectory_bit_exactly():
    env = _env()
    env.reset(seed=3)
    actions = _actions(90)
    _roll(env, actions[:30])
    snap = env.snapshot()
    # past the 50-step limit, so a new noise block is drawn after the snapshot
    first = _roll(env, actions[30:])
    assert env.perturbation["pushes"] and first["contacts"].max() > 0
    assert np.any(first["applied"] != actions[30:].astype(np.float32))  # noise applied

    env.restore(snap)
    _assert_same(first, _roll(env, actions[30:]))

    env.reset(seed=4)  # another episode in between; the snapshot is unaffected
    _roll(env, actions[:5])
    env.restore(snap)
    assert np.array_equal(env.last_frame, snap.last_frame)
    _assert_same(first, _roll(env, actions[30:]))

    other = _env()  # a fresh env of the same robot and terrain, never reset
    other.restore(snap)
    assert other.episode_seed == 3 and other.perturbation == env.perturbation
    _assert_same(first, _roll(other, actions[30:]))


def test_restore_rejects_a_snapshot_of_another_world_and_snapshot_needs_reset():
    env = _env()
    with pytest.raises(LocoDataError, match="before reset"):
        env.snapshot()
    env.reset(seed=0)
    flat = LocoEnv("go1", "flat")
    with pytest.raises(LocoDataError, match="does not fit"):
        flat.restore(env.snapshot())


def test_reset_to_state_restarts_the_bookkeeping_and_is_history_free():
    env = _env(seconds=0.5)
    env.reset(seed=1)
    actions = _actions(40)
    _roll(env, actions[:10])
    qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
    _roll(env, actions[10:])  # past the time limit, with pushes and a running mean velocity
    assert env.termination is not None

    obs, info = env.reset_to_state(qpos, qvel)
    assert np.array_equal(env.data.qpos, qpos) and np.array_equal(env.data.qvel, qvel)
    assert np.array_equal(obs["joint_pos"], qpos[env.info.qpos_adr].astype(np.float32))
    assert env.success is False and env.termination is None
    assert np.array_equal(env.mean_velocity, np.zeros(3))
    assert info["seed"] == 1
    first = _roll(env, actions[:10])
    assert first["flags"][0, 2] == pytest.approx(env.dt)  # step counter restarted

    # a different history before the restart (other warm start, applied forces) changes nothing
    env.reset(seed=1)  # same episode (noise, pushes), other actions before the restart
    _roll(env, actions[20:33])
    env.reset_to_state(qpos, qvel)
    second = _roll(env, actions[:10])
    for key in ("frames", "applied", "rewards", "flags", "contacts", "qpos", "qvel"):
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)


def test_reset_to_state_checks_its_input():
    env = _env()
    with pytest.raises(LocoDataError, match="before reset"):
        env.reset_to_state(np.zeros(env.model.nq), np.zeros(env.model.nv))
    env.reset(seed=0)
    with pytest.raises(LocoDataError, match="need qpos"):
        env.reset_to_state(np.zeros(3), np.zeros(env.model.nv))
    qpos = env.data.qpos.copy()
    qpos[0] = np.nan
    with pytest.raises(LocoDataError, match="non-finite"):
        env.reset_to_state(qpos, np.zeros(env.model.nv))
