"""The height scan: terrain heights around the robot, sampled on a grid fixed in its heading frame.

A :class:`~locodata.format.models.ScanGrid` says where (x forward along the trunk's yaw, y
left, both from the trunk); each value is the ground height there minus the trunk height. The
sampling is one compiled loop over the grid (:func:`scan_heights`), reading the same terrain
function as the physics (:func:`~locodata.sim.kernels.ground_height_at`), so a scan of
``stairs:0.13`` shows each riser as a 0.13 m jump between neighbouring rows.

Example:
    >>> from locodata.format.features import DEFAULT_SCAN_GRID
    >>> from locodata.sim.terrains import make_terrain
    >>> scanner = HeightScanner(DEFAULT_SCAN_GRID, make_terrain("stairs:0.13"))
    >>> scan = scanner.scan(np.array([0.5, 0.0, 0.4]), np.array([1.0, 0.0, 0.0, 0.0]))
    >>> ahead = DEFAULT_SCAN_GRID.points().index((0.6, 0.0))   # x = 1.1 m: on the first tread
    >>> round(float(scan[ahead]), 3)
    -0.27
"""

from __future__ import annotations

import math

import numpy as np

from locodata.format.models import ScanGrid
from locodata.sim.kernels import ground_height_at, njit
from locodata.sim.terrains import Terrain


@njit
def scan_heights(code: int, tparams: np.ndarray, hf: np.ndarray, base: np.ndarray,
                 quat: np.ndarray, offsets: np.ndarray, out: np.ndarray) -> None:
    """``out[i]`` = ground height at heading-frame point ``offsets[i]`` minus ``base[2]``.

    The heading is the yaw of the trunk quaternion ``quat`` (w, x, y, z).
    """
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    c, s = math.cos(yaw), math.sin(yaw)
    for i in range(offsets.shape[0]):
        px, py = offsets[i, 0], offsets[i, 1]
        gx = base[0] + c * px - s * py
        gy = base[1] + s * px + c * py
        out[i] = ground_height_at(code, tparams, hf, gx, gy) - base[2]


class HeightScanner:
    """Samples one terrain on one grid (reused for every step of an env).

    Args:
        grid: where to sample.
        terrain: the terrain the robot walks on.
    """

    def __init__(self, grid: ScanGrid, terrain: Terrain) -> None:
        self.grid = grid
        self._offsets = np.asarray(grid.points(), np.float64).reshape(-1, 2)
        self._terrain_args = terrain.kernel_args()

    def scan(self, base_pos: np.ndarray, base_quat: np.ndarray) -> np.ndarray:
        """The scan (float32, ``grid.count`` values) for a trunk position and orientation."""
        out = np.empty(self.grid.count)
        scan_heights(*self._terrain_args, np.asarray(base_pos, np.float64),
                     np.asarray(base_quat, np.float64), self._offsets, out)
        return out.astype(np.float32)
