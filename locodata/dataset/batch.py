"""The padded batch a :class:`~locodata.dataset.loader.Loader` yields, and the helpers that fill it.

Example:
    >>> import numpy as np
    >>> dst = np.zeros((2, 3), np.float32)
    >>> put_scaled(dst, np.ones((2, 3), np.float32), (np.full(3, 2.0, np.float32),
    ...                                               np.zeros(3, np.float32)))
    >>> dst[0].tolist()
    [2.0, 2.0, 2.0]
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from locodata.errors import require


@dataclass
class Batch:
    """One padded batch. Padding entries have ``mask == False`` and zero obs/action."""

    obs: np.ndarray  # [B, T, D] float32
    action: np.ndarray  # [B, T, A] float32
    mask: np.ndarray  # [B, T] bool
    is_first: np.ndarray  # [B, T] bool: frame 0 of an episode (reset recurrent state here)
    frame_index: np.ndarray  # [B, T] int64 (-1 on padding)
    lengths: np.ndarray  # [B] valid steps per row
    episode_index: np.ndarray  # [B] episode of the row's first valid step (-1 if none)
    robot_ids: np.ndarray  # [B] object: robot of the row's first valid step ("" if none)
    robot_index: np.ndarray  # [B, T] int64 index into loader.robot_list (-1 on padding)

    @property
    def num_frames(self) -> int:
        return int(self.mask.sum())

    def to_torch(self, device: Any = None) -> dict[str, Any]:
        """The arrays as torch tensors (imports torch lazily; ``robot_ids`` stays a list)."""

        torch = require("torch", "bc")
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if v.dtype == object else torch.from_numpy(v).to(device)
        return out

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def put_scaled(dst: np.ndarray, src: np.ndarray,
         norm: tuple[np.ndarray, np.ndarray] | None) -> None:
    """``dst = src`` or, normalising, ``dst = src * scale (+ shift where it is non-zero)``."""
    if norm is None:
        dst[...] = src
        return
    np.multiply(src, norm[0], out=dst)
    if norm[1].any():
        dst += norm[1]
