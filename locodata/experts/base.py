"""The Expert interface every built-in and external expert implements.

An expert acts at the control rate (50 Hz): each :meth:`Expert.act` returns the action for the
next 20 ms hold, in the format's convention ``(q_target - q_default) / action_scale``. It may
read the privileged signals (``LocoEnv`` passes them in ``info["privileged"]``) and the terrain
(``Terrain.ground_height``), which a student policy never sees.

Example:
    >>> from locodata.sim import LocoEnv
    >>> from locodata.experts import make_expert
    >>> env = LocoEnv("go1", "flat", command=(0.5, 0, 0), episode_seconds=1.0)
    >>> expert = make_expert("trot", env.robot, env.terrain)
    >>> obs, info = env.reset(seed=3)
    >>> expert.reset(env.robot, env.terrain, seed=3)
    >>> action = expert.act(obs, info["privileged"])
    >>> obs, r, term, trunc, info = env.step(action)
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any

import numpy as np

from locodata.errors import LocoDataError
from locodata.format.models import RobotSpec
from locodata.sim.terrains import Terrain

if TYPE_CHECKING:
    from locodata.experts.episode_control import EpisodeControl

#: DART noise std (on the applied action) for an expert that declares none of its own: the
#: reference pipeline's value (also used by policy-file experts).
DEFAULT_DART_NOISE = 0.2


class ExpertError(LocoDataError):
    """An unknown expert, an expert unavailable for a terrain, or a bad policy file."""


class Expert(ABC):
    """Maps (observation, privileged) to an action at 50 Hz.

    Subclasses set ``name`` (stored in the episodes table's ``expert`` column), may set
    ``default_noise`` (the DART noise std ``locodata collect`` uses with this expert unless
    ``--noise`` is given: how much exploration noise the expert still recovers from) and may
    override :meth:`describe` to record their parameters in the dataset's provenance.
    ``command_range`` (m/s), where set, is the forward speed range the expert follows:
    ``locodata collect`` clamps each episode's commanded speed into it, so the command
    recorded with the data is the one that was followed. ``mode``, where set, names a variant
    of the expert chosen by the terrain (the trot's ``"stairs"`` mode); ``locodata collect``
    stores it per robot and terrain, so a resumed run never switches variant halfway.
    """

    name: str = "expert"
    default_noise: float = DEFAULT_DART_NOISE
    command_range: tuple[float, float] | None = None
    mode: str = ""

    def followed_command(self, vx: float) -> float:
        """The forward command this expert follows when ``vx`` is asked for."""
        if self.command_range is None:
            return float(vx)
        lo, hi = self.command_range
        return float(min(max(vx, lo), hi))

    @abstractmethod
    def reset(self, robot: RobotSpec, terrain: Terrain, seed: int | None = None) -> None:
        """Prepare for a new episode (the seed may randomise e.g. the initial gait phase)."""

    @abstractmethod
    def act(self, observation: dict[str, np.ndarray],
            privileged: dict[str, np.ndarray]) -> np.ndarray:
        """The action (12 floats) to hold for the next 20 ms."""

    def describe(self) -> dict[str, Any]:
        """Parameters worth recording with the data (JSON-serialisable)."""
        return {"name": self.name}

    @property
    def searches(self) -> bool:
        """Whether this expert rewinds its episodes (:meth:`bind_episode`): such an expert acts
        only from states it reached itself, so it cannot label the states a student visits."""
        return False

    def bind_episode(self, control: EpisodeControl | None) -> bool:
        """Offered by the runner before an episode (and ``None`` after it): an expert that
        searches inside the episode keeps ``control`` and returns True; it may then set
        checkpoints and rewind to them (:mod:`locodata.experts.episode_control`). The default
        does not search."""
        return False

    def episode_ending(self, termination: str | None) -> None:
        """Called, for a searching expert, when the episode would end (``fall``, ``success``,
        ``time_limit``); it may still rewind through its control."""
        return None
