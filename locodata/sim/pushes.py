"""Random trunk pushes: when, for how long and how hard an episode's trunk is pushed.

Example:
    >>> import numpy as np
    >>> schedule = PushConfig().schedule(np.random.default_rng(0), episode_seconds=10.0,
    ...                                  mass=12.0, control_dt=0.02)
    >>> [(start, steps) for start, steps, _ in schedule][:2]
    [(164, 5), (265, 5)]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PushConfig:
    """Random trunk pushes: a horizontal force held ``duration`` s every ``interval`` s.

    The force gives the trunk a velocity change drawn from ``delta_v`` (m/s) in a random
    horizontal direction (force = mass · Δv / duration).
    """

    interval: tuple[float, float] = (2.0, 4.0)
    delta_v: tuple[float, float] = (0.2, 0.5)
    duration: float = 0.1

    def schedule(self, rng: np.random.Generator, *, episode_seconds: float, mass: float,
                 control_dt: float) -> list[tuple[int, int, np.ndarray]]:
        """The episode's pushes: (first control step, steps held, world force in N) each."""
        out = []
        t = float(rng.uniform(*self.interval))
        steps = max(1, int(round(self.duration / control_dt)))
        while t < episode_seconds:
            angle = float(rng.uniform(-math.pi, math.pi))
            dv = float(rng.uniform(*self.delta_v))
            magnitude = mass * dv / (steps * control_dt)
            force = np.array([magnitude * math.cos(angle), magnitude * math.sin(angle), 0.0])
            out.append((int(round(t / control_dt)), steps, force))
            t += float(rng.uniform(*self.interval))
        return out
