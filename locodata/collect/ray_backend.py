"""The Ray backend of ``locodata collect``: episodes as Ray tasks across a cluster.

Every episode of the run's fixed order is one Ray task (1 CPU by default) that runs it with the
same :class:`~locodata.collect.runner.EpisodeRunner` the local backend uses (one env and
expert per robot × terrain, kept by each Ray worker process) and returns its arrays. The driver
commits the episodes into the one output dataset **in task order**, each durably as it arrives,
so the dataset is identical to the local backend's for the same arguments and an interrupted or
failed run resumes like a local one (``--resume``). Workers never touch the output: the
cluster needs no shared file system, and a lost worker loses nothing that was committed.

Failures: a task whose worker dies (crash, OOM kill, lost node) or that raises is retried up
to ``max_retries`` times by Ray; an invalid input (a :class:`~locodata.errors.LocoDataError`,
deterministic) is not retried. A task that still fails stops the run with one line naming the
episode after the episodes before it are committed.

At most ``max_in_flight`` episodes (default twice the cluster's CPUs) are submitted or waiting
to be committed at a time, which bounds the driver's and the object store's memory.

Example:
    >>> from locodata.collect.collection import collect
    >>> collect("pool/", "go1,b2", "flat", episodes=100, seconds=20, backend="ray",
    ...         address="auto", ray_options={"max_retries": 5})        # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import logging
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from locodata.collect.config import CollectConfig, CollectError, EpisodeTask
from locodata.collect.runner import EpisodeResult, EpisodeRunner
from locodata.errors import LocoDataError, require

DEFAULT_MAX_RETRIES = 3


@dataclass(frozen=True)
class EpisodeFailure:
    """A task's deterministic failure (returned, not raised, so Ray does not retry it)."""

    message: str


# one runner per Ray worker process, for the run (token) it last served
_RUNNERS: dict[str, EpisodeRunner] = {}


def run_episode(run: tuple[str, CollectConfig],
                task: EpisodeTask) -> EpisodeResult | EpisodeFailure:
    """The Ray task: one episode of run ``run = (token, config)`` in this worker process."""
    token, config = run
    runner = _RUNNERS.get(token)
    if runner is None:
        _RUNNERS.clear()
        runner = _RUNNERS[token] = EpisodeRunner(config)
    try:
        return runner.run(task)
    except LocoDataError as exc:
        return EpisodeFailure(str(exc))


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _describe(task: EpisodeTask, config: CollectConfig) -> str:
    robot = config.robots[task.robot].id
    return f"episode {task.index} ({robot}, {task.terrain}, #{task.number}, seed {task.seed})"


def check_options(address: str | None = None, *, max_retries: int = DEFAULT_MAX_RETRIES,
                  max_in_flight: int | None = None, cpus_per_task: float = 1.0,
                  runtime_env: Mapping[str, Any] | None = None) -> Any:
    """Check :class:`RaySession`'s arguments without connecting; returns the ray module.

    Raises:
        MissingExtraError: ray is not installed.
        CollectError: a bad option, or an address while Ray is already initialised here.
    """
    if int(max_retries) < 0:
        raise CollectError(f"ray: max_retries must be >= 0, got {max_retries}")
    if max_in_flight is not None and int(max_in_flight) < 1:
        raise CollectError(f"ray: max_in_flight must be >= 1, got {max_in_flight}")
    if not cpus_per_task > 0:
        raise CollectError(f"ray: cpus_per_task must be positive, got {cpus_per_task}")
    ray = require("ray", "ray")
    if ray.is_initialized() and (address is not None or runtime_env is not None):
        raise CollectError("ray: already initialised in this process; pass no address or"
                           " runtime_env, or call ray.shutdown() first")
    return ray


