"""Running one expert episode, with rewinds for experts that search inside the episode.

Every runner in locodata (``locodata collect``, ``locodata eval --policy expert``, the stair
benchmark) drives an expert through :func:`run_expert_episode`. For an ordinary expert that is
the plain loop ``act → step`` until the episode ends. An expert that searches (one whose
:meth:`~locodata.experts.base.Expert.bind_episode` accepts the :class:`EpisodeControl`)
may, while acting, set checkpoints and ask to go back to one: the runner restores the env
bit-exactly (:meth:`~locodata.sim.env.LocoEnv.snapshot`), drops what it recorded after the
checkpoint, and asks the expert to act again from there. The episode that remains is one
continuous trajectory: each recorded action was applied in the recorded state, so replaying
the applied actions from the reset reproduces it. The steps of the branches given up cost
time but are not part of the episode.

Example:
    >>> from locodata.sim import LocoEnv
    >>> from locodata.experts import make_expert
    >>> env = LocoEnv("go1", "flat", command=(0.5, 0, 0), episode_seconds=0.5)
    >>> expert = make_expert("trot", env.robot, env.terrain)
    >>> obs, info = env.reset(seed=0)
    >>> expert.reset(env.robot, env.terrain, seed=0)
    >>> steps = []
    >>> class Count(EpisodeRecorder):
    ...     def step(self, action):
    ...         obs, _, terminated, truncated, info = env.step(action)
    ...         steps.append(1)
    ...         return obs, info["privileged"], terminated or truncated
    >>> run_expert_episode(env, expert, obs, info["privileged"], Count())
    >>> len(steps)
    25
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from locodata.experts.base import Expert
    from locodata.sim.env import EnvSnapshot, LocoEnv

Observation = dict[str, np.ndarray]


class EpisodeRecorder:
    """What a runner does with each step, and how it forgets steps after a rewind.

    :meth:`step` applies the action to the env, records what the runner keeps and returns
    ``(observation, privileged, done)``. :meth:`mark` returns whatever the runner needs to go
    back to the current step later; :meth:`rewind` goes back to such a mark. Runners that never
    drive searching experts need only :meth:`step`.
    """

    def step(self, action: np.ndarray) -> tuple[Observation, Observation, bool]:
        raise NotImplementedError

    def mark(self) -> Any:
        return None

    def rewind(self, mark: Any) -> None:
        """Forget everything recorded after ``mark``."""


@dataclass
class _Checkpoint:
    snapshot: EnvSnapshot
    mark: Any


@dataclass
class EpisodeControl:
    """Checkpoints of the running episode, handed to a searching expert.

    The expert calls :meth:`checkpoint` during :meth:`~locodata.experts.base.Expert.act`
    (before the env applies that step's action) and :meth:`rewind` to ask for a return to a
    checkpoint; :meth:`release` forgets one it no longer needs.

    Attributes:
        env: the episode's env (read-only for the expert: contacts, the model).
        rewinds: rewinds done so far in this episode.
        steps_given_up: control steps simulated in branches that were given up.
    """

    env: LocoEnv
    recorder: EpisodeRecorder
    rewinds: int = 0
    steps_given_up: int = 0
    _checkpoints: dict[int, _Checkpoint] = field(default_factory=dict)
    _next: int = 0
    _pending: int | None = None

    def checkpoint(self) -> int:
        """Remember the episode as it is now; returns the checkpoint's id."""
        token = self._next
        self._next += 1
        self._checkpoints[token] = _Checkpoint(self.env.snapshot(), self.recorder.mark())
        return token

    def rewind(self, token: int) -> None:
        """Ask to continue from checkpoint ``token`` (done when the current act returns, or
        when the episode would end)."""
        if token not in self._checkpoints:
            raise KeyError(f"no checkpoint {token}")
        self._pending = token

    def release(self, token: int) -> None:
        """Forget checkpoint ``token``."""
        self._checkpoints.pop(token, None)

    def steps_since(self, token: int) -> int:
        """Control steps simulated since checkpoint ``token``."""
        return self.env.steps - self._checkpoints[token].snapshot.steps

    @property
    def checkpoints_made(self) -> int:
        """Checkpoints set so far in this episode."""
        return self._next

    @property
    def pending(self) -> bool:
        return self._pending is not None

    def _do_rewind(self) -> tuple[Observation, Observation]:
        token, self._pending = self._pending, None
        cp = self._checkpoints[token]
        for newer in [k for k in self._checkpoints if k > token]:
            del self._checkpoints[newer]
        self.steps_given_up += self.steps_since(token)
        self.rewinds += 1
        self.env.restore(cp.snapshot)
        self.recorder.rewind(cp.mark)
        return self.env.observation()


def run_expert_episode(env: LocoEnv, expert: Expert, observation: Observation,
                       privileged: Observation, recorder: EpisodeRecorder) -> EpisodeControl | None:
    """Drive ``expert`` from the reset state until the episode ends.

    Returns the episode's :class:`EpisodeControl` when the expert searched (its ``rewinds``
    and ``steps_given_up`` say what the search cost), else None.
    """
    control = EpisodeControl(env, recorder)
    if not expert.bind_episode(control):
        done = False
        while not done:
            observation, privileged, done = recorder.step(expert.act(observation, privileged))
        return None
    try:
        while True:
            action = expert.act(observation, privileged)
            if control.pending:
                observation, privileged = control._do_rewind()
                continue
            observation, privileged, done = recorder.step(action)
            if done:
                expert.episode_ending(env.termination)
                if not control.pending:
                    return control
                observation, privileged = control._do_rewind()
    finally:
        expert.bind_episode(None)
