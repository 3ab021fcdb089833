"""Observation layouts: named lists of terms the loader computes from the raw stored signals.

The built-in ``groq57`` is the paper's observation: joint_pos (12), joint_vel (12),
action at t-1 (12), action at t-2 (12), projected_gravity (3), base_ang_vel (3),
command (3). Previous actions before the episode start are zero (``a_{-1} = a_{-2} = 0``).

``groq57_applied`` is the same observation with the previous actions read, in the data, from
``action_applied`` (what the robot was sent, DART noise included) instead of the clean label
``action``: at deployment ``a_{t-1}`` is the policy's own output, which is what was applied.
``groq57_scan`` is ``groq57_applied`` plus the ``height_scan`` (terrain heights around the
robot, exteroceptive: a perceptive student); its width follows the dataset's scan grid. A
term's ``source`` names the stored column it is read from when that differs from the signal it
stands for (``Term("action", lag=1, source="action_applied")``).

Example:
    >>> get_layout("groq57").dim
    57
    >>> custom = Layout("rel60", [Term("joint_pos", relative_to_default=True),
    ...                           Term("joint_vel"), Term("action", lag=1),
    ...                           Term("action", lag=2), Term("projected_gravity"),
    ...                           Term("base_ang_vel"), Term("command"), Term("robot_encoding")])
    >>> custom.dim
    63
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from locodata.errors import SelectionError
from locodata.format.features import OPTIONAL_FEATURES, REQUIRED_FEATURES
from locodata.format.models import ROBOT_ENCODING_NAMES, FeatureSpec, RobotSpec

ROBOT_ENCODING = "robot_encoding"


@dataclass(frozen=True)
class Term:
    """One block of an observation.

    Attributes:
        feature: a stored feature name, or ``robot_encoding`` (RobotSpec numbers, constant per
            episode; the paper's appendix-B ablation).
        lag: take the value ``lag`` frames earlier; zero before the episode start.
        relative_to_default: subtract the robot's ``default_joint_pos`` (joint features only).
        source: the stored feature to read in datasets, when it is not ``feature`` itself
            (e.g. ``action_applied`` for the ``action`` history); deployment still feeds
            ``feature`` (for ``action``: the policy's own previous outputs).
    """

    feature: str
    lag: int = 0
    relative_to_default: bool = False
    source: str | None = None

    @property
    def stored(self) -> str:
        """The stored feature this term reads from a dataset."""
        return self.source or self.feature

    @property
    def label(self) -> str:
        name = self.stored + ("_rel" if self.relative_to_default else "")
        return f"{name}@-{self.lag}" if self.lag else name

    def to_dict(self) -> dict:
        d = {"feature": self.feature, "lag": self.lag,
             "relative_to_default": self.relative_to_default}
        if self.source is not None:  # runs without it stay readable by older versions
            d["source"] = self.source
        return d


@dataclass(frozen=True)
class Layout:
    """A named observation layout."""

    name: str
    terms: Sequence[Term] = field(default_factory=tuple)

    def widths(self, features: Mapping[str, FeatureSpec]) -> list[int]:
        out = []
        for t in self.terms:
            if t.feature == ROBOT_ENCODING:
                out.append(len(ROBOT_ENCODING_NAMES))
            elif t.stored not in features:
                raise SelectionError(
                    f"layout '{self.name}' needs feature '{t.stored}', which the dataset lacks"
                    f" (has: {', '.join(features)})"
                )
            else:
                out.append(features[t.stored].width)
        return out

    @property
    def dim(self) -> int:

        return sum(self.widths({**REQUIRED_FEATURES, **OPTIONAL_FEATURES}))

    @property
    def features(self) -> list[str]:
        """Stored features this layout reads."""
        seen: list[str] = []
        for t in self.terms:
            if t.feature != ROBOT_ENCODING and t.stored not in seen:
                seen.append(t.stored)
        return seen

    def names(self, features: Mapping[str, FeatureSpec]) -> list[str]:
        """Per-dimension names (e.g. ``action@-1.FL_hip``)."""
        out = []
        for t, w in zip(self.terms, self.widths(features), strict=False):
            if t.feature == ROBOT_ENCODING:
                sub = ROBOT_ENCODING_NAMES
            else:
                sub = features[t.stored].names or [str(i) for i in range(w)]
            out.extend(f"{t.label}.{s}" for s in sub)
        return out

    def to_dict(self) -> dict:
        return {"name": self.name, "terms": [t.to_dict() for t in self.terms]}

    @classmethod
    def from_dict(cls, d: Mapping) -> Layout:
        return cls(d["name"], tuple(Term(**t) for t in d["terms"]))

    def compute(
        self,
        columns: Mapping[str, np.ndarray],
        index: np.ndarray,
        frame_index: np.ndarray,
        robot_rows: np.ndarray,
        robots: Sequence[RobotSpec],
        features: Mapping[str, FeatureSpec],
        norm: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> np.ndarray:
        """Gather observations for flat row indices.

        Args:
            columns: flat ``[N, w]`` arrays of the stored features.
            index: flat row indices of any shape ``S``; entries < 0 are padding (zeros).
            frame_index: frame index within the episode for each entry of ``index``.
            robot_rows: index into ``robots`` for each entry of ``index``.
            robots: RobotSpecs referenced by ``robot_rows``.
            features: the dataset's feature table.
            norm: optional ``{term label: (mean, std)}`` applied per term.

        Returns:
            float32 array of shape ``S + (dim,)``.
        """
        widths = self.widths(features)
        shape = index.shape
        out = np.zeros(shape + (sum(widths),), np.float32)
        valid = index >= 0
        col = 0
        for t, w in zip(self.terms, widths, strict=False):
            block = out[..., col : col + w]
            if t.feature == ROBOT_ENCODING:
                enc = np.array([r.encoding() for r in robots], np.float32)
                block[...] = np.where(valid[..., None], enc[np.where(valid, robot_rows, 0)], 0.0)
            else:
                ok = valid & (frame_index >= t.lag)
                src = np.where(ok, index - t.lag, 0)
                vals = columns[t.stored][src]
                if vals.ndim == len(shape):
                    vals = vals[..., None]
                if t.relative_to_default:
                    default = np.array([r.default_joint_pos for r in robots], np.float32)
                    vals = vals - default[np.where(valid, robot_rows, 0)]
                block[...] = np.where(ok[..., None], vals, 0.0)
            if norm is not None and t.label in norm:
                mean, std = norm[t.label]
                block -= mean
                block /= std
                block[~valid] = 0.0
            col += w
        return out


#: ``groq57`` with the previous actions read from ``action_applied``.
_APPLIED_TERMS = (
    Term("joint_pos"),
    Term("joint_vel"),
    Term("action", lag=1, source="action_applied"),
    Term("action", lag=2, source="action_applied"),
    Term("projected_gravity"),
    Term("base_ang_vel"),
    Term("command"),
)

LAYOUTS: dict[str, Layout] = {
    "groq57": Layout(
        "groq57",
        (
            Term("joint_pos"),
            Term("joint_vel"),
            Term("action", lag=1),
            Term("action", lag=2),
            Term("projected_gravity"),
            Term("base_ang_vel"),
            Term("command"),
        ),
    ),
    "groq57_rel": Layout(
        "groq57_rel",
        (
            Term("joint_pos", relative_to_default=True),
            Term("joint_vel"),
            Term("action", lag=1),
            Term("action", lag=2),
            Term("projected_gravity"),
            Term("base_ang_vel"),
            Term("command"),
        ),
    ),
    "groq57_applied": Layout("groq57_applied", _APPLIED_TERMS),
    "groq57_scan": Layout("groq57_scan", (*_APPLIED_TERMS, Term("height_scan"))),
    "groq57_robot": Layout(
        "groq57_robot",
        (
            Term("joint_pos"),
            Term("joint_vel"),
            Term("action", lag=1),
            Term("action", lag=2),
            Term("projected_gravity"),
            Term("base_ang_vel"),
            Term("command"),
            Term(ROBOT_ENCODING),
        ),
    ),
}


def get_layout(layout: str | Layout) -> Layout:
    """Look up a layout by name (or pass one through)."""
    if isinstance(layout, Layout):
        return layout
    if layout not in LAYOUTS:
        raise SelectionError(f"unknown layout '{layout}' (known: {', '.join(LAYOUTS)})")
    return LAYOUTS[layout]


def register_layout(layout: Layout, *, overwrite: bool = False) -> Layout:
    """Register a user layout under its name."""
    if layout.name in LAYOUTS and not overwrite:
        raise SelectionError(f"layout '{layout.name}' exists (pass overwrite=True)")
    LAYOUTS[layout.name] = layout
    return layout