class RaySession:
    """A connection to a Ray cluster for one collect run (connects on construction).

    Args:
        address: the cluster (``auto``, ``HOST:PORT``, ``ray://HOST:10001``); None: the one
            ``RAY_ADDRESS`` names, else a new local instance. When Ray is already initialised
            in this process it is used as is (and giving an address is an error).
        max_retries: Ray retries of a failed task (worker death or an exception).
        max_in_flight: episodes submitted or awaiting commit at once (default 2 × CPUs).
        cpus_per_task: CPUs Ray reserves per episode.
        runtime_env: Ray runtime environment for the job (e.g. ``worker_process_setup_hook``
            to register custom experts on every worker, ``env_vars``, ``pip``).

    Raises:
        MissingExtraError: ray is not installed (``pip install 'locodata[ray]'``).
        CollectError: bad options, or the cluster cannot be started or reached.
    """

    def __init__(
        self,
        address: str | None = None,
        *,
        max_retries: int = DEFAULT_MAX_RETRIES,
        max_in_flight: int | None = None,
        cpus_per_task: float = 1.0,
        runtime_env: Mapping[str, Any] | None = None,
    ) -> None:
        self.ray = check_options(address, max_retries=max_retries, max_in_flight=max_in_flight,
                                 cpus_per_task=cpus_per_task, runtime_env=runtime_env)
        self.max_retries = int(max_retries)
        self.max_in_flight = None if max_in_flight is None else int(max_in_flight)
        self.cpus_per_task = float(cpus_per_task)
        self._owns = False
        if self.ray.is_initialized():
            return
        try:
            self.ray.init(address=address, runtime_env=dict(runtime_env or {}) or None,
                          logging_level=logging.WARNING)
        except Exception as exc:  # ray raises ConnectionError, ValueError, RuntimeError...
            where = f"the cluster at '{address}'" if address else "a local Ray instance"
            raise CollectError(f"ray: cannot start or reach {where}: {_first_line(exc)}") from None
        self._owns = True

    def close(self) -> None:
        """Disconnect, and stop the local Ray instance if this object started it."""
        if self._owns and self.ray.is_initialized():
            self.ray.shutdown()
        self._owns = False

    def window(self) -> int:
        """How many episodes may be in flight or awaiting commit at once."""
        if self.max_in_flight is not None:
            return self.max_in_flight
        cpus = float(self.ray.cluster_resources().get("CPU", 1.0))
        return max(2, int(2 * cpus / self.cpus_per_task))

    @contextlib.contextmanager
    def results(self, config: CollectConfig,
                tasks: list[EpisodeTask]) -> Iterator[Iterator[EpisodeResult]]:
        """Yields the episodes of ``tasks`` in their order; cancels what is left on exit."""
        ray = self.ray
        remote = ray.remote(run_episode).options(
            num_cpus=self.cpus_per_task, max_retries=self.max_retries, retry_exceptions=True)
        run_ref = ray.put((uuid.uuid4().hex, config))
        pending: dict[Any, int] = {}  # object ref -> task position

        def stream() -> Iterator[EpisodeResult]:
            window = self.window()
            finished: dict[int, Any] = {}  # position -> EpisodeResult | exception
            submitted = 0
            for position in range(len(tasks)):
                while position not in finished:
                    while submitted < len(tasks) and len(pending) + len(finished) < window:
                        pending[remote.remote(run_ref, tasks[submitted])] = submitted
                        submitted += 1
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        finished[pending.pop(ref)] = self._fetch(ref)
                outcome = finished.pop(position)
                yield self._check(outcome, tasks[position], config)

        try:
            yield stream()
        finally:
            for ref in list(pending):
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            pending.clear()

    def _fetch(self, ref: Any) -> Any:
        """The task's value, or the Ray error it ended with (raised later, in order)."""
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayError as exc:
            return exc

    def _check(self, outcome: Any, task: EpisodeTask, config: CollectConfig) -> EpisodeResult:
        if isinstance(outcome, EpisodeResult):
            return outcome
        what = _describe(task, config)
        if isinstance(outcome, EpisodeFailure):
            raise CollectError(f"{what}: {outcome.message}")
        cause = getattr(outcome, "cause", None) or outcome
        raise CollectError(f"{what} failed after {self.max_retries + 1} attempt(s) on Ray:"
                           f" {type(cause).__name__}: {_first_line(cause)}")
