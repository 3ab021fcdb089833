"""Pydantic models of the locodata format v1 (the normative spec is docs/format.md).

The JSON Schemas in ``schemas/`` are generated from these models by
``python -m locodata.format.schemas`` and a test fails when they drift.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_serializer,
    model_validator,
)

from locodata.errors import RobotError
from locodata.format.files import load_yaml

FORMAT_NAME = "locodata"
FORMAT_VERSION = "1.1"

FeatureKind = Literal["observation", "action", "privileged", "info"]
Role = Literal["ZS", "FO", "SO", "FS"]

LEG_ORDER = ("FL", "FR", "RL", "RR")
JOINT_KINDS = ("abduction", "hip", "knee")


def default_joint_names() -> list[str]:
    """The canonical joint names: FL, FR, RL, RR, each (abduction, hip, knee)."""
    return [f"{leg}_{kind}" for leg in LEG_ORDER for kind in JOINT_KINDS]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=False)


class ScanGrid(_Model):
    """Where the values of a height-scan feature were sampled (format 1.1).

    The points form a regular grid in the robot's *heading frame*: origin at the trunk
    (``base_pos``), x forward along the trunk's heading (its yaw only: the frame does not pitch
    or roll with the trunk), y to the left, z up. Each value is the terrain height at the point
    minus the trunk height, in metres (a point 0.4 m below the trunk reads -0.4). Points are
    ordered x-major: x ascending in the outer loop, y ascending in the inner one, so value
    ``i`` is at ``x = x_min + (i // ny) * spacing``, ``y = y_min + (i % ny) * spacing``.

    Example:
        >>> grid = ScanGrid(x_min=-0.5, x_max=1.0, y_min=-0.3, y_max=0.3, spacing=0.1)
        >>> grid.nx, grid.ny, grid.count
        (16, 7, 112)
        >>> grid.point(8)
        (-0.4, -0.2)
    """

    frame: Literal["heading"] = "heading"
    order: Literal["x-major"] = "x-major"
    reference: Literal["trunk"] = Field(
        default="trunk", description="values are ground height minus trunk height")
    x_min: float
    x_max: float
    y_min: float
    y_max: float
    spacing: float = Field(gt=0, description="distance between neighbouring points (m)")

    @model_validator(mode="after")
    def _regular(self) -> ScanGrid:
        for axis in ("x", "y"):
            lo, hi = getattr(self, f"{axis}_min"), getattr(self, f"{axis}_max")
            steps = (hi - lo) / self.spacing
            if hi < lo or abs(steps - round(steps)) > 1e-6:
                raise ValueError(f"scan grid {axis}: [{lo}, {hi}] is not a whole number of"
                                 f" {self.spacing} m steps")
        return self

    @property
    def nx(self) -> int:
        """Points along x."""
        return int(round((self.x_max - self.x_min) / self.spacing)) + 1

    @property
    def ny(self) -> int:
        """Points along y."""
        return int(round((self.y_max - self.y_min) / self.spacing)) + 1

    @property
    def count(self) -> int:
        """Values per frame (``nx * ny``)."""
        return self.nx * self.ny

    def point(self, i: int) -> tuple[float, float]:
        """The (x, y) heading-frame position of value ``i``."""
        return (round(self.x_min + (i // self.ny) * self.spacing, 9),
                round(self.y_min + (i % self.ny) * self.spacing, 9))

    def points(self) -> list[tuple[float, float]]:
        """Every point's (x, y), in value order."""
        return [self.point(i) for i in range(self.count)]


class FeatureSpec(_Model):
    """One column of the frame table.

    Example:
        >>> spec = FeatureSpec(dtype="float32", shape=[12], unit="rad", kind="observation")
        >>> spec.shape, spec.unit, spec.width
        ([12], 'rad', 12)
    """

    dtype: Literal["float32", "float64", "int64", "int32", "bool"]
    shape: list[int] = Field(default_factory=list, description="[] for scalars, [n] for vectors")
    unit: str = ""
    description: str = ""
    kind: FeatureKind
    names: list[str] | None = Field(default=None, description="optional per-element names")
    grid: ScanGrid | None = Field(
        default=None, description="sample points of a height-scan feature (format 1.1)")

    @field_validator("shape")
    @classmethod
    def _positive_shape(cls, v: list[int]) -> list[int]:
        if len(v) > 1 or any(not 0 < d < 2**31 for d in v):
            raise ValueError("shape must be [] or [n] with 0 < n < 2**31")
        return v

    @model_serializer(mode="wrap")
    def _without_empty_grid(self, handler: Any) -> dict[str, Any]:
        # ``grid`` (format 1.1) is written only where it is set: 1.0 readers see no new field
        out = handler(self)
        if out.get("grid", 0) is None:
            del out["grid"]
        return out

    @model_validator(mode="after")
    def _sizes_fit(self) -> FeatureSpec:
        if self.names is not None and len(self.names) != self.width:
            raise ValueError(f"{len(self.names)} names for {self.width} values")
        if self.grid is not None and self.grid.count != self.width:
            raise ValueError(f"a {self.grid.nx} x {self.grid.ny} scan grid has"
                             f" {self.grid.count} points for {self.width} values")
        return self

    @property
    def width(self) -> int:
        """Number of scalars per frame (1 for scalars)."""
        return self.shape[0] if self.shape else 1


class ModelSource(_Model):
    """Where a robot's simulation model comes from."""

    kind: Literal["generated", "mjcf"] = "generated"
    path: str | None = Field(default=None, description="MJCF path (kind=mjcf)")
    sha256: str | None = Field(default=None, description="sha256 of the MJCF file (kind=mjcf)")
    joint_map: dict[str, str] | None = Field(
        default=None, description="canonical joint name -> joint name in the MJCF"
    )
    trunk_body: str | None = Field(default=None, description="trunk body name in the MJCF")
    foot_geoms: list[str] | None = Field(
        default=None, description="foot geom names in leg order FL, FR, RL, RR (kind=mjcf)"
    )

    @model_validator(mode="after")
    def _mjcf_needs_path(self) -> ModelSource:
        if self.kind == "mjcf" and not self.path:
            raise ValueError("an mjcf model source needs a path")
        return self


class RobotSpec(_Model):
    """Everything a reader needs to know about one robot.

    Lengths in metres, masses in kg, angles in radians, joint arrays of length 12 in the
    canonical order FL, FR, RL, RR × (abduction, hip, knee).
    """

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_\-]*$")
    display_name: str
    maker: str = ""
    mass: float = Field(gt=0)
    base_length: float = Field(gt=0)
    base_width: float = Field(gt=0)
    standing_height: float = Field(gt=0, description="fully standing height (paper table)")
    nominal_height: float = Field(gt=0, description="trunk height in the default pose")
    thigh_length: float = Field(gt=0)
    calf_length: float = Field(gt=0)
    abduction_offset: float = Field(ge=0, description="lateral hip-to-thigh offset")
    hip_offsets: list[list[float]] = Field(description="4 × [x, y, z] trunk-frame hip positions")
    joint_names: list[str] = Field(default_factory=default_joint_names)
    default_joint_pos: list[float]
    joint_pos_lower: list[float]
    joint_pos_upper: list[float]
    joint_vel_limit: list[float]
    joint_torque_limit: list[float]
    kp: list[float]
    kd: list[float]
    action_scale: float = 0.25
    foot_radius: float = Field(gt=0)
    model: ModelSource = Field(default_factory=ModelSource)
    tags: list[str] = Field(default_factory=list)

    @model_validator(mode="after")
    def _check_lengths(self) -> RobotSpec:
        n = len(self.joint_names)
        if len(set(self.joint_names)) != n:
            raise ValueError("joint_names must be unique")
        for name in (
            "default_joint_pos",
            "joint_pos_lower",
            "joint_pos_upper",
            "joint_vel_limit",
            "joint_torque_limit",
            "kp",
            "kd",
        ):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} must have {n} entries (one per joint)")
        if len(self.hip_offsets) != 4 or any(len(h) != 3 for h in self.hip_offsets):
            raise ValueError("hip_offsets must be 4 × [x, y, z]")
        for lo, hi, q in zip(self.joint_pos_lower, self.joint_pos_upper, self.default_joint_pos,
                             strict=False):
            if not lo <= q <= hi:
                raise ValueError("default_joint_pos must lie inside the joint limits")
        return self

    @property
    def leg_length(self) -> float:
        """Thigh plus calf length."""
        return self.thigh_length + self.calf_length

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def encoding(self) -> list[float]:
        """A fixed-length numeric robot encoding (the paper's appendix-B ablation input)."""
        return [
            self.mass,
            self.base_length,
            self.base_width,
            self.standing_height,
            self.thigh_length,
            self.calf_length,
        ]

    @classmethod
    def from_file(cls, path: str | Path) -> RobotSpec:
        """Load a RobotSpec from a JSON or YAML file."""

        p = Path(path)
        try:
            text = p.read_text()
            if p.suffix in (".yaml", ".yml"):
                data = load_yaml(text)
            else:
                data = json.loads(text)
            return cls.model_validate(data)
        except Exception as exc:  # noqa: BLE001 - converted into one clear line
            raise RobotError(f"{p}: not a valid RobotSpec: {_one_line(exc)}") from exc


