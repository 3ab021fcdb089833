"""Running collection episodes: one process's :class:`EpisodeRunner` (one env and expert per
robot × terrain) and the local pool of worker processes that run tasks in the run's order."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from locodata.collect.config import CollectConfig, EpisodeTask
from locodata.collect.workers import prepare_worker, worker_pool
from locodata.experts.episode_control import EpisodeRecorder, run_expert_episode
from locodata.experts.registry import make_expert
from locodata.format.features import PRIVILEGED_FEATURE_NAMES
from locodata.sim.env import LocoEnv
from locodata.sim.kernels import FRAME_SLICES, FRAME_WIDTH

OBS_FEATURES = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")


@dataclass
class EpisodeResult:
    """A finished episode: its arrays and what the episodes table records about it."""

    task: EpisodeTask
    robot_id: str
    terrain: str
    expert: str
    command: tuple[float, float, float]
    arrays: dict[str, np.ndarray]
    success: bool
    termination: str
    perturbation: dict[str, Any]
    mean_velocity: list[float]
    expert_params: dict[str, Any]
    sim_steps: int
    seconds: float

    @property
    def length(self) -> int:
        return int(next(iter(self.arrays.values())).shape[0])



class _Recorder(EpisodeRecorder):
    """One episode's frames (observation at t), actions and applied actions, by step."""

    def __init__(self, env) -> None:
        self.env = env
        n = env.max_steps
        self.frames = np.empty((n, FRAME_WIDTH), np.float32)
        self.actions = np.empty((n, 12), np.float32)
        self.applied = np.empty((n, 12), np.float32)
        self.scans = np.empty((n, env.last_scan.shape[0]), np.float32)
        self.t = 0

    def step(self, action: np.ndarray):
        t = self.t
        self.frames[t] = self.env.last_frame
        self.scans[t] = self.env.last_scan
        self.actions[t] = action
        obs, _, terminated, truncated, info = self.env.step(action)
        self.applied[t] = info["action_applied"]
        self.t = t + 1
        return obs, info["privileged"], terminated or truncated

    def mark(self) -> int:
        return self.t

    def rewind(self, mark: int) -> None:
        self.t = mark


class _StudentRecorder(_Recorder):
    """A student-in-the-loop episode: at every step the student policy acts on the state too,
    and with probability ``1 - beta`` its action is applied instead of the expert's. The label
    stored is always the expert's action; ``driver`` says who chose the applied one."""

    def __init__(self, env, policy, beta: float, rng: np.random.Generator) -> None:
        super().__init__(env)
        self.policy, self.beta, self.rng = policy, beta, rng
        self.driver = np.zeros(env.max_steps, np.int32)

    def step(self, action: np.ndarray):
        frame = self.env.last_frame
        signals = {k: frame[FRAME_SLICES[k]] for k in OBS_FEATURES}
        if self.env.scanner is not None:
            signals["height_scan"] = self.env.last_scan
        own = self.policy.step(signals)
        student = not self.rng.random() < self.beta
        self.driver[self.t] = int(student)
        out = super().step(own if student else action)
        self.actions[self.t - 1] = action  # the label: the expert's action on this state
        self.policy.record_applied(self.applied[self.t - 1])
        return out


class EpisodeRunner:
    """Runs episodes in one process, keeping one env and expert per robot × terrain."""

    def __init__(self, config: CollectConfig) -> None:
        self.config = config
        self._cache: dict[tuple[int, str], tuple[Any, Any]] = {}
        self._students: dict[int, Any] = {}

    def _env_expert(self, task: EpisodeTask):

        key = (task.robot, task.terrain)
        if key not in self._cache:
            cfg = self.config
            robot = cfg.robots[task.robot]
            env = LocoEnv(robot, task.terrain, command=(cfg.command_vx[0], 0.0, 0.0),
                          episode_seconds=cfg.seconds,
                          action_noise=cfg.noise_for(task.terrain, robot.id), pushes=cfg.pushes,
                          height_scan=cfg.scan_grid)
            expert = make_expert(cfg.expert, robot, env.terrain, **cfg.options)
            self._cache[key] = (env, expert)
        return self._cache[key]

    def _student(self, robot_index: int):
        if robot_index not in self._students:
            from locodata.bc.deploy.policy import Policy  # noqa: PLC0415 - the bc extra

            self._students[robot_index] = Policy.load(self.config.student,
                                                      robot=self.config.robots[robot_index])
        return self._students[robot_index]

    def run(self, task: EpisodeTask) -> EpisodeResult:
        """Run one episode and return its arrays (observation at t, action taken at t)."""
        env, expert = self._env_expert(task)
        cfg = self.config
        lo, hi = cfg.command_vx
        vx = lo if hi <= lo else float(np.random.default_rng([task.seed, 0xC0]).uniform(lo, hi))
        command = (expert.followed_command(vx), 0.0, 0.0)
        started = time.perf_counter()
        obs, info = env.reset(seed=task.seed, options={"command": command})
        expert.reset(env.robot, env.terrain, seed=task.seed)
        if cfg.student is None:
            recorder = _Recorder(env)
        else:
            policy = self._student(task.robot)
            policy.reset()
            recorder = _StudentRecorder(env, policy, cfg.beta,
                                        np.random.default_rng([task.seed, 0xDA66E2]))
        run_expert_episode(env, expert, obs, info["privileged"], recorder)
        t = recorder.t
        arrays = {k: recorder.frames[:t, FRAME_SLICES[k]]
                  for k in (*OBS_FEATURES, *PRIVILEGED_FEATURE_NAMES)}
        arrays["action"] = recorder.actions[:t]
        arrays["action_applied"] = recorder.applied[:t]
        if cfg.student is not None:
            arrays["driver"] = recorder.driver[:t]
        if env.scanner is not None:
            arrays["height_scan"] = recorder.scans[:t]
        return EpisodeResult(
            task=task, robot_id=env.robot.id, terrain=task.terrain, expert=expert.name,
            command=command, arrays=arrays, success=bool(env.success),
            termination=str(env.termination), perturbation=env.perturbation,
            mean_velocity=[round(float(v), 4) for v in env.mean_velocity],
            expert_params=expert.describe(), sim_steps=t * env.decimation,
            seconds=time.perf_counter() - started,
        )


_WORKER: EpisodeRunner | None = None


def _worker_init(config: CollectConfig, parent: int, close_fds: tuple[int, ...] = ()) -> None:
    global _WORKER
    prepare_worker(parent, close_fds)
    _WORKER = EpisodeRunner(config)


def _worker_run(task: EpisodeTask) -> EpisodeResult:
    assert _WORKER is not None
    return _WORKER.run(task)


def local_results(config: CollectConfig, tasks: list[EpisodeTask], workers: int,
                  close_in_workers: tuple[int, ...] = ()
                  ) -> contextlib.AbstractContextManager[Iterator[EpisodeResult]]:
    """Episode results in task order, here or in ``workers`` processes."""
    # fork on Linux (no re-import of __main__, works from notebooks and stdin); spawn elsewhere.
    method = "fork" if sys.platform.startswith("linux") else "spawn"
    return worker_pool(
        tasks, workers=workers, run=_worker_run, local=lambda: EpisodeRunner(config).run,
        initializer=_worker_init,
        initargs=(config, os.getpid(), close_in_workers if method == "fork" else ()),
        start_method=method)
