"""Compiled terrain queries for foot placement: level footholds and averaged ground.

Used by the trot's stairs mode (:mod:`locodata.experts.trot.kernel`). The queries only
sample :func:`~locodata.sim.kernels.ground_height_at`, so they work on any terrain code; on
stairs they keep a foot off the nosing behind it and away from the riser ahead.

Example:
    >>> from locodata.sim.terrains import make_terrain
    >>> code, p, hf = make_terrain("stairs:0.1").kernel_args()
    >>> x = nearest_level_x(code, p, hf, 1.0, 0.0, 0.05, 0.05)   # x = 1.0 is a riser
    >>> abs(x - 1.0) > 0.04
    True
"""

from __future__ import annotations

import math

from locodata.sim.kernels import ground_height_at, njit

LEVEL_TOLERANCE = 0.005  # m: ground closer than this to the foothold's height counts as level
GRID = 0.01  # m: search step along x


@njit
def is_level(code, tparams, hf, x: float, y: float, back: float, front: float) -> bool:
    """Whether the ground is level (within 5 mm) over ``[x - back, x + front]`` at ``y``."""
    z = ground_height_at(code, tparams, hf, x, y)
    for j in range(9):
        xs = x - back + (back + front) * j / 8.0
        if abs(ground_height_at(code, tparams, hf, xs, y) - z) > LEVEL_TOLERANCE:
            return False
    return True


@njit
def nearest_level_x(code, tparams, hf, x: float, y: float, back: float, front: float,
                    search: float = 0.2) -> float:
    """The x nearest to ``x`` (1 cm grid, within ``search``) where :func:`is_level` holds.

    Ties go forward. Returns NaN when no level point is in range (a ramp).
    """
    steps = int(search / GRID + 0.5)
    for k in range(steps + 1):
        for sign in (1.0, -1.0):
            if k == 0 and sign < 0.0:
                continue
            xc = x + sign * GRID * k
            if is_level(code, tparams, hf, xc, y, back, front):
                return xc
    return math.nan


@njit
def level_band(code, tparams, hf, x: float, y: float, back: float, front: float,
               reach: float = 0.4) -> tuple[float, float]:
    """The interval of x around a level point ``x`` over which :func:`is_level` still holds."""
    lo = x
    while lo > x - reach and is_level(code, tparams, hf, lo - GRID, y, back, front):
        lo -= GRID
    hi = x
    while hi < x + reach and is_level(code, tparams, hf, hi + GRID, y, back, front):
        hi += GRID
    return lo, hi


@njit
def window_ground(code, tparams, hf, x: float, y: float, half: float) -> float:
    """Mean ground height over ``[x - half, x + half]`` at ``y`` (11 samples)."""
    acc = 0.0
    for j in range(11):
        acc += ground_height_at(code, tparams, hf, x - half + 2.0 * half * j / 10.0, y)
    return acc / 11.0

