"""The trot's stairs mode: the parameters that change when the trot climbs stairs.

:class:`~locodata.experts.trot.expert.TrotExpert` switches to this mode on ``stairs:<h>`` terrains
(or when asked with ``stairs=True``). Each field was set by measurement on 13 and 17 cm stairs
(docs/experts.md, "Stairs at walking speed: the trot's stairs mode").

Example:
    >>> gait = StairGait.from_options({"clearance": 0.04})
    >>> gait.clearance, gait.anchor_follow
    (0.04, 0.0)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from locodata.format.models import RobotSpec
    from locodata.sim.terrains import Terrain


@dataclass(frozen=True)
class StairGait:
    """Stairs-mode parameters of the trot.

    Attributes:
        period_scale: gait period at L = 0.44 m (s), scaled with √(L/0.44) as on flat ground;
            shorter than the flat trot's 0.30 s (shorter stance phases, fewer unloaded feet).
        tread_margins: level ground a foothold needs behind and ahead of it beyond the foot
            radius (m): keeps feet off the nosing behind and away from the riser ahead.
        lift_first: swing fraction from which the foot moves across; before it the foot only
            rises (towards the apex).
        clearance: apex of a swing above the higher of its two levels (m).
        rear_clearance: extra apex for the rear legs (m), whose hips sit low on a pitched trunk.
        pitch_window: half-width (m) of the ground averages under the front and rear hips
            that set the trunk pitch.
        height_filter: time constant (s) of the trunk height, which follows the ground
            averaged under the hips plus the nominal height.
        anchor_follow: how much a stance anchor follows its foot each step (0 = the
            touchdown point is held); following feet made stance feet drag and unload.
        lateral_gain: pull (1/s, at most 0.1 m/s) back onto the line through the start point
            along the heading, so the robot does not drift off the side of the stairs.
        yaw_kp, yaw_kd: heading PD through tangential stance-foot forces (1/s², 1/s).
        heading_gain: heading error → yaw rate used in foot placement (1/s).
    """

    period_scale: float = 0.25
    tread_margins: tuple[float, float] = (0.04, 0.06)
    lift_first: float = 0.3
    clearance: float = 0.03
    rear_clearance: float = 0.03
    pitch_window: float = 0.15
    height_filter: float = 0.1
    anchor_follow: float = 0.0
    lateral_gain: float = 0.5
    yaw_kp: float = 50.0
    yaw_kd: float = 14.0
    heading_gain: float = 2.0

    def __post_init__(self) -> None:
        if self.period_scale <= 0.0:
            raise ValueError(f"period_scale must be positive, got {self.period_scale}")
        if not 0.0 <= self.lift_first < 0.85:
            raise ValueError(f"lift_first must be in [0, 0.85), got {self.lift_first}")
        margins = tuple(float(m) for m in self.tread_margins)
        if len(margins) != 2 or min(margins) < 0.0:
            raise ValueError(f"tread_margins must be two non-negative lengths, got {margins}")
        object.__setattr__(self, "tread_margins", margins)

    @classmethod
    def from_options(cls, options: StairGait | dict[str, Any] | None) -> StairGait:
        """A StairGait from itself, a dict of field overrides (e.g. from JSON) or None."""
        if options is None:
            return cls()
        if isinstance(options, cls):
            return options
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown stair gait option(s) {unknown}; known: {sorted(known)}")
        return cls(**options)

    def as_dict(self) -> dict[str, Any]:
        """Plain values (for ``describe()`` and the benchmarks' configuration keys)."""
        out = asdict(self)
        out["tread_margins"] = list(self.tread_margins)
        return out


#: The measured envelope of the stairs mode: the robots and stairs on which ``auto`` picks the
#: trot over the crawl (measured: docs/research/2026-12-22-findings.md, "The trot's stairs
#: mode").
MIN_LEG_LENGTH = 0.44  # m: smaller robots (A1 and Lite3, 0.40–0.41 m) keep the crawl
MIN_TREAD = 0.30  # m: only 0.30 m treads were measured
MAX_STEP_PER_LEG = 0.33  # riser height / leg length
#: Legs shorter than this (Go1) get the lower bound below.
SHORT_LEG_LENGTH = 0.5  # m
MAX_STEP_PER_SHORT_LEG = 0.30  # riser height / leg length
MAX_STAIR_SLOPE = 0.58  # riser / tread, about 30°
#: DART noise the stairs mode collects with by default on stairs (Go1 loses climbs at σ 0.1).
STAIRS_DEFAULT_NOISE = 0.05
#: Ramps (``slope``, ``rough-slope``) at least this steep also get the stairs mode by default
#: (it climbs them where the flat trot falls).
SLOPE_MODE_MIN_DEGREES = 10.0
#: Forward speeds (m/s) the stairs mode follows; ``locodata collect`` clamps stair commands
#: into it.
STAIRS_COMMAND_RANGE = (0.1, 0.5)


def stairs_mode_default(terrain: Terrain) -> bool:
    """Whether the trot runs its stairs mode here unless told (``stairs=None``).

    On stairs, and on ramps of :data:`SLOPE_MODE_MIN_DEGREES` or more, where no level band
    exists and the footholds stay free but the held heading, held stance anchors and averaged
    pitch apply.

    Example:
        >>> from locodata.sim.terrains import make_terrain
        >>> [stairs_mode_default(make_terrain(t)) for t in ("flat", "slope:5", "slope:15",
        ...                                                   "rough-slope:25", "stairs:0.13")]
        [False, False, True, True, True]
    """
    if terrain.kind == "stairs":
        return True
    if terrain.kind in ("slope", "rough-slope"):
        return float(terrain.spec.params["degrees"]) >= SLOPE_MODE_MIN_DEGREES - 1e-9
    return False


def trot_climbs(robot: RobotSpec, terrain: Terrain) -> bool:
    """Whether ``auto`` picks the trot's stairs mode for this robot on this stair terrain.

    Example:
        >>> from locodata import robots
        >>> from locodata.sim.terrains import make_terrain
        >>> trot_climbs(robots.get("b2"), make_terrain("stairs:0.17"))
        True
        >>> trot_climbs(robots.get("go1"), make_terrain("stairs:0.13"))
        True
        >>> trot_climbs(robots.get("go1"), make_terrain("stairs:0.17"))
        False
    """
    if terrain.kind != "stairs":
        return False
    height = float(terrain.spec.params["step_height"])
    tread = float(terrain.spec.params["tread"])
    leg = float(robot.leg_length)
    step_per_leg = MAX_STEP_PER_LEG if leg >= SHORT_LEG_LENGTH else MAX_STEP_PER_SHORT_LEG
    return (leg >= MIN_LEG_LENGTH - 1e-9 and tread >= MIN_TREAD - 1e-9
            and height <= step_per_leg * leg + 1e-9 and height <= MAX_STAIR_SLOPE * tread)
