"""Closed-loop rollouts for evaluation: a batch of episodes of one robot, run in lockstep.

A *job* is up to ``batch`` episodes of one robot (any terrains). Every episode has its own
:class:`~locodata.sim.env.LocoEnv`; a trained policy drives all of them with one batched
``Policy.step`` per control step, an expert acts per episode. Finished episodes stop stepping
their env. Jobs are planned independently of the number of worker processes, so the results
do not depend on ``workers`` (only on the seeds and the job composition, i.e. ``batch``).

The first episode of each cell records a :class:`~locodata.eval.results.Trace` (base
position, foot contacts, optionally qpos for frames) and, for a policy, the layout vectors it
saw, from which the mean attention weights per head are computed afterwards.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from locodata.collect.workers import prepare_worker
from locodata.dataset.stats import normalize_observation
from locodata.eval.results import EpisodeRecord, Trace
from locodata.experts.episode_control import EpisodeRecorder, run_expert_episode
from locodata.experts.registry import make_expert
from locodata.format.models import RobotSpec
from locodata.format.observation import ObservationBuilder
from locodata.sim.env import LocoEnv
from locodata.sim.terrains import RAMP_LENGTH, START_X

EXPERT = "expert"


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode to evaluate."""

    terrain: str
    number: int
    seed: int
    command: tuple[float, float, float]
    seconds: float
    trace: bool = False
    attention: bool = False


@dataclass(frozen=True)
class Job:
    """Up to ``batch`` episodes of one robot, run in lockstep."""

    index: int
    robot: int
    episodes: tuple[EpisodeSpec, ...]


@dataclass(frozen=True)
class RolloutConfig:
    """What every worker needs: the controller and the robots (specs, so user robots work)."""

    policy: str  # a run directory, or "expert"
    expert: str
    robots: tuple[RobotSpec, ...]
    record_qpos: bool = False
    backend: str = "torch"  # Policy.load's backend: torch, onnx (policy.onnx), numba


@dataclass
class JobResult:
    """The records (and traces) of one job's episodes, in the job's order."""

    index: int
    robot_id: str
    records: list[EpisodeRecord]
    traces: dict[tuple[str, str], Trace] = field(default_factory=dict)
    seconds: float = 0.0
    sim_steps: int = 0


class _EpisodeState:
    """Per-episode bookkeeping during a rollout."""

    def __init__(self, env, spec: EpisodeSpec, trace: bool, record_qpos: bool) -> None:
        self.env, self.spec = env, spec
        self.steps = 0
        self.done = False
        self.termination = ""
        self.best_steps = 0
        self.best_progress = 0.0
        self.max_x = -math.inf
        self.trace = trace
        self.record_qpos = record_qpos
        self.base: list[np.ndarray] = []
        self.contact: list[np.ndarray] = []
        self.qpos: list[np.ndarray] = []
        self.vectors: list[np.ndarray] = []
        t = env.terrain
        self.kind = t.kind
        self.step_height = float(t.spec.params.get("step_height", 0.0))
        self.num_steps = int(t.spec.params.get("num_steps", 0))

    def observe(self, priv: dict[str, np.ndarray]) -> None:
        base = priv["base_pos"]
        self.max_x = max(self.max_x, float(base[0]))
        if self.kind == "stairs":
            k = int(round(float(np.min(priv["foot_ground_height"])) / self.step_height))
            self.best_steps = max(self.best_steps, min(k, self.num_steps))
        elif self.kind in ("slope", "rough-slope"):

            feet_x = float(np.min(priv["foot_pos"].reshape(4, 3)[:, 0]))
            self.best_progress = max(self.best_progress,
                                     float(np.clip((feet_x - START_X) / RAMP_LENGTH, 0.0, 1.0)))
        if self.trace:
            self.base.append(np.asarray(base, np.float32).copy())
            self.contact.append(np.asarray(priv["foot_contact"], np.float32).copy())
            if self.record_qpos:
                self.qpos.append(self.env.data.qpos.astype(np.float32).copy())

    def record(self, robot_id: str) -> EpisodeRecord:
        env, spec = self.env, self.spec
        stairs = self.kind == "stairs"
        progress = (self.best_steps / max(self.num_steps, 1) if stairs
                    else self.best_progress if self.kind in ("slope", "rough-slope") else None)
        return EpisodeRecord(
            robot=robot_id, terrain=spec.terrain, episode=spec.number, seed=spec.seed,
            command=[float(c) for c in spec.command], seconds=spec.seconds,
            success=bool(env.success) and self.termination != "nonfinite_action",
            termination=self.termination, steps=self.steps,
            duration=round(self.steps * env.dt, 4),
            mean_velocity=[round(float(v), 4) for v in env.mean_velocity],
            progress=None if progress is None else round(float(progress), 4),
            steps_climbed=self.best_steps if stairs else None,
            max_base_x=round(self.max_x, 4),
        )

    def to_trace(self) -> Trace:
        n = len(self.base)
        return Trace(
            time=np.arange(n, dtype=np.float32) * np.float32(self.env.dt),
            base_pos=np.stack(self.base) if n else np.zeros((0, 3), np.float32),
            foot_contact=np.stack(self.contact) if n else np.zeros((0, 4), np.float32),
            qpos=np.stack(self.qpos) if self.qpos else None,
        )


