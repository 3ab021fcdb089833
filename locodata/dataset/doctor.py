"""The data doctor: hazards a valid dataset can still hold, per robot × terrain, with a fix hint.

``locodata validate`` checks a dataset against the format; a dataset can pass it and still
train badly: a joint recorded in degrees, legs in another order, a dimension that never moves
(normalisation divides by its std), actions pinned at the clip, a glitch frame, duplicated or
very short episodes. :func:`doctor` reads every episode (or the first ``max_episodes``) and
reports each hazard as a :class:`Finding` with a severity (``error``: the data is wrong;
``warning``: it will likely hurt training; ``info``: worth knowing) and a one-line hint.

Example:
    >>> report = doctor("pool/")                       # doctest: +SKIP
    >>> [f.check for f in report.findings]             # doctest: +SKIP
    ['constant_dimension']
    >>> report.ok                                      # doctest: +SKIP
    True
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from locodata.dataset.opener import open_dataset
from locodata.dataset.stats import CONSTANT_STD
from locodata.format.features import ACTION_CLIP

Severity = str  # "error" | "warning" | "info"

#: What each check looks for (the ``check`` field of a finding).
CHECKS: dict[str, str] = {
    "non_finite": "NaN or infinite values",
    "gravity_norm": "projected_gravity is not a unit vector",
    "joint_units": "joint positions too large for radians",
    "joint_order": "a joint whose mean is far from its default: columns in another order",
    "joint_limits": "joint positions outside the robot's limits",
    "constant_dimension": "an input or action dimension that never moves",
    "action_saturation": "actions at the ±20 clip",
    "action_jump": "actions jumping between consecutive frames",
    "joint_teleport": "joint positions jumping faster than the joint can move",
    "timestamps": "timestamps that are not frame_index / fps",
    "duplicate_episode": "episodes whose frames are identical",
    "short_episode": "episodes too short to train on",
    "no_success": "a robot × terrain group without a successful episode",
}
#: Features whose dimensions may stay constant by design (a fixed command component).
CONSTANT_OK = ("command",)
NEAR_CONSTANT = 1e-4  # std above the stats' floor but this small: normalised values explode
SATURATION_SHARE = 0.01  # of an episode's action values at the clip
ACTION_JUMP = 10.0  # |Δ action| between frames (2.5 rad of joint target at the usual 0.25 scale)
FALL_FRAMES = 25  # the last frames of a fall, where experts thrash, are not checked for jumps
TELEPORT_FACTOR = 3.0  # × the joint's velocity limit × the frame time
POSE_OFFSET = 1.2  # rad between a joint's mean and its default (clean pools: 0.6 at most)
LIMIT_SLACK = 0.3  # rad beyond a joint limit before it counts (clean pools reach 0.24)
SHORT_FRAMES = 10


@dataclass
class Finding:
    """One hazard."""

    severity: Severity
    check: str
    message: str
    hint: str
    robot: str | None = None
    terrain: str | None = None
    feature: str | None = None
    episodes: list[int] = field(default_factory=list)

    def __str__(self) -> str:
        where = " × ".join(x for x in (self.robot, self.terrain) if x)
        return (f"{self.severity}: [{self.check}] {where + ': ' if where else ''}{self.message}"
                f" (fix: {self.hint})")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class GroupSummary:
    """One robot × terrain group of the report's table."""

    robot: str
    terrain: str
    episodes: int
    frames: int
    successes: int
    terminations: dict[str, int]
    command_vx: tuple[float, float]


@dataclass
class DoctorReport:
    """The doctor's findings and its table."""

    uri: str
    episodes_checked: int
    episodes_total: int
    groups: list[GroupSummary]
    findings: list[Finding]

    @property
    def ok(self) -> bool:
        """No error (warnings and infos may remain)."""
        return not any(f.severity == "error" for f in self.findings)

    def to_dict(self) -> dict[str, Any]:
        return {"uri": self.uri, "ok": self.ok, "episodes_checked": self.episodes_checked,
                "episodes_total": self.episodes_total,
                "groups": [asdict(g) for g in self.groups],
                "findings": [f.to_dict() for f in self.findings]}


def doctor(uri: str | os.PathLike, *, max_episodes: int | None = None) -> DoctorReport:
    """Check a dataset for training hazards (see :data:`CHECKS`).

    Args:
        uri: the dataset (directory or URL).
        max_episodes: check only the dataset's first this many episodes (None: every one).
    """
    ds = open_dataset(str(uri))
    rows = ds.episode_rows()
    if max_episodes is not None:
        rows = rows[:max(int(max_episodes), 0)]
    features = ds.features
    fps = float(ds.manifest.fps)
    findings: list[Finding] = []
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["robot_id"], row["terrain"]), []).append(row)
    summaries = []
    seen_hashes: dict[str, int] = {}
    for (robot_id, terrain), members in groups.items():
        spec = ds.robots[robot_id]
        arrays = [ds.episode(int(r["episode_index"])) for r in members]
        ctx = _Group(robot_id, terrain, spec, members, arrays, features, fps, findings)
        ctx.check_all(seen_hashes)
        vx = [float(r["command"][0]) for r in members]
        terms: dict[str, int] = {}
        for r in members:
            terms[r["termination"]] = terms.get(r["termination"], 0) + 1
        summaries.append(GroupSummary(robot_id, terrain, len(members),
                                      int(sum(int(r["length"]) for r in members)),
                                      sum(bool(r["success"]) for r in members), terms,
                                      (min(vx), max(vx)) if vx else (0.0, 0.0)))
    order = {"error": 0, "warning": 1, "info": 2}
    findings.sort(key=lambda f: (order[f.severity], f.check, f.robot or "", f.terrain or ""))
    return DoctorReport(str(ds.uri), len(rows), int(ds.num_episodes), summaries, findings)


