"""A layout's observation built online, one control step at a time, from the signals a robot
(or a simulator) gives: the deployed counterpart of :meth:`~locodata.format.layouts.Layout.compute`,
which builds the same vectors offline from recorded episodes.

Example:
    >>> from locodata import robots
    >>> from locodata.format.layouts import get_layout
    >>> layout = get_layout("groq57")
    >>> builder = ObservationBuilder(layout, [12, 12, 12, 12, 3, 3, 3], robots.get("go1"))
    >>> builder.dim
    57
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from locodata.errors import LocoDataError
from locodata.format.layouts import ROBOT_ENCODING, Layout
from locodata.format.models import RobotSpec


class ObservationBuilder:
    """Builds a layout's raw observation vector online from per-step signals.

    Lagged terms read this builder's own history (zero before the episode start, as in
    :meth:`Layout.compute`); ``action`` terms read the actions passed to :meth:`record_action`.

    Args:
        layout: the observation layout.
        widths: width of every term (``layout.widths(features)``).
        robot: needed for ``robot_encoding`` and ``relative_to_default`` terms.
        num_envs: N.
    """

    def __init__(self, layout: Layout, widths: Sequence[int], robot: RobotSpec | None = None,
                 num_envs: int = 1) -> None:
        self.layout, self.widths, self.num_envs = layout, list(widths), num_envs
        self.dim = sum(self.widths)
        needs_robot = [t.label for t in layout.terms
                       if t.feature == ROBOT_ENCODING or t.relative_to_default]
        if needs_robot and robot is None:
            raise LocoDataError(f"layout '{layout.name}' needs the robot ({needs_robot[0]}):"
                                " pass robot=... to Policy.load")
        for t in layout.terms:
            if t.feature == "action" and t.lag == 0:
                raise LocoDataError(f"layout '{layout.name}': the current action cannot be an"
                                    " input")
        self.robot = robot
        self.width_of: dict[str, int] = {}
        self.max_lag: dict[str, int] = {}
        for t, w in zip(layout.terms, self.widths, strict=True):
            if t.feature != ROBOT_ENCODING:
                self.width_of[t.feature] = w
                self.max_lag[t.feature] = max(self.max_lag.get(t.feature, 0), t.lag)
        self.signals = [f for f in self.width_of if f != "action"]
        # newest last; signals keep lag+1 frames (the current one), actions keep lag frames
        self.history = {
            f: np.zeros((num_envs, self.max_lag[f] + (f != "action"), w), np.float32)
            for f, w in self.width_of.items() if self.max_lag[f] > 0
        }
        default = np.asarray(robot.default_joint_pos, np.float32) if robot is not None else None
        # per term, in column order: (feature or None, lagged frame or None, lag, offset,
        # constant [N, w] or None); one concatenate writes the vector. A lagged frame is a view
        # into its history, which is only ever updated in place.
        self._plan: list[tuple[str | None, np.ndarray | None, int, Any, np.ndarray | None]] = []
        for t in layout.terms:
            offset = default if t.relative_to_default else None
            if t.feature == ROBOT_ENCODING:
                const = np.repeat(np.asarray(robot.encoding(), np.float32)[None], num_envs, 0)
                self._plan.append((None, None, 0, None, const))
            elif t.lag == 0:
                self._plan.append((t.feature, None, 0, offset, None))
            else:
                h = self.history[t.feature]
                index = h.shape[1] - (t.lag if t.feature == "action" else t.lag + 1)
                self._plan.append((t.feature, h[:, index], t.lag, offset, None))
        self._pushed = [f for f in self.signals if f in self.history]  # lagged signals
        self.count = np.zeros(num_envs, np.int64)
        # min(count) as a Python int; once it reaches the largest lag no term is masked any more
        # and ``count`` is left alone until a reset (it only matters below that lag)
        self._young = 0
        self._max_lag = max((lag for _, _, lag, _, _ in self._plan), default=0)

    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        idx = slice(None) if env_ids is None else np.asarray(env_ids)
        for h in self.history.values():
            h[idx] = 0.0
        self.count[idx] = 0
        self._young = 0

    def skip(self) -> None:
        """Count a step whose observation came ready-made (not built here)."""
        if self._young < self._max_lag:
            self.count += 1
        self._young += 1

    def _signal(self, obs: Mapping[str, Any], name: str) -> np.ndarray:
        x = obs.get(name)
        if x is None:
            raise LocoDataError(f"obs_raw lacks '{name}' (the layout '{self.layout.name}' needs:"
                                f" {', '.join(self.signals)})")
        x = np.asarray(x, np.float32)
        w = self.width_of[name]
        if x.shape == (w,) and self.num_envs == 1:
            return x[None]
        if x.shape != (self.num_envs, w):
            want = f"({w},)" if self.num_envs == 1 else f"({self.num_envs}, {w})"
            raise LocoDataError(f"obs_raw['{name}'] has shape {x.shape}, expected {want}")
        return x

    def build(self, obs: Mapping[str, Any]) -> np.ndarray:
        """Push this step's signals and return the raw layout vectors ``[N, D]`` (a new array)."""
        return self.build_into(obs, np.empty((self.num_envs, self.dim), np.float32))

    def build_into(self, obs: Mapping[str, Any], out: np.ndarray) -> np.ndarray:
        """:meth:`build` into ``out [N, D]`` (float32, C order), a buffer that may be reused."""
        now = {f: self._signal(obs, f) for f in self.signals}  # all checked before any push
        for f in self._pushed:
            h = self.history[f]
            h[:, :-1] = h[:, 1:]
            h[:, -1] = now[f]
        young = self._young
        pieces = []
        for f, frame, lag, offset, const in self._plan:
            if const is not None:
                pieces.append(const)
                continue
            val = now[f] if frame is None else frame
            if offset is not None:
                val = val - offset
            if young < lag:  # zero before the episode start, as the loader does
                val = val * (self.count >= lag)[:, None]
            pieces.append(val)
        np.concatenate(pieces, axis=1, out=out)
        self.skip()
        return out

    def record_action(self, action: np.ndarray) -> None:
        """Remember the action just taken (read by the next steps' ``action`` terms)."""
        h = self.history.get("action")
        if h is not None:
            h[:, :-1] = h[:, 1:]
            h[:, -1] = action

    def replace_last_action(self, action: np.ndarray) -> None:
        """Make the action recorded last ``action`` (the one actually applied, when it was
        not the policy's own: exploration noise, or another driver's action)."""
        h = self.history.get("action")
        if h is not None:
            h[:, -1] = action