ROBOT_ENCODING_NAMES = [
    "mass",
    "base_length",
    "base_width",
    "standing_height",
    "thigh_length",
    "calf_length",
]


class FileInfo(_Model):
    """A file of the dataset with its integrity data."""

    path: str
    rows: int = Field(ge=0, lt=2**63)
    bytes: int = Field(ge=0, lt=2**63)
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class ShardInfo(FileInfo):
    """A frame shard. ``source`` indexes ``provenance.sources`` for view datasets."""

    source: int | None = Field(default=None, ge=0)


class SourceRef(_Model):
    """A dataset a derived dataset was built from."""

    uri: str
    manifest_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class Simulator(_Model):
    """The physics engine that produced a dataset's frames, and how it was stepped.

    Example:
        >>> sim = Simulator(name="mujoco", version="4.2.0", dt=0.005, decimation=4,
        ...                 integrator="implicitfast")
        >>> sim.control_dt
        0.02
    """

    name: str = Field(min_length=1, description="engine, e.g. 'mujoco'")
    version: str = Field(min_length=1, description="the engine's release, e.g. '4.2.0'")
    dt: float = Field(gt=0, allow_inf_nan=False, description="physics time step (s)")
    decimation: int = Field(ge=1, description="physics steps per recorded frame")
    integrator: str = Field(default="", description="the engine's integrator, e.g. 'implicitfast'")

    @property
    def control_dt(self) -> float:
        """Seconds between two recorded frames (``dt * decimation``)."""
        return round(self.dt * self.decimation, 12)


