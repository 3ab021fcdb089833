"""The robot registry: the nine robots of the paper's appendix table, user robots, and a
seeded random-morphology sampler.

Example:
    >>> import locodata
    >>> locodata.robots.get("go1").mass
    13.0
    >>> [r.id for r in locodata.robots.sample_random(2, seed=0)]
    ['rand-0-0', 'rand-0-1']
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from locodata.errors import RobotError
from locodata.format.models import ModelSource, RobotSpec, default_joint_names

GRAVITY = 9.81
TRAINING_ROBOTS = ("go1", "aliengo", "stoch3", "b2")

# id, display name, maker, mass kg, base length, base width, standing height, thigh, calf
# (the paper's appendix Table "Comparison of quadruped robot parameters", exactly).
PAPER_TABLE: tuple[tuple[str, str, str, float, float, float, float, float, float], ...] = (
    ("a1", "A1", "Unitree", 12, 0.40, 0.19, 0.40, 0.20, 0.20),
    ("go1", "Go1", "Unitree", 13, 0.38, 0.16, 0.40, 0.22, 0.22),
    ("aliengo", "Aliengo", "Unitree", 21, 0.65, 0.15, 0.48, 0.26, 0.26),
    ("stoch3", "Stoch3", "IISc Stoch Lab", 25, 0.54, 0.20, 0.50, 0.30, 0.35),
    ("b1", "B1", "Unitree", 50, 0.92, 0.24, 0.63, 0.35, 0.35),
    ("b2", "B2", "Unitree", 60, 0.80, 0.24, 0.64, 0.35, 0.35),
    ("stoch5", "Stoch5", "IISc Stoch Lab", 70, 0.67, 0.26, 0.55, 0.35, 0.35),
    ("lite3", "Lite3", "DEEP Robotics", 13, 0.53, 0.20, 0.40, 0.20, 0.21),
    ("x30", "X30", "DEEP Robotics", 56, 0.90, 0.30, 0.47, 0.30, 0.31),
)


def standing_pose(thigh: float, calf: float, hip_height: float) -> tuple[float, float]:
    """Hip and knee angles that put the foot straight below the hip at ``hip_height``.

    Sagittal convention: hip angle positive swings the thigh forward-down, the knee is
    negative (bent backwards), foot = -l1·[sin θh, cos θh] - l2·[sin(θh+θk), cos(θh+θk)].
    """
    cos_knee = (hip_height**2 - thigh**2 - calf**2) / (2 * thigh * calf)
    knee = -math.acos(max(-1.0, min(1.0, cos_knee)))
    hip = math.atan2(-calf * math.sin(knee), thigh + calf * math.cos(knee))
    return hip, knee


def quadruped_spec(
    robot_id: str,
    display_name: str,
    *,
    mass: float,
    base_length: float,
    base_width: float,
    standing_height: float,
    thigh_length: float,
    calf_length: float,
    maker: str = "",
    height_ratio: float = 0.72,
    tags: list[str] | None = None,
    model: ModelSource | None = None,
) -> RobotSpec:
    """Build a complete RobotSpec from the handful of dimensions the paper's table gives.

    Gains and limits follow the recipe that walked all training robots in our feasibility
    experiments: kp = 14·M·L Nm/rad, kd = 0.03·kp, torque limit 0.7·M·g·L (L = thigh + calf).
    """
    leg = thigh_length + calf_length
    hip_h = height_ratio * leg
    hip, knee = standing_pose(thigh_length, calf_length, hip_h)
    foot_radius = float(np.clip(0.045 * leg, 0.015, 0.04))
    hx, hy = 0.4 * base_length, 0.3 * base_width
    hip_offsets = [[hx, hy, 0.0], [hx, -hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0]]
    kp = 14.0 * mass * leg
    tau = 0.7 * mass * GRAVITY * leg
    return RobotSpec(
        id=robot_id,
        display_name=display_name,
        maker=maker,
        mass=float(mass),
        base_length=base_length,
        base_width=base_width,
        standing_height=standing_height,
        nominal_height=round(hip_h + foot_radius, 6),
        thigh_length=thigh_length,
        calf_length=calf_length,
        abduction_offset=round(0.17 * leg, 6),
        hip_offsets=hip_offsets,
        joint_names=default_joint_names(),
        default_joint_pos=[0.0, round(hip, 6), round(knee, 6)] * 4,
        joint_pos_lower=[-0.8, -1.5, -2.7] * 4,
        joint_pos_upper=[0.8, 3.4, -0.85] * 4,
        joint_vel_limit=[25.0] * 12,
        joint_torque_limit=[round(tau, 4)] * 12,
        kp=[round(kp, 4)] * 12,
        kd=[round(0.03 * kp, 4)] * 12,
        action_scale=0.25,
        foot_radius=foot_radius,
        model=model or ModelSource(),
        tags=list(tags or []),
    )


def _builtin() -> dict[str, RobotSpec]:
    out = {}
    for rid, name, maker, m, bl, bw, sh, th, ca in PAPER_TABLE:
        tags = ["paper"] + (["training"] if rid in TRAINING_ROBOTS else ["evaluation"])
        out[rid] = quadruped_spec(
            rid,
            name,
            maker=maker,
            mass=m,
            base_length=bl,
            base_width=bw,
            standing_height=sh,
            thigh_length=th,
            calf_length=ca,
            tags=tags,
        )
    return out


_REGISTRY: dict[str, RobotSpec] = _builtin()


def get(robot_id: str) -> RobotSpec:
    """Return a registered robot (built-in, registered, or ``rand-<seed>-<i>``)."""
    rid = robot_id.strip().lower()
    if rid in _REGISTRY:
        return _REGISTRY[rid].model_copy(deep=True)
    if rid.startswith("rand-"):
        parts = rid.split("-")
        if len(parts) == 3 and parts[1].isdigit() and parts[2].isdigit():
            seed, i = int(parts[1]), int(parts[2])
            return sample_random(i + 1, seed=seed)[i]
    known = ", ".join(sorted(_REGISTRY))
    raise RobotError(f"unknown robot '{robot_id}' (known: {known}, or rand-<seed>-<i>)")


def list_robots() -> list[RobotSpec]:
    """All registered robots, built-in first in the paper's order."""
    return [r.model_copy(deep=True) for r in _REGISTRY.values()]


