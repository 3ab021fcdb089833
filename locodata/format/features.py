"""The standard frame features of format v1 and helpers to build a feature table."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from locodata.errors import WriterError
from locodata.format.models import FeatureSpec, ScanGrid, default_joint_names

INDEX_COLUMNS = ("episode_index", "frame_index", "timestamp")
#: Actions are clipped to ±this before they are applied (``q_target = q_default + scale · a``).
ACTION_CLIP = 20.0
FLAG_COLUMNS = ("terminated", "truncated")

_J = default_joint_names()
_LEGS = ["FL", "FR", "RL", "RR"]
_XYZ = ["x", "y", "z"]


def _f(shape, unit, desc, kind, names=None, dtype="float32") -> FeatureSpec:
    return FeatureSpec(
        dtype=dtype, shape=shape, unit=unit, description=desc, kind=kind, names=names
    )


#: Signals every dataset has (the raw observation and the action label).
REQUIRED_FEATURES: dict[str, FeatureSpec] = {
    "joint_pos": _f([12], "rad", "measured joint positions", "observation", _J),
    "joint_vel": _f([12], "rad/s", "measured joint velocities", "observation", _J),
    "projected_gravity": _f([3], "1", "unit gravity vector in the trunk frame", "observation",
                            _XYZ),
    "base_ang_vel": _f([3], "rad/s", "trunk angular velocity in the trunk frame", "observation",
                       _XYZ),
    "command": _f([3], "m/s, m/s, rad/s", "velocity command (vx, vy, wz)", "observation",
                  ["vx", "vy", "wz"]),
    "action": _f([12], "1", "expert action label: (q_target - q_default) / action_scale",
                 "action", _J),
}

#: The height scan ``collect --height-scan`` records unless given another grid: 1.6 m x 1.0 m
#: at 10 cm (17 x 11 points), from 0.6 m behind the trunk (the rear feet) to 1.0 m ahead.
DEFAULT_SCAN_GRID = ScanGrid(x_min=-0.6, x_max=1.0, y_min=-0.5, y_max=0.5, spacing=0.1)


def resolve_scan_grid(height_scan: bool | ScanGrid | Mapping[str, Any] | None) -> ScanGrid | None:
    """The grid a ``height_scan=`` argument asks for: None or False for none, True for
    :data:`DEFAULT_SCAN_GRID`, a ScanGrid, or its fields as a mapping.

    Example:
        >>> resolve_scan_grid(True).count, resolve_scan_grid(None)
        (187, None)
    """
    if height_scan is None or height_scan is False:
        return None
    if height_scan is True:
        return DEFAULT_SCAN_GRID
    if isinstance(height_scan, ScanGrid):
        return height_scan
    return ScanGrid(**height_scan)


def height_scan_feature(grid: ScanGrid = DEFAULT_SCAN_GRID) -> FeatureSpec:
    """The ``height_scan`` feature spec for a grid (its names give each point's x, y).

    Example:
        >>> spec = height_scan_feature()
        >>> spec.width, spec.names[0], spec.kind
        (187, 'x-0.60_y-0.50', 'observation')
    """
    return _f([grid.count], "m", "terrain height minus trunk height at fixed points of the"
              " heading frame (see grid)", "observation",
              [f"x{x:.2f}_y{y:.2f}" for x, y in grid.points()]).model_copy(update={"grid": grid})


#: Optional signals with fixed meaning. Any other name is allowed as a user feature.
OPTIONAL_FEATURES: dict[str, FeatureSpec] = {
    "action_applied": _f([12], "1", "action actually applied (label + exploration noise)",
                         "info", _J),
    "base_lin_vel": _f([3], "m/s", "trunk linear velocity in the trunk frame", "privileged", _XYZ),
    "base_pos": _f([3], "m", "trunk position in the world frame", "privileged", _XYZ),
    "base_quat": _f([4], "1", "trunk orientation quaternion (w, x, y, z)", "privileged",
                    ["w", "x", "y", "z"]),
    "foot_contact": _f([4], "1", "foot contact flags (1 = contact)", "privileged", _LEGS),
    "foot_ground_height": _f([4], "m", "true ground height under each foot", "privileged", _LEGS),
    "foot_pos": _f([12], "m", "foot positions in the world frame (leg-major xyz)", "privileged",
                   [f"{leg}_{a}" for leg in _LEGS for a in _XYZ]),
    "joint_torque": _f([12], "N·m", "applied joint torques", "privileged", _J),
    "driver": _f([], "", "who chose the applied action: 0 the expert, 1 a student policy",
                 "info", dtype="int32"),
    "height_scan": height_scan_feature(),
}

#: Standard features whose width comes from their metadata (a height scan's ``grid``), not
#: from the table above.
GRID_FEATURES = ("height_scan",)


def standard_mismatch(name: str, spec: FeatureSpec) -> str | None:
    """Why ``spec`` does not fit the standard feature ``name`` (None if it fits or ``name`` is
    not a standard feature).

    Example:
        >>> standard_mismatch("joint_pos", REQUIRED_FEATURES["joint_pos"]) is None
        True
        >>> standard_mismatch("height_scan", REQUIRED_FEATURES["joint_pos"])
        'has no grid (the sample points of a height scan)'
    """
    want = REQUIRED_FEATURES.get(name) or OPTIONAL_FEATURES.get(name)
    if want is None:
        return None
    have_shape = spec.shape
    if name in GRID_FEATURES:
        if spec.grid is None:
            return "has no grid (the sample points of a height scan)"
        have_shape = want.shape  # sized by its grid (checked by FeatureSpec itself)
    if (spec.dtype, have_shape, spec.unit, spec.kind) == (want.dtype, want.shape, want.unit,
                                                           want.kind):
        return None
    shape = "[n]" if name in GRID_FEATURES else str(want.shape)
    return (f"is {spec.dtype}{spec.shape} in {spec.unit!r}, kind {spec.kind!r}; the format says"
            f" {want.dtype}{shape} in {want.unit!r}, kind {want.kind!r}")

#: Per-frame bookkeeping columns that every shard holds besides the features.
FRAME_COLUMNS: dict[str, FeatureSpec] = {
    "episode_index": _f([], "", "episode this frame belongs to", "info", dtype="int64"),
    "frame_index": _f([], "", "0..L-1 within the episode", "info", dtype="int64"),
    "timestamp": _f([], "s", "frame_index / fps", "info", dtype="float64"),
    "terminated": _f([], "", "episode ended here by a terminal condition", "info", dtype="bool"),
    "truncated": _f([], "", "episode ended here by the time limit", "info", dtype="bool"),
}


def feature_table(
    extra: list[str] | dict[str, FeatureSpec] | None = None,
) -> dict[str, FeatureSpec]:
    """The required features plus the chosen optional ones (names or full specs).

    Example:
        >>> sorted(feature_table(["base_lin_vel"]))[:3]
        ['action', 'base_ang_vel', 'base_lin_vel']
    """
    table = dict(REQUIRED_FEATURES)
    if isinstance(extra, dict):
        for name, spec in extra.items():
            problem = standard_mismatch(name, spec)
            if problem is not None:
                raise WriterError(f"feature '{name}' is a standard feature and {problem}; store"
                                  " other signals under another name")
        table.update(extra)
    else:
        for name in extra or []:
            if name not in OPTIONAL_FEATURES:

                raise WriterError(
                    f"unknown optional feature '{name}' (known: {', '.join(OPTIONAL_FEATURES)});"
                    " pass a FeatureSpec for custom features"
                )
            table[name] = OPTIONAL_FEATURES[name]
    return table


PRIVILEGED_FEATURE_NAMES = [n for n, f in OPTIONAL_FEATURES.items() if f.kind == "privileged"]