class _StateRecorder(EpisodeRecorder):
    """Steps one expert episode through :meth:`JobRunner._step_env`; a rewind restores the
    episode's bookkeeping."""

    def __init__(self, runner: JobRunner, st: _EpisodeState) -> None:
        self.runner, self.st = runner, st

    def step(self, action: np.ndarray):
        out = self.runner._step_env(self.st, np.asarray(action, np.float64))
        if out is None:  # a non-finite action ends the episode
            return {}, {}, True
        return out[0], out[1], self.st.done

    def mark(self) -> tuple:
        st = self.st
        return (st.steps, st.done, st.termination, st.best_steps, st.best_progress, st.max_x,
                len(st.base), len(st.contact), len(st.qpos), len(st.vectors))

    def rewind(self, mark: tuple) -> None:
        st = self.st
        (st.steps, st.done, st.termination, st.best_steps, st.best_progress, st.max_x,
         n_base, n_contact, n_qpos, n_vectors) = mark
        del st.base[n_base:], st.contact[n_contact:], st.qpos[n_qpos:], st.vectors[n_vectors:]


class JobRunner:
    """Runs jobs in one process, keeping envs, experts' factories and the policy model."""

    def __init__(self, config: RolloutConfig) -> None:
        self.config = config
        self._envs: dict[tuple[int, str, float, tuple[float, ...]], list[Any]] = {}
        self._model: Any = None
        self._grid: tuple[Any] | None = None

    # ------------------------------------------------------------------------ resources
    def _take_env(self, robot: int, spec: EpisodeSpec, used: dict) -> Any:

        key = (robot, spec.terrain, spec.seconds, spec.command)
        pool = self._envs.setdefault(key, [])
        n = used.get(key, 0)
        used[key] = n + 1
        if n >= len(pool):
            pool.append(LocoEnv(self.config.robots[robot], spec.terrain, command=spec.command,
                                episode_seconds=spec.seconds, height_scan=self._scan_grid()))
        return pool[n]

    def _scan_grid(self) -> Any:
        """The height-scan grid the evaluated policy reads (None: the expert, or no scan)."""
        if self.config.policy == EXPERT:
            return None
        if self._grid is None:
            from locodata.bc.checkpoint import scan_grid  # noqa: PLC0415 - the bc extra

            self._grid = (scan_grid(self.config.policy),)
        return self._grid[0]

    def _attention_model(self):
        if self._model is None:
            from locodata.bc.checkpoint import load_model  # noqa: PLC0415

            model, _, mean, std = load_model(self.config.policy)
            self._model = (model, mean.numpy(), std.numpy())
        return self._model

    # ------------------------------------------------------------------------- rollout
    def run(self, job: Job) -> JobResult:
        """Run every episode of ``job`` to its end and summarise it."""
        started = time.perf_counter()
        cfg = self.config
        robot = cfg.robots[job.robot]
        used: dict = {}
        states = []
        for spec in job.episodes:
            env = self._take_env(job.robot, spec, used)
            states.append(_EpisodeState(env, spec, spec.trace, cfg.record_qpos))
        obs_list, priv_list = [], []
        for st in states:
            obs, info = st.env.reset(seed=st.spec.seed, options={"command": st.spec.command})
            obs_list.append(obs)
            priv_list.append(info["privileged"])
            st.observe(info["privileged"])
        if cfg.policy == EXPERT:
            self._run_expert(robot, states, obs_list, priv_list)
        else:
            self._run_policy(robot, states, obs_list, priv_list)
        result = JobResult(index=job.index, robot_id=robot.id,
                           records=[st.record(robot.id) for st in states])
        for st in states:
            if st.trace:
                trace = st.to_trace()
                if st.spec.attention and st.vectors:
                    trace.attention = self._mean_attention(np.stack(st.vectors))
                result.traces[(robot.id, st.spec.terrain)] = trace
        result.sim_steps = sum(st.steps for st in states) * states[0].env.decimation
        result.seconds = time.perf_counter() - started
        return result

    def _step_env(self, st: _EpisodeState, action: np.ndarray):
        if not np.all(np.isfinite(action)):
            st.done, st.termination = True, "nonfinite_action"
            return None
        obs, _, terminated, truncated, info = st.env.step(action)
        st.steps += 1
        st.observe(info["privileged"])
        if terminated or truncated:
            st.done = True
            st.termination = str(st.env.termination)
        return obs, info["privileged"]

    def _run_expert(self, robot: RobotSpec, states, obs_list, priv_list) -> None:

        experts = []
        for st in states:
            ex = make_expert(self.config.expert, robot, st.env.terrain)
            ex.reset(robot, st.env.terrain, seed=st.spec.seed)
            experts.append(ex)
        for i, st in enumerate(states):
            run_expert_episode(st.env, experts[i], obs_list[i], priv_list[i],
                               _StateRecorder(self, st))

    def _run_policy(self, robot: RobotSpec, states, obs_list, priv_list) -> None:
        with _torch_threads_kept():  # in-process (workers <= 1): leave the caller's setting
            self._run_policy_jobs(robot, states, obs_list, priv_list)

    def _run_policy_jobs(self, robot: RobotSpec, states, obs_list, priv_list) -> None:
        from locodata.bc.deploy.policy import Policy  # noqa: PLC0415 - the bc extra

        n = len(states)
        policy = Policy.load(self.config.policy, num_envs=n, robot=robot, threads=1,
                             backend=self.config.backend)
        layout = policy.layout
        builder = ObservationBuilder(layout, policy.term_widths, robot, n)
        names = builder.signals
        signals = {k: np.stack([_signal(obs_list[i], priv_list[i], k) for i in range(n)])
                   for k in names}
        while not all(st.done for st in states):
            vec = builder.build(signals)
            action = policy.step(vec)
            builder.record_action(action)
            for i, st in enumerate(states):
                if st.done:
                    continue
                if st.trace and st.spec.attention:
                    st.vectors.append(vec[i].copy())
                out = self._step_env(st, action[i].astype(np.float64))
                if out is not None:
                    for k in names:
                        signals[k][i] = _signal(out[0], out[1], k)

    def _mean_attention(self, vectors: np.ndarray) -> dict[str, np.ndarray]:
        """Mean weight per head and age over the steps that see a full window (or all)."""
        from locodata.bc.deploy.attention import attention_weights  # noqa: PLC0415

        model, mean, std = self._attention_model()
        w = attention_weights(model, normalize_observation(vectors, mean, std))
        window = model.config.window
        start = window - 1 if len(vectors) >= window else 0
        return {block: w[block][start:].mean(0).astype(np.float32) for block in ("obs", "gru")}


def _signal(obs: dict[str, np.ndarray], priv: dict[str, np.ndarray], name: str) -> np.ndarray:
    return obs[name] if name in obs else priv[name]


# ---------------------------------------------------------------------------- workers
_WORKER: JobRunner | None = None


@contextlib.contextmanager
def _torch_threads_kept() -> Iterator[None]:
    """Restore torch's thread count on exit (the policy runs single-threaded)."""
    try:
        import torch  # noqa: PLC0415 - torch (the bc extra)
    except ImportError:
        yield
        return
    threads = torch.get_num_threads()
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def worker_init(config: RolloutConfig, parent: int) -> None:
    """Pool initializer: ignore Ctrl-C (the parent handles it), die with the parent."""
    global _WORKER
    prepare_worker(parent)
    try:
        import torch  # noqa: PLC0415 - torch (the bc extra)

        torch.set_num_threads(1)
    except ImportError:
        pass
    _WORKER = JobRunner(config)


def worker_run(job: Job) -> JobResult:
    """Pool task: run one job in this worker's runner."""
    assert _WORKER is not None
    return _WORKER.run(job)
