"""Expert data collection: robots × terrains × episodes into one locodata dataset.

Determinism: every episode's seed is derived from (``seed``, robot id, terrain, episode number),
and the parent process writes episodes in the fixed task order (robot, then terrain, then
episode), so the same arguments give the same arrays for any number of workers, and an
interrupted run that is resumed ends up identical to an uninterrupted one. Each finished
episode is committed durably, so Ctrl-C or a kill loses at most the episodes in flight.

Example:
    >>> from locodata.sim.collect import collect
    >>> summary = collect("/tmp/pool", robots="go1", terrains="flat", episodes=2,
    ...                   seconds=2.0)                                    # doctest: +SKIP
    >>> summary.episodes, summary.successes                               # doctest: +SKIP
    (2, 2)
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from locodata.errors import LocoDataError
from locodata.features import PRIVILEGED_FEATURE_NAMES
from locodata.models import Provenance, RobotSpec
from locodata.sim.kernels import FRAME_SLICES, FRAME_WIDTH
from locodata.sim.terrains import check_feasible, make_terrain
from locodata.terrain import TerrainSpec, parse_terrains

DEFAULT_NOISE = 0.2
BACKENDS = ("local", "ray")
RECORDED_FEATURES = ["action_applied", *PRIVILEGED_FEATURE_NAMES]
OBS_FEATURES = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")


class CollectError(LocoDataError):
    """Bad collection arguments or an output that cannot be written or resumed."""


@dataclass(frozen=True)
class CollectConfig:
    """Everything that determines a collection run's data (stored in the manifest)."""

    robots: tuple[RobotSpec, ...]
    terrains: tuple[str, ...]
    episodes: int
    seconds: float
    expert: str = "auto"
    seed: int = 0
    noise: float = DEFAULT_NOISE
    pushes: bool = False
    successful_only: bool = False
    command_vx: tuple[float, float] = (1.0, 1.0)

    def fingerprint(self) -> dict[str, Any]:
        """The JSON-serialisable parameters a resumed run must match."""
        return {
            "robots": [r.id for r in self.robots],
            "terrains": list(self.terrains),
            "episodes": self.episodes,
            "seconds": self.seconds,
            "expert": self.expert,
            "seed": self.seed,
            "noise": self.noise,
            "pushes": self.pushes,
            "successful_only": self.successful_only,
            "command_vx": list(self.command_vx),
        }


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run: its position in the run's fixed order and its seed."""

    index: int
    robot: int
    terrain: str
    number: int
    seed: int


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


@dataclass
class CellSummary:
    """Counts for one robot × terrain cell."""

    robot_id: str
    terrain: str
    episodes: int = 0
    successes: int = 0
    falls: int = 0
    written: int = 0
    frames: int = 0
    speed_sum: float = 0.0

    @property
    def mean_speed(self) -> float:
        return self.speed_sum / max(self.episodes, 1)


@dataclass
class CollectSummary:
    """What a run did (only this invocation's episodes; ``skipped`` were done before)."""

    out: str
    total: int
    skipped: int = 0
    cells: dict[tuple[str, str], CellSummary] = field(default_factory=dict)
    elapsed: float = 0.0
    sim_steps: int = 0
    interrupted: bool = False

    @property
    def episodes(self) -> int:
        return sum(c.episodes for c in self.cells.values())

    @property
    def successes(self) -> int:
        return sum(c.successes for c in self.cells.values())

    @property
    def written(self) -> int:
        return sum(c.written for c in self.cells.values())

    def add(self, result: EpisodeResult, written: bool) -> None:
        key = (result.robot_id, result.terrain)
        cell = self.cells.setdefault(key, CellSummary(*key))
        cell.episodes += 1
        cell.successes += int(result.success)
        cell.falls += int(result.termination == "fall")
        cell.written += int(written)
        cell.frames += result.length if written else 0
        cell.speed_sum += result.mean_velocity[0]
        self.sim_steps += result.sim_steps

    def rows(self) -> list[dict[str, Any]]:
        """One dict per cell (robot, terrain, episodes, success_rate, falls, mean_vx, frames)."""
        return [
            {"robot": c.robot_id, "terrain": c.terrain, "episodes": c.episodes,
             "success_rate": c.successes / max(c.episodes, 1), "falls": c.falls,
             "mean_vx": round(c.mean_speed, 3), "written": c.written, "frames": c.frames}
            for c in self.cells.values()
        ]