class Provenance(_Model):
    """Where a derived dataset came from and how it was made."""

    sources: list[SourceRef] = Field(default_factory=list)
    tool: str = ""
    parameters: dict[str, Any] = Field(default_factory=dict)
    simulator: Simulator | None = Field(
        default=None, description="the physics engine, for simulated data (None otherwise)")


class Counts(_Model):
    episodes: int = Field(ge=0, lt=2**63)
    frames: int = Field(ge=0, lt=2**63)


class StatsInfo(_Model):
    """The stats file and the number of frames it was computed over."""

    path: str = "stats.json"
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    frames: int = Field(ge=0, lt=2**63)


class Manifest(_Model):
    """``locodata.json``: the dataset's manifest, written last and atomically."""

    format: Literal["locodata"] = FORMAT_NAME
    format_version: str = FORMAT_VERSION
    name: str
    description: str = ""
    license: str = "CC-BY-4.0"
    created: str
    generator: str
    fps: float = Field(gt=0)
    features: dict[str, FeatureSpec]
    robots: dict[str, RobotSpec]
    counts: Counts
    episodes_file: FileInfo
    shards: list[ShardInfo]
    stats: StatsInfo | None = None
    provenance: Provenance | None = None
    roles: dict[str, Role] | None = None
    setting: str | None = None
    extra: dict[str, Any] = Field(default_factory=dict)

    @field_validator("format_version")
    @classmethod
    def _version_form(cls, v: str) -> str:
        parts = v.split(".")
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            raise ValueError("format_version must look like MAJOR.MINOR")
        return v

    @property
    def is_view(self) -> bool:
        """True when some shards live in source datasets (a composed view)."""
        return any(s.source is not None for s in self.shards)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())
