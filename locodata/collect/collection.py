"""Expert data collection: robots × terrains × episodes into one locodata dataset.

Determinism: every episode's seed is derived from (``seed``, robot id, terrain, episode number),
and the parent process writes episodes in the fixed task order (robot, then terrain, then
episode), so the same arguments give the same arrays for any number of workers, and an
interrupted run that is resumed ends up identical to an uninterrupted one. Each finished
episode is committed durably, so Ctrl-C or a kill loses at most the episodes in flight.

Example:
    >>> from locodata.collect.collection import collect
    >>> summary = collect("/tmp/pool", robots="go1", terrains="flat", episodes=2,
    ...                   seconds=2.0)                                    # doctest: +SKIP
    >>> summary.episodes, summary.successes                               # doctest: +SKIP
    (2, 2)

The configuration and episode order live in :mod:`locodata.collect.config`, the episode
runner and local worker pool in :mod:`locodata.collect.runner`, the run's counts in
:mod:`locodata.collect.summary`; their public names are re-exported here.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from locodata.collect.config import (
    CollectConfig,
    CollectError,
    ResumeMismatchError,
    plan_tasks,
)
from locodata.collect.ray_backend import RaySession, check_options
from locodata.collect.resume import mismatch_hint, stored_as_today
from locodata.collect.runner import (
    EpisodeResult,
    local_results,
)
from locodata.collect.summary import (
    CollectSummary,
)
from locodata.dataset.opener import open_dataset
from locodata.dataset.writer import DatasetWriter
from locodata.format.features import (
    OPTIONAL_FEATURES,
    PRIVILEGED_FEATURE_NAMES,
    height_scan_feature,
)
from locodata.format.files import MANIFEST_NAME
from locodata.format.models import FeatureSpec, Provenance, RobotSpec
from locodata.format.terrain import TerrainSpec
from locodata.sim.robot_model import simulator_record

BACKENDS = ("local", "ray")
RECORDED_FEATURES = ["action_applied", *PRIVILEGED_FEATURE_NAMES]


def recorded_features(config: CollectConfig) -> dict[str, FeatureSpec]:
    """The optional features a run records: applied actions and privileged signals always,
    ``driver`` with a student, ``height_scan`` (on the run's grid) when asked for."""
    out = {name: OPTIONAL_FEATURES[name] for name in RECORDED_FEATURES}
    if config.student:
        out["driver"] = OPTIONAL_FEATURES["driver"]
    if config.scan_grid is not None:
        out["height_scan"] = height_scan_feature(config.scan_grid)
    return out


def _done_tasks(out: Path, config: CollectConfig) -> int:
    """How many tasks (a prefix of the run's order) an interrupted run already finished."""


    ds = open_dataset(out)
    stored = (ds.manifest.extra or {}).get("collect")
    if stored is None:
        raise CollectError(f"{out}: not a dataset written by locodata collect; cannot resume")
    wanted = config.fingerprint()
    extras = [json.loads(e) for e in ds.episodes["extra"].to_pylist()]
    ran: dict[str, dict[str, Any]] = {}
    for robot, terrain, extra in zip(ds.robot_ids.tolist(), ds.episodes["terrain"].to_pylist(),
                                     extras, strict=True):
        if "expert_params" in extra:
            ran.setdefault(robot, {})[terrain] = extra["expert_params"]
    stored = stored_as_today(stored, config, ran)
    # runs stored before per-expert noise defaults have no noise_by_terrain: their one
    # explicit noise applied to every task, so matching "noise" matches it
    diff = [k for k in wanted if stored.get(k) != wanted[k]
            and not (k == "noise_by_terrain" and k not in stored)]
    if diff:
        raise ResumeMismatchError(
            f"{out}: --resume with different parameters ({', '.join(diff)}) than the stored"
            f" run{mismatch_hint(diff, stored)}", diff
        )
    tasks = [extra.get("task", -1) for extra in extras]
    return max(tasks, default=-1) + 1


# -------------------------------------------------------------------------------- collect
ProgressFn = Callable[[CollectSummary, EpisodeResult], None]


def collect(
    out: str | os.PathLike,
    robots: CollectConfig | str | Sequence[str | RobotSpec],
    terrains: str | Sequence[str | TerrainSpec] | None = None,
    *,
    episodes: int = 10,
    seconds: float = 20.0,
    expert: str = "auto",
    workers: int = 1,
    seed: int = 0,
    resume: bool = False,
    noise: float | None = None,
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
        robots: a :class:`~locodata.collect.config.CollectConfig` (then ``terrains`` and the
            data options below are its own), or ids / ``all`` / ``training`` /
            ``random:<n>`` (string) or a list, built into one with ``terrains`` and the
            options (:meth:`~locodata.collect.config.CollectConfig.build`).
        terrains: ``flat,stairs:0.13,slope:25,...`` or a list.
        episodes: episodes per robot × terrain.
        seconds: episode time limit.
        expert: ``auto``, ``trot``, ``stairs``, ``onnx:PATH``, ``torchscript:PATH``.
        workers: worker processes (results do not depend on it).
        seed: run seed.
        resume: continue an interrupted run with the same parameters.
        noise: DART noise std on the applied action (the clean label is stored as
            ``action``, the applied one as ``action_applied``) for every task; 0 disables it.
            ``None``: the ``default_noise`` of the expert each task runs (``auto`` resolves
            per robot and terrain: trot 0.2, its stairs mode on stairs 0.05, the stair crawl
            0.02; policy files 0.2). The sigma used is in each episode's
            ``perturbation["action_noise_std"]``.
        pushes: random trunk pushes (recorded in each episode's ``perturbation``).
        successful_only: write only successful episodes (failures are counted, not stored).
        command_vx: forward command, one speed or ``LO:HI`` drawn per episode; an expert with a
            ``command_range`` (the trot's stairs mode: 0.1–0.5 m/s; the crawl: 0.05 m/s) gets
            and records it clamped.
        progress: called after every finished episode with (summary so far, result).
        backend: ``local`` (``workers`` processes on this machine) or ``ray`` (Ray tasks on a
            cluster, see :mod:`locodata.collect.ray_backend`); the data does not depend on it.
        address: Ray cluster address (``auto``, ``HOST:PORT``, ``ray://...``); ``ray`` only.
        ray_options: :class:`~locodata.collect.ray_backend.RaySession` options (``max_retries``,
            ``max_in_flight``, ``cpus_per_task``, ``runtime_env``).

    Raises:
        LocoDataError: bad arguments (nothing written), or a resume that does not match.
        KeyboardInterrupt: after committing every finished episode (resume completes it).
    """

    if backend not in BACKENDS:
        raise CollectError(f"unknown backend '{backend}' (one of {', '.join(BACKENDS)})")
    if backend != "ray" and (address is not None or ray_options):
        raise CollectError("a Ray address or Ray options need backend 'ray' (--backend ray)")
    if backend == "ray":  # a missing extra or bad options: before anything is written

        check_options(address, **(ray_options or {}))
    if isinstance(robots, CollectConfig):
        if terrains is not None:
            raise CollectError("give terrains in the CollectConfig, not beside it")
        config = robots
    else:
        if terrains is None:
            raise CollectError("collect needs terrains (or a CollectConfig)")
        config = CollectConfig.build(robots, terrains, episodes=episodes, seconds=seconds,
                                     expert=expert, seed=seed, noise=noise, pushes=pushes,
                                     successful_only=successful_only, command_vx=command_vx)
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise CollectError(f"{root}: exists and is not a directory")
    if (root / MANIFEST_NAME).exists() and not resume:
        raise CollectError(f"{root}: holds a dataset already (use --resume or another --out)")
    run_lock = _lock_run(root)  # released when this process ends or the run returns
    has_dataset = (root / MANIFEST_NAME).exists()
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
            root, fps=50.0, robots=list(config.robots),
            features=recorded_features(config),
            mode="append" if has_dataset else "create",
            provenance=Provenance(tool="locodata collect", parameters=params,
                                  simulator=simulator_record()),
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
        source = session.results(config, todo) if session else local_results(
            config, todo, workers, close_in_workers=(run_lock,))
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

    return RaySession(address, **(options or {}))


def _write(writer, result: EpisodeResult, config: CollectConfig) -> None:
    writer.begin_episode(
        robot_id=result.robot_id, terrain=result.terrain, expert=result.expert,
        command=result.command, seed=result.task.seed, perturbation=result.perturbation,
        extra={"task": result.task.index, "episode_number": result.task.number,
               "collect_seed": config.seed, "mean_velocity": result.mean_velocity,
               "expert_params": result.expert_params,
               **({"student": config.student_record} if config.student else {})},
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