def episode_seed(seed: int, robot_id: str, terrain: str, number: int) -> int:
    """The seed of one episode, independent of the other robots and terrains of the run."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(robot_id.encode()),
                                 zlib.crc32(terrain.encode()), int(number)])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def plan_tasks(config: CollectConfig) -> list[EpisodeTask]:
    """All episodes of a run in their fixed order: robot, then terrain, then episode."""
    tasks = []
    for r_i, robot in enumerate(config.robots):
        for terrain in config.terrains:
            for k in range(config.episodes):
                tasks.append(EpisodeTask(len(tasks), r_i, terrain, k,
                                         episode_seed(config.seed, robot.id, terrain, k)))
    return tasks


# ------------------------------------------------------------------------------- episodes
class EpisodeRunner:
    """Runs episodes in one process, keeping one env and expert per robot × terrain."""

    def __init__(self, config: CollectConfig) -> None:
        self.config = config
        self._cache: dict[tuple[int, str], tuple[Any, Any]] = {}

    def _env_expert(self, task: EpisodeTask):
        from locodata.sim.env import LocoEnv
        from locodata.sim.experts import make_expert

        key = (task.robot, task.terrain)
        if key not in self._cache:
            cfg = self.config
            robot = cfg.robots[task.robot]
            env = LocoEnv(robot, task.terrain, command=(cfg.command_vx[0], 0.0, 0.0),
                          episode_seconds=cfg.seconds, action_noise=cfg.noise,
                          pushes=cfg.pushes)
            expert = make_expert(cfg.expert, robot, env.terrain)
            self._cache[key] = (env, expert)
        return self._cache[key]

    def run(self, task: EpisodeTask) -> EpisodeResult:
        """Run one episode and return its arrays (observation at t, action taken at t)."""
        env, expert = self._env_expert(task)
        cfg = self.config
        lo, hi = cfg.command_vx
        vx = lo if hi <= lo else float(np.random.default_rng([task.seed, 0xC0]).uniform(lo, hi))
        command = (vx, 0.0, 0.0)
        started = time.perf_counter()
        obs, info = env.reset(seed=task.seed, options={"command": command})
        expert.reset(env.robot, env.terrain, seed=task.seed)
        n = env.max_steps
        frames = np.empty((n, FRAME_WIDTH), np.float32)
        actions = np.empty((n, 12), np.float32)
        applied = np.empty((n, 12), np.float32)
        priv = info["privileged"]
        t = 0
        while True:
            action = expert.act(obs, priv)
            frames[t] = env.last_frame
            actions[t] = action
            obs, _, terminated, truncated, info = env.step(action)
            applied[t] = info["action_applied"]
            priv = info["privileged"]
            t += 1
            if terminated or truncated:
                break
        arrays = {k: frames[:t, FRAME_SLICES[k]]
                  for k in (*OBS_FEATURES, *PRIVILEGED_FEATURE_NAMES)}
        arrays["action"] = actions[:t]
        arrays["action_applied"] = applied[:t]
        return EpisodeResult(
            task=task, robot_id=env.robot.id, terrain=task.terrain, expert=expert.name,
            command=command, arrays=arrays, success=bool(env.success),
            termination=str(env.termination), perturbation=env.perturbation,
            mean_velocity=[round(float(v), 4) for v in env.mean_velocity],
            expert_params=expert.describe(), sim_steps=t * env.decimation,
            seconds=time.perf_counter() - started,
        )


_WORKER: EpisodeRunner | None = None


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(config: CollectConfig, parent: int) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    _WORKER = EpisodeRunner(config)


def _worker_run(task: EpisodeTask) -> EpisodeResult:
    assert _WORKER is not None
    return _WORKER.run(task)


@contextlib.contextmanager
def _results(config: CollectConfig, tasks: list[EpisodeTask],
             workers: int) -> Iterator[Iterator[EpisodeResult]]:
    if workers <= 1 or len(tasks) <= 1:
        runner = EpisodeRunner(config)
        yield (runner.run(t) for t in tasks)
        return
    import multiprocessing as mp

    # fork on Linux (no re-import of __main__, works from notebooks and stdin); spawn elsewhere.
    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    pool = ctx.Pool(min(workers, len(tasks)), initializer=_worker_init,
                    initargs=(config, os.getpid()))
    try:
        yield pool.imap(_worker_run, tasks, chunksize=1)
        pool.close()
    finally:
        pool.terminate()
        pool.join()


# --------------------------------------------------------------------------------- checks
def _parse_command(command_vx: float | str | Sequence[float]) -> tuple[float, float]:
    if isinstance(command_vx, str):
        parts = command_vx.split(":")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise CollectError(f"bad --command-vx '{command_vx}': use V or LO:HI") from None
    elif isinstance(command_vx, int | float):
        values = [float(command_vx)]
    else:
        values = [float(v) for v in command_vx]
    if len(values) == 1:
        values = values * 2
    if len(values) != 2 or not all(np.isfinite(values)) or values[0] > values[1]:
        raise CollectError(f"bad command_vx {command_vx}: one speed or LO:HI with LO <= HI")
    return values[0], values[1]


def make_config(
    robots: str | Sequence[str | RobotSpec],
    terrains: str | Sequence[str | TerrainSpec],
    *,
    episodes: int,
    seconds: float,
    expert: str = "auto",
    seed: int = 0,
    noise: float = DEFAULT_NOISE,
    pushes: bool = False,
    successful_only: bool = False,
    command_vx: float | str | Sequence[float] = 1.0,
) -> CollectConfig:
    """Validate the arguments (robots, terrains, feasibility, experts, models) up front.

    Raises:
        LocoDataError: one line naming what is wrong; nothing has been written.
    """
    from locodata import robots as registry
    from locodata.sim.experts import make_expert
    from locodata.sim.model import build_model

    if isinstance(robots, str):
        specs = registry.resolve(robots)
    else:
        specs = [r if isinstance(r, RobotSpec) else registry.get(r) for r in robots]
    if isinstance(terrains, str):
        terrain_specs = parse_terrains(terrains)
    else:
        terrain_specs = [t if isinstance(t, TerrainSpec) else TerrainSpec.parse(t)
                         for t in terrains]
    if not specs or not terrain_specs:
        raise CollectError("collect needs at least one robot and one terrain")
    if int(episodes) < 1:
        raise CollectError(f"episodes must be at least 1, got {episodes}")
    if not seconds > 0:
        raise CollectError(f"seconds must be positive, got {seconds}")
    if not noise >= 0:
        raise CollectError(f"noise must be >= 0, got {noise}")
    names = [str(t) for t in dict.fromkeys(str(t) for t in terrain_specs)]
    for robot in specs:
        build_model(robot, "flat")
        for name in names:
            terrain = make_terrain(name)
            check_feasible(terrain, robot)
            make_expert(expert, robot, terrain)
    return CollectConfig(
        robots=tuple(specs), terrains=tuple(names), episodes=int(episodes),
        seconds=float(seconds), expert=expert, seed=int(seed), noise=float(noise),
        pushes=bool(pushes), successful_only=bool(successful_only),
        command_vx=_parse_command(command_vx),
    )


def _done_tasks(out: Path, config: CollectConfig) -> int:
    """How many tasks (a prefix of the run's order) an interrupted run already finished."""
    import json

    from locodata.reader import open_dataset

    ds = open_dataset(out)
    stored = (ds.manifest.extra or {}).get("collect")
    if stored is None:
        raise CollectError(f"{out}: not a dataset written by locodata collect; cannot resume")
    wanted = config.fingerprint()
    diff = [k for k in wanted if stored.get(k) != wanted[k]]
    if diff:
        raise CollectError(
            f"{out}: --resume with different parameters ({', '.join(diff)}) than the stored run"
        )
    tasks = [json.loads(e).get("task", -1) for e in ds.episodes["extra"].to_pylist()]
    return max(tasks, default=-1) + 1


# -------------------------------------------------------------------------------- collect
ProgressFn = Callable[[CollectSummary, EpisodeResult], None]


def collect(
    out: str | os.PathLike,
    robots: str | Sequence[str | RobotSpec],
    terrains: str | Sequence[str | TerrainSpec],
    *,
    episodes: int = 10,
    seconds: float = 20.0,
    expert: str = "auto",
    workers: int = 1,
    seed: int = 0,
    resume: bool = False,
    noise: float = DEFAULT_NOISE,
    pushes: bool = False,
    successful_only: bool = False,
    command_vx: float | str | Sequence[float] = 1.0,
    progress: ProgressFn | None = None,
    backend: str = "local",
    address: str | None = None,
    ray_options: dict[str, Any] | None = None,
) -> CollectSummary:
    """Collect expert episodes into a locodata dataset at ``out``.

    Args:
        out: dataset directory (must not hold a dataset unless ``resume``).
        robots: ids / ``all`` / ``training`` / ``random:<n>`` (string) or a list.
        terrains: ``flat,stairs:0.13,slope:25,...`` or a list.
        episodes: episodes per robot × terrain.
        seconds: episode time limit.
        expert: ``auto``, ``trot``, ``stairs``, ``onnx:PATH``, ``torchscript:PATH``.
        workers: worker processes (results do not depend on it).
        seed: run seed.
        resume: continue an interrupted run with the same parameters.
        noise: DART noise std on the applied action (the clean label is stored as
            ``action``, the applied one as ``action_applied``); 0 disables it.
        pushes: random trunk pushes (recorded in each episode's ``perturbation``).
        successful_only: write only successful episodes (failures are counted, not stored).
        command_vx: forward command, one speed or ``LO:HI`` drawn per episode.
        progress: called after every finished episode with (summary so far, result).
        backend: ``local`` (``workers`` processes on this machine) or ``ray`` (Ray tasks on a
            cluster, see :mod:`locodata.sim.collect_ray`); the data does not depend on it.
        address: Ray cluster address (``auto``, ``HOST:PORT``, ``ray://...``); ``ray`` only.
        ray_options: :class:`~locodata.sim.collect_ray.RaySession` options (``max_retries``,
            ``max_in_flight``, ``cpus_per_task``, ``runtime_env``).

    Raises:
        LocoDataError: bad arguments (nothing written), or a resume that does not match.
        KeyboardInterrupt: after committing every finished episode (resume completes it).
    """
    from locodata.writer import DatasetWriter

    if backend not in BACKENDS:
        raise CollectError(f"unknown backend '{backend}' (one of {', '.join(BACKENDS)})")
    if backend != "ray" and (address is not None or ray_options):
        raise CollectError("a Ray address or Ray options need backend 'ray' (--backend ray)")
    if backend == "ray":  # a missing extra or bad options: before anything is written
        from locodata.sim.collect_ray import check_options

        check_options(address, **(ray_options or {}))
    config = make_config(robots, terrains, episodes=episodes, seconds=seconds, expert=expert,
                         seed=seed, noise=noise, pushes=pushes,
                         successful_only=successful_only, command_vx=command_vx)
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise CollectError(f"{root}: exists and is not a directory")
    if (root / "locodata.json").exists() and not resume:
        raise CollectError(f"{root}: holds a dataset already (use --resume or another --out)")
    run_lock = _lock_run(root)  # released when this process ends or the run returns
    has_dataset = (root / "locodata.json").exists()
    if has_dataset and not resume:
        os.close(run_lock)
        raise CollectError(f"{root}: holds a dataset already (use --resume or another --out)")
    tasks = plan_tasks(config)
    session = None
    try:
        done = _done_tasks(root, config) if has_dataset else 0
        todo = tasks[done:]
        summary = CollectSummary(out=str(root), total=len(tasks), skipped=done)
        params = config.fingerprint()
        started = time.perf_counter()
        session = _ray_session(address, ray_options) if backend == "ray" else None  # first
        writer = DatasetWriter(
            root, fps=50.0, robots=list(config.robots), features=RECORDED_FEATURES,
            mode="append" if has_dataset else "create",
            provenance=Provenance(tool="locodata collect", parameters=params),
            extra={"collect": params},
            description=f"Expert demonstrations collected with locodata collect ({expert}).",
        )
    except BaseException:
        if session is not None:
            session.close()
        os.close(run_lock)
        raise
    previous = _install_sigterm()
    try:
        source = session.results(config, todo) if session else _results(config, todo, workers)
        with writer, source as results:
            for result in results:
                keep = result.success or not config.successful_only
                if keep:
                    _write(writer, result, config)
                summary.add(result, keep)
                summary.elapsed = time.perf_counter() - started
                if progress is not None:
                    progress(summary, result)
    except KeyboardInterrupt:
        summary.interrupted = True
        raise
    finally:
        _restore_sigterm(previous)
        if session is not None:
            session.close()
        os.close(run_lock)
        summary.elapsed = time.perf_counter() - started
    return summary


RUN_LOCK_NAME = ".locodata-collect.lock"


def _lock_run(root: Path) -> int:
    """Hold an exclusive lock on ``root`` for one run: a second collector on the same folder
    would plan the same episodes again and duplicate them. Returns the lock's descriptor."""
    import fcntl

    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root / RUN_LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise CollectError(f"{root}: another locodata collect is writing here; let it finish"
                           " (then --resume if it was interrupted) or use another --out") from None
    return fd


def _ray_session(address: str | None, options: dict[str, Any] | None):
    from locodata.sim.collect_ray import RaySession

    return RaySession(address, **(options or {}))


def _write(writer, result: EpisodeResult, config: CollectConfig) -> None:
    writer.begin_episode(
        robot_id=result.robot_id, terrain=result.terrain, expert=result.expert,
        command=result.command, seed=result.task.seed, perturbation=result.perturbation,
        extra={"task": result.task.index, "episode_number": result.task.number,
               "collect_seed": config.seed, "mean_velocity": result.mean_velocity,
               "expert_params": result.expert_params},
    )
    writer.add_steps(**result.arrays)
    writer.end_episode(success=result.success, termination=result.termination)


def _raise_interrupt(signum, frame):  # noqa: ARG001 - signal handler signature
    raise KeyboardInterrupt


def _install_sigterm():
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _raise_interrupt)


def _restore_sigterm(previous) -> None:
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


def summary_dict(summary: CollectSummary) -> dict[str, Any]:
    """A JSON-serialisable view of a summary."""
    d = asdict(summary)
    d["cells"] = summary.rows()
    d.update(episodes=summary.episodes, successes=summary.successes, written=summary.written)
    return d