def register(spec: RobotSpec | str | Path, *, overwrite: bool = False) -> RobotSpec:
    """Register a user robot (a RobotSpec or a JSON/YAML file holding one)."""
    if not isinstance(spec, RobotSpec):
        spec = RobotSpec.from_file(spec)
    if spec.id in _REGISTRY and not overwrite:
        raise RobotError(f"robot '{spec.id}' is already registered (pass overwrite=True)")
    _REGISTRY[spec.id] = spec
    return spec


def resolve(robots: str | list[str]) -> list[RobotSpec]:
    """Resolve a robot list: ids, ``all`` (the nine paper robots), ``training``, ``random:<n>``.

    Example:
        >>> [r.id for r in resolve("go1,random:1")]
        ['go1', 'rand-0-0']
    """
    items = robots.split(",") if isinstance(robots, str) else list(robots)
    out: list[RobotSpec] = []
    for item in (s.strip().lower() for s in items):
        if not item:
            continue
        if item == "all":
            out.extend(r for r in list_robots() if "paper" in r.tags)
        elif item == "training":
            out.extend(get(r) for r in TRAINING_ROBOTS)
        elif item.startswith("random:"):
            body = item.split(":", 1)[1]
            n_str, _, seed_str = body.partition("@")
            if not n_str.isdigit() or (seed_str and not seed_str.isdigit()):
                raise RobotError(f"bad robot item '{item}': use random:<n> or random:<n>@<seed>")
            out.extend(sample_random(int(n_str), seed=int(seed_str or 0)))
        else:
            out.append(get(item))
    if not out:
        raise RobotError("no robots selected")
    seen: dict[str, RobotSpec] = {}
    for r in out:
        seen.setdefault(r.id, r)
    return list(seen.values())


def sample_random(n: int, *, seed: int = 0) -> list[RobotSpec]:
    """Sample ``n`` random morphologies spanning the paper's table (12–70 kg, legs 0.2–0.35 m).

    The i-th robot of a seed is always the same, so ``rand-<seed>-<i>`` is a stable id.
    """
    out = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        thigh = float(rng.uniform(0.20, 0.35))
        calf = float(np.clip(thigh * rng.uniform(0.95, 1.17), 0.20, 0.35))
        leg = thigh + calf
        mass_lo = float(np.interp(leg, [0.4, 0.7], [12, 40]))
        mass = float(rng.uniform(mass_lo, min(70.0, mass_lo + 35)))
        base_length = float(thigh * rng.uniform(1.7, 2.8))
        base_width = float(np.clip(0.14 + 0.0018 * mass + rng.uniform(-0.02, 0.03), 0.15, 0.30))
        out.append(
            quadruped_spec(
                f"rand-{seed}-{i}",
                f"Random {seed}/{i}",
                maker="locodata sampler",
                mass=round(mass, 3),
                base_length=round(base_length, 4),
                base_width=round(base_width, 4),
                standing_height=round(0.9 * leg + 0.02, 4),
                thigh_length=round(thigh, 4),
                calf_length=round(calf, 4),
                tags=["random"],
            )
        )
    return out