class _Group:
    """The checks of one robot × terrain group (its episodes' arrays in memory)."""

    def __init__(self, robot: str, terrain: str, spec: Any, rows: list[dict[str, Any]],
                 arrays: list[dict[str, np.ndarray]], features: dict[str, Any], fps: float,
                 out: list[Finding]) -> None:
        self.robot, self.terrain, self.spec = robot, terrain, spec
        self.rows, self.arrays, self.features, self.fps, self.out = rows, arrays, features, fps, out

    def add(self, severity: Severity, check: str, message: str, hint: str,
            feature: str | None = None, episodes: Iterable[int] = ()) -> None:
        self.out.append(Finding(severity, check, message, hint, self.robot, self.terrain, feature,
                                sorted({int(e) for e in episodes})[:20]))

    def episodes_where(self, test) -> list[int]:
        return [int(r["episode_index"]) for r, a in zip(self.rows, self.arrays, strict=True)
                if test(a)]

    def check_all(self, seen_hashes: dict[str, int]) -> None:
        for check in (self.non_finite, self.gravity_norm, self.joint_units, self.joint_order,
                      self.joint_limits, self.constant_dimensions, self.action_saturation,
                      self.action_jumps, self.joint_teleports, self.timestamps,
                      self.short_episodes, self.no_success):
            check()
        self.duplicates(seen_hashes)

    # ------------------------------------------------------------------------ checks
    def non_finite(self) -> None:
        for name, spec in self.features.items():
            if not spec.dtype.startswith("float"):
                continue
            bad = self.episodes_where(lambda a, n=name: not np.isfinite(a[n]).all())
            if bad:
                self.add("error", "non_finite", f"'{name}' has NaN or infinite values in"
                         f" {len(bad)} episode(s)", "drop those episodes (locodata edit delete)"
                         " or fix the recording", name, bad)

    def gravity_norm(self) -> None:
        bad = self.episodes_where(
            lambda a: np.abs(np.linalg.norm(a["projected_gravity"], axis=-1) - 1.0).max() > 0.05)
        if bad:
            self.add("error", "gravity_norm", f"projected_gravity is not a unit vector in"
                     f" {len(bad)} episode(s)", "store the normalised gravity direction in the"
                     " trunk frame, not an accelerometer reading in m/s²", "projected_gravity", bad)

    def joint_units(self) -> None:
        bad = self.episodes_where(lambda a: np.abs(a["joint_pos"]).max() > 2 * math.pi)
        if bad:
            self.add("error", "joint_units", f"joint positions reach"
                     f" {max(np.abs(a['joint_pos']).max() for a in self.arrays):.1f}, more than"
                     " 2π: degrees?", "convert joint_pos (and joint_vel) to radians", "joint_pos",
                     bad)

    def joint_order(self) -> None:
        default = np.asarray(self.spec.default_joint_pos, float)
        mean = np.mean([a["joint_pos"].mean(0) for a in self.arrays], 0)
        off = np.flatnonzero(np.abs(mean - default) > POSE_OFFSET)
        if off.size:
            names = [self.spec.joint_names[k] for k in off]
            self.add("error", "joint_order", f"the mean of {', '.join(names[:4])}"
                     + (" …" if len(names) > 4 else "") + f" is more than {POSE_OFFSET:g} rad"
                     " from the robot's default pose: joint columns in another order, or"
                     " another zero or sign?", "store joints as FL, FR, RL, RR × (abduction,"
                     " hip, knee) with the RobotSpec's zeros and signs", "joint_pos")

    def joint_limits(self) -> None:
        lo = np.asarray(self.spec.joint_pos_lower, float) - LIMIT_SLACK
        hi = np.asarray(self.spec.joint_pos_upper, float) + LIMIT_SLACK
        bad = self.episodes_where(lambda a: bool(((a["joint_pos"] < lo) | (a["joint_pos"] > hi))
                                                 .any()))
        if bad:
            self.add("warning", "joint_limits", f"joint positions outside the robot's limits in"
                     f" {len(bad)} episode(s)", "check the joint zero offsets and signs against"
                     " the RobotSpec, or its limits", "joint_pos", bad)

    def constant_dimensions(self) -> None:
        for name, spec in self.features.items():
            if (spec.kind not in ("observation", "action") or name in CONSTANT_OK
                    or not spec.dtype.startswith("float")):
                continue
            values = np.concatenate([a[name].reshape(len(a[name]), -1) for a in self.arrays])
            if len(values) < 2:
                continue
            std = values.std(0)
            names = spec.names or [str(i) for i in range(spec.width)]
            flat = np.flatnonzero(std <= CONSTANT_STD)
            tiny = np.flatnonzero((std > CONSTANT_STD) & (std < NEAR_CONSTANT))
            if flat.size:
                self.add("warning", "constant_dimension", f"'{name}' never moves in"
                         f" {flat.size} dimension(s): {_listed(names, flat)}", "a dead sensor"
                         " or a stuck joint? Normalisation sets it to 0, so the policy never"
                         " sees it: fix the recording or drop it from the layout", name)
            if tiny.size:
                self.add("warning", "constant_dimension", f"'{name}' barely moves (std below"
                         f" {NEAR_CONSTANT:g}) in {tiny.size} dimension(s): {_listed(names, tiny)}",
                         "normalising by so small a std turns noise into large inputs: check"
                         " the sensor or drop the dimension from the layout", name)

    def action_saturation(self) -> None:
        for name in ("action", "action_applied"):
            if name not in self.features:
                continue
            bad = self.episodes_where(
                lambda a, n=name: np.mean(np.abs(a[n]) >= 0.999 * ACTION_CLIP) > SATURATION_SHARE)
            if bad:
                self.add("warning", "action_saturation", f"'{name}' sits at the ±{ACTION_CLIP:g}"
                         f" clip in more than {SATURATION_SHARE:.0%} of its values in {len(bad)}"
                         " episode(s)", "check action_scale and q_default: the targets asked"
                         " for are out of range", name, bad)

    def action_jumps(self) -> None:
        bad = []
        for r, a in zip(self.rows, self.arrays, strict=True):
            action = a["action"][:-FALL_FRAMES] if r["termination"] == "fall" else a["action"]
            if len(action) > 1 and np.abs(np.diff(action, axis=0)).max() > ACTION_JUMP:
                bad.append(int(r["episode_index"]))
        if bad:
            self.add("warning", "action_jump", f"the action label jumps by more than"
                     f" {ACTION_JUMP:g} between two frames in {len(bad)} episode(s)",
                     "a dropped or duplicated frame, or labels from another step? Check the"
                     " recording around the jump", "action", bad)

    def joint_teleports(self) -> None:
        limit = TELEPORT_FACTOR * np.asarray(self.spec.joint_vel_limit, float) / self.fps
        bad = self.episodes_where(
            lambda a: len(a["joint_pos"]) > 1 and bool(
                (np.abs(np.diff(a["joint_pos"], axis=0)) > limit).any()))
        if bad:
            self.add("warning", "joint_teleport", f"joint positions jump faster than"
                     f" {TELEPORT_FACTOR:g}× the joint's velocity limit in {len(bad)} episode(s)",
                     "a glitch frame or a wrapped angle: fix or drop the frames", "joint_pos", bad)

    def timestamps(self) -> None:
        bad = self.episodes_where(lambda a: not np.allclose(
            a["timestamp"], np.arange(len(a["timestamp"])) / self.fps, atol=1e-6))
        if bad:
            self.add("error", "timestamps", f"timestamps are not frame_index / fps in"
                     f" {len(bad)} episode(s)", "resample the episode to the dataset's fps",
                     "timestamp", bad)

    def short_episodes(self) -> None:
        bad = [int(r["episode_index"]) for r in self.rows if int(r["length"]) < SHORT_FRAMES]
        if bad:
            self.add("warning", "short_episode", f"{len(bad)} episode(s) shorter than"
                     f" {SHORT_FRAMES} frames", "drop them: a window of history needs more",
                     episodes=bad)

    def no_success(self) -> None:
        if self.rows and not any(bool(r["success"]) for r in self.rows):
            self.add("info", "no_success", f"none of the {len(self.rows)} episode(s)"
                     " succeeded", "compose selects successful episodes unless"
                     " --include-failed; train on them only on purpose (corrective data)")

    def duplicates(self, seen: dict[str, int]) -> None:
        for r, a in zip(self.rows, self.arrays, strict=True):
            digest = hashlib.sha256()
            for name in ("joint_pos", "joint_vel", "action"):
                digest.update(np.ascontiguousarray(a[name]).tobytes())
            key = digest.hexdigest()
            index = int(r["episode_index"])
            if key in seen:
                self.add("warning", "duplicate_episode", f"episode {index} repeats episode"
                         f" {seen[key]} frame for frame", "drop one: duplicates weigh the"
                         " same states twice", episodes=[seen[key], index])
            else:
                seen[key] = index


def _listed(names: list[str], index: np.ndarray) -> str:
    return ", ".join(names[i] for i in index[:6]) + (" …" if index.size > 6 else "")
