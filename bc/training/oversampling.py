"""Oversampling the rare decisive frames of stair data: windows in which a foot changes level.

On stairs the decisive event (the one high swing that crosses a riser) is rare: about 1 front
swing in 36 of a stair pool crosses a riser. With ``sampling="windows"`` and
``oversample_level_changes=k``, a window whose trained frames contain a *level change* (a
frame where some foot's ground height differs from the previous frame's by more than
:data:`LEVEL_STEP`: the foot passed over a riser) is drawn ``k`` times as often as one
without; ``k = 1`` is plain sampling. The marks come from the stored ``foot_ground_height``
(privileged: it chooses which frames to train on, it is never an input).

Example:
    >>> import numpy as np
    >>> heights = np.array([[0, 0, 0, 0], [0, 0, 0, 0], [0.13, 0, 0, 0], [0.13, 0, 0, 0]])
    >>> level_changes(heights).tolist()
    [False, False, True, False]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from locodata.errors import LocoDataError

#: A foot's ground height must move by more than this between two frames to count (m).
LEVEL_STEP = 0.02


def level_changes(foot_ground_height: np.ndarray) -> np.ndarray:
    """Per frame (``[L, 4]`` ground heights under the feet): whether a foot changed level."""
    out = np.zeros(len(foot_ground_height), bool)
    if len(foot_ground_height) > 1:
        out[1:] = (np.abs(np.diff(foot_ground_height, axis=0)) > LEVEL_STEP).any(1)
    return out


class WindowWeights:
    """Sampling weights of every window start of every episode of a loader.

    Args:
        ds: the dataset the loader reads (its episodes in loader order).
        weight: how much more often a window with a level change is drawn.
        tbptt: trained frames per window.
    """

    def __init__(self, ds: Any, weight: float, tbptt: int) -> None:
        if "foot_ground_height" not in ds.features:
            raise LocoDataError("oversample_level_changes needs the foot_ground_height feature"
                                " (locodata collect records it)")
        self.starts: list[np.ndarray] = []  # per episode: the weight of each trained start
        for index, length in zip(ds.episode_indices, ds.lengths, strict=True):
            heights = ds.episode(int(index), ["foot_ground_height"])["foot_ground_height"]
            marks = level_changes(heights).astype(np.int64)
            highs = max(int(length) - tbptt + 1, 1)
            hits = np.concatenate([[0], np.cumsum(marks)])
            ends = np.minimum(np.arange(highs) + tbptt, len(marks))
            seen = hits[ends] - hits[np.arange(highs)] > 0
            self.starts.append(np.where(seen, float(weight), 1.0))
        mean = np.array([w.mean() for w in self.starts])
        self.episode_p = mean / mean.sum()
        self.marked = float(np.mean(np.concatenate(self.starts) > 1.0)) if weight > 1 else 0.0

    def draw(self, rng: np.random.Generator, windows: int) -> tuple[np.ndarray, np.ndarray]:
        """``windows`` (episode rows, trained starts): episodes in proportion to their mean
        start weight, starts in proportion to their weights (all weights 1: uniform, as plain
        window sampling draws)."""
        rows = rng.choice(len(self.starts), size=windows, p=self.episode_p)
        starts = np.empty(windows, np.int64)
        for i, row in enumerate(rows):
            w = self.starts[row]
            starts[i] = rng.choice(len(w), p=w / w.sum())
        return rows.astype(np.int64), starts
